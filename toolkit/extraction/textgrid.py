"""Labels to and from Praat TextGrids (through ``praatio``), for checking and correcting by hand.

One TextGrid per take, ``<take_id>.TextGrid``, spanning the take's curve (seconds from the
take's start, as in the analysis file), with two point tiers:

* ``visemes`` — one point per viseme of the prompt, marked with its name (``D a N a D``);
  this is the tier read back;
* ``confidence`` — the same instants marked ``<source> <confidence>`` (e.g. ``auto 0.93``),
  for the person checking; ignored on import.

On import the ``visemes`` tier must hold exactly the prompt's visemes, in order and strictly
increasing in time, inside the take: anything else is an error naming the file and the point.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from praatio import textgrid as ptg
from praatio.utilities.constants import Point

from visemecap.errors import InputError

VISEME_TIER = "visemes"
CONFIDENCE_TIER = "confidence"
SUFFIX = ".TextGrid"


@dataclass
class TakeTextGrid:
    """A take's labels as read from a TextGrid: ``times_s`` (k,) and ``visemes`` (k)."""

    take_id: str
    path: Path
    visemes: list[str]
    times_s: np.ndarray


def write_textgrid(
    path: Path, visemes, times_s, confidence, source: str, start_s: float, end_s: float
) -> None:
    """Write one take's labels (``times_s`` (k,) s) as a TextGrid spanning [start_s, end_s]."""
    times = np.asarray(times_s, float)
    lo = min(float(start_s), float(times.min()) if len(times) else float(start_s))
    hi = max(float(end_s), float(times.max()) if len(times) else float(end_s))
    tg = ptg.Textgrid(minTimestamp=lo, maxTimestamp=hi)
    tg.addTier(
        ptg.PointTier(
            VISEME_TIER, [Point(float(t), str(v)) for t, v in zip(times, visemes)], lo, hi
        )
    )
    tg.addTier(
        ptg.PointTier(
            CONFIDENCE_TIER,
            [Point(float(t), f"{source} {float(c):.2f}") for t, c in zip(times, confidence)],
            lo,
            hi,
        )
    )
    tg.save(str(path), format="long_textgrid", includeBlankSpaces=False)


def read_textgrid(path: Path) -> TakeTextGrid:
    """Read a take's ``visemes`` tier (InputError on an unreadable file or missing tier)."""
    path = Path(path)
    try:
        tg = ptg.openTextgrid(str(path), includeEmptyIntervals=False, reportingMode="silence")
    except Exception as exc:  # praatio raises assorted exceptions for malformed files
        raise InputError(f"{path}: not a readable TextGrid ({type(exc).__name__}: {exc})") from None
    if VISEME_TIER not in tg.tierNames:
        raise InputError(
            f"{path}: no point tier '{VISEME_TIER}' (tiers: "
            f"{', '.join(tg.tierNames) or 'none'}); export one with "
            f"'toolkit labels export' to see the layout"
        )
    tier = tg.getTier(VISEME_TIER)
    if not isinstance(tier, ptg.PointTier):
        raise InputError(
            f"{path}: tier '{VISEME_TIER}' must be a point tier (one point per "
            f"viseme), it is an interval tier"
        )
    entries = sorted(tier.entries, key=lambda p: p.time)
    return TakeTextGrid(
        path.name[: -len(SUFFIX)] if path.name.endswith(SUFFIX) else path.stem,
        path,
        [p.label.strip() for p in entries],
        np.array([p.time for p in entries], float),
    )


def check_against_prompt(tg: TakeTextGrid, sequence, start_s: float, end_s: float) -> None:
    """InputError unless the TextGrid's points are the prompt's visemes, in order, inside
    the take and strictly increasing."""
    seq = list(sequence)
    if tg.visemes != seq and sorted(tg.visemes) == sorted(seq):
        i = next(j for j, (a, b) in enumerate(zip(tg.visemes, seq)) if a != b)
        raise InputError(
            f"{tg.path}: the points are out of order: point {i + 1} in time is "
            f"{tg.visemes[i]} at {tg.times_s[i]:.4f} s where take {tg.take_id}'s "
            f"prompt has {seq[i]} ({' '.join(seq)}); a point was moved past its "
            f"neighbour"
        )
    if tg.visemes != seq:
        raise InputError(
            f"{tg.path}: tier '{VISEME_TIER}' has {len(tg.visemes)} points "
            f"({' '.join(tg.visemes) or 'none'}) but take {tg.take_id} prompts "
            f"{len(seq)} visemes ({' '.join(seq)}); keep one point per viseme, "
            f"marked with its name, and move points rather than renaming them"
        )
    out = np.flatnonzero((tg.times_s < start_s - 1e-9) | (tg.times_s > end_s + 1e-9))
    if len(out):
        i = int(out[0])
        raise InputError(
            f"{tg.path}: point {i + 1} ({tg.visemes[i]} at {tg.times_s[i]:.4f} s) "
            f"lies outside the take ({start_s:.4f}-{end_s:.4f} s)"
        )
    if np.any(np.diff(tg.times_s) <= 0):
        i = int(np.argmax(np.diff(tg.times_s) <= 0))
        raise InputError(f"{tg.path}: points {i + 1} and {i + 2} are at the same time")
