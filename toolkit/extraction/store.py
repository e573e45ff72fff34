"""Wiring between the analysis file (and its raw session) and the labelling / extraction
stages, which themselves do no file I/O.

* :func:`label_inputs` — every take's curves plus its beats (take-relative, from the raw
  session the analysis file names);
* :func:`store_auto_labels` — auto labels and the ``labelling`` table (status and flags of
  every take) into the analysis file;
* :func:`labelled_takes` — what extraction needs: each take's curves with its manual labels,
  else its auto labels (never truth), leaving out takes the labeller flagged unless a person
  labelled them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from visemecap.errors import InputError

from .labelling import TakeInput, TakeLabels
from .library import LabelledTake

LABELLING_TABLE = "labelling"


def raw_session_path(analysis, raw: str | Path | None = None) -> Path:
    """The raw session of an analysis file: ``raw`` if given, else the path its metadata
    names (relative to the analysis file's folder)."""
    if raw is not None:
        return Path(raw)
    p = Path(analysis.metadata.raw_session_path)
    return p if p.is_absolute() else Path(analysis.path).parent / p


def read_beats(raw_path: Path) -> tuple[np.ndarray, dict]:
    """All beats (host ns) of a raw session and its takes' (start_ns, end_ns) by take id."""
    from visemecap.rig.session_file import RawSession

    if not raw_path.exists():
        raise InputError(
            f"{raw_path}: raw session not found; labelling needs its metronome "
            f"beats: give its path with --raw"
        )
    with RawSession.open(raw_path) as raw:
        beats = np.asarray(raw.beats().host_ns, np.int64)
        windows = {t.take_id: (t.start_ns, t.end_ns) for t in raw.takes}
    return beats, windows


def label_inputs(analysis, beats_ns: np.ndarray, windows: dict) -> list[TakeInput]:
    """Every take of the analysis file as a :class:`TakeInput` (beats relative to its start).

    Raises
    ------
    InputError
        the analysis file holds no takes with PC curves.
    """
    order = np.argsort(beats_ns, kind="stable")
    beats_ns = beats_ns[order]
    out = []
    for c in analysis.iter_takes():
        start = c.start_ns
        end = None
        if c.take_id in windows:
            start = windows[c.take_id][0] if start is None else start
            end = windows[c.take_id][1]
        if c.kind == "static" or start is None:
            beats = np.empty(0)
        else:
            stop = start + int(round((c.times_s[-1] + 0.5 / 300) * 1e9)) if end is None else end
            a, b = np.searchsorted(beats_ns, [start - 1_000_000, stop], side="left")
            beats = (beats_ns[a:b] - start) * 1e-9
        out.append(
            TakeInput(
                c.take_id,
                c.kind,
                c.item,
                tuple(c.sequence),
                c.speed_spm,
                np.asarray(c.times_s, float),
                np.asarray(c.pcs, float),
                beats,
            )
        )
    if not out:
        raise InputError(
            f"{analysis.path}: no takes with PC curves; reconstruct the session "
            f"first ('toolkit reconstruct') or simulate one ('toolkit simulate-corpus')"
        )
    return out


def store_auto_labels(analysis, results: list[TakeLabels], settings: dict) -> dict:
    """Write auto labels of the takes that fit their prompt and the ``labelling`` table
    (take_id, status, flags, mean confidence, visible count) for all; returns counts."""
    from visemecap.toolkit.analysis_file import Labels

    status, flags, conf, visible = [], [], [], []
    for r in results:
        if r.ok:
            analysis.write_labels(
                r.take_id, Labels(list(r.visemes), r.instants_s, "auto", r.confidence)
            )
        status.append("labelled" if r.ok else "flagged")
        flags.append("; ".join(r.flags))
        conf.append(float(np.mean(r.confidence)) if len(r.confidence) else 0.0)
        visible.append(int(np.sum(r.visible)))
    analysis.write_evaluation(
        LABELLING_TABLE,
        {
            "take_id": np.array([r.take_id for r in results], dtype=object),
            "status": np.array(status, dtype=object),
            "flags": np.array(flags, dtype=object),
            "mean_confidence": np.array(conf),
            "n_visible": np.array(visible),
        },
        settings,
    )
    return {"labelled": status.count("labelled"), "flagged": status.count("flagged")}


def flagged_takes(analysis) -> dict[str, str]:
    """take_id -> flags for the takes the last ``toolkit label`` run flagged."""
    if LABELLING_TABLE not in analysis.evaluations():
        return {}
    t = analysis.read_evaluation(LABELLING_TABLE)
    return {
        str(tid): str(f)
        for tid, s, f in zip(t.columns["take_id"], t.columns["status"], t.columns["flags"])
        if s == "flagged"
    }


def labelled_takes(analysis) -> tuple[list[LabelledTake], dict]:
    """Takes with labels for extraction (manual, else auto; never truth) and skip counts.

    A take flagged by the labeller is left out unless it has manual labels (a person
    checked it)."""
    flagged = flagged_takes(analysis)
    labels = dict(analysis.iter_labels(prefer=("manual", "auto")))
    out, skipped = [], {}
    for c in analysis.iter_takes():
        lab = labels.get(c.take_id)
        if lab is None:
            skipped["no labels"] = skipped.get("no labels", 0) + 1
            continue
        if lab.source == "auto" and c.take_id in flagged:
            skipped["flagged by the labeller"] = skipped.get("flagged by the labeller", 0) + 1
            continue
        if list(lab.visemes) != list(c.sequence):
            raise InputError(
                f"take {c.take_id}: its {lab.source} labels name "
                f"{' '.join(lab.visemes)}, its prompt is {' '.join(c.sequence)}; "
                f"fix the labels (toolkit labels import) or relabel (toolkit label)"
            )
        out.append(
            LabelledTake(
                c.take_id,
                c.kind,
                c.item,
                tuple(c.sequence),
                np.asarray(c.times_s, float),
                np.asarray(c.pcs, float),
                np.asarray(lab.times_s, float),
                lab.source,
            )
        )
    return out, skipped
