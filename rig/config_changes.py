"""What changed in the rig config between two writer segments of one session.

A resumed session appends takes to the file of the first run, and the analysis treats the
session as one recording: one camera set, each camera the same source at the same rate and
trigger, so one calibration and one marker model hold for all its takes. A change of those is
what :func:`camera_changes` reports (``rig record`` refuses such a resume unless ``--force``,
``rig inspect`` shows it). Everything else (ring sizes, stored images, video, console, audio
checks, clock-lock settings) may change between segments: it alters how the rig records, not
what the takes mean.
"""

from __future__ import annotations

import tomllib

#: the camera keys a resume must keep, with their defaults (docs/rig.md). The marker layout
#: is not compared here: the session file checks each camera's marker names itself.
CAMERA_KEYS = {"uri": None, "trigger": "free"}


def cameras_of(toml_text: str) -> dict[str, dict] | None:
    """Camera name -> its ``[[cameras]]`` table in a rig config text, None when the text does
    not read as TOML with a list of camera tables."""
    try:
        doc = tomllib.loads(toml_text)
    except (tomllib.TOMLDecodeError, TypeError):
        return None
    cams = doc.get("cameras", [])
    if not isinstance(cams, list) or not all(isinstance(c, dict) for c in cams):
        return None
    return {str(c.get("name", "?")): c for c in cams}


def camera_changes(old_toml: str, new: dict[str, dict] | None) -> list[str]:
    """Human-readable differences in the camera set and each camera's source and trigger
    between an earlier segment's config text and the cameras a run uses now (name -> table,
    e.g. :func:`cameras_of`, or the loaded config's cameras with the command line's
    overrides). Empty: the same cameras."""
    old = cameras_of(old_toml)
    if old is None or new is None:
        which = "earlier" if old is None else "new"
        return [f"the {which} config does not read as TOML with [[cameras]]: not comparable"]
    out = [f"camera {n} removed" for n in old if n not in new]
    out += [f"camera {n} added ({new[n].get('uri', '?')})" for n in new if n not in old]
    for name in (n for n in old if n in new):
        for key, default in CAMERA_KEYS.items():
            a, b = old[name].get(key, default), new[name].get(key, default)
            if a != b:
                out.append(f"camera {name} {key} {a!r} -> {b!r}")
    return out
