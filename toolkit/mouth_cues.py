"""Rhubarb Lip Sync mouth cues from viseme instants: the exchange format animators use.

Rhubarb's nine mouth shapes (Preston Blair's set): A closed (P, B, M); B slightly open, teeth
together (most consonants, and EE); C open (EH, AE); D wide open (AA); E slightly rounded (AO,
ER); F puckered (UW, OW, W); G upper teeth on the lower lip (F, V); H tongue raised behind the
upper teeth (long L); X at rest. This project's Spanish visemes map onto them by where the lips
and jaw are (:data:`SHAPES`, the table in docs/synthesis.md).

A viseme label is an instant (the moment its target is reached), a cue an interval: each viseme
holds its shape from half-way since the previous instant to half-way to the next; the first
starts and the last ends half its neighbour gap away (at most :data:`EDGE_S`), and the mouth
is at rest (X) before and after. Consecutive cues of one shape merge.

Files (Rhubarb's own output formats, times in seconds with two decimals):

- ``rhubarb-tsv``: one line ``start<TAB>shape`` per cue, the last line the end time with X;
- ``rhubarb-json``: ``{"metadata": {"soundFile": "", "duration": d}, "mouthCues": [{"start",
  "end", "value"}, ...]}``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from visemecap.errors import InputError

#: viseme -> Rhubarb mouth shape (A-H, X)
SHAPES = {
    "NEUTRAL": "X",  # silence, the mouth at rest
    "B": "A",  # b, m, p: lips closed
    "F": "G",  # f: upper teeth on the lower lip
    "L": "H",  # l: tongue tip raised behind the upper teeth
    "a": "D",  # a: jaw wide open
    "e": "C",  # e: open, spread
    "i": "B",  # i: nearly closed, spread (Rhubarb's EE)
    "o": "E",  # o, u: rounded (the o/u viseme; Spanish o is Rhubarb's AO)
    "D": "B",  # d, s, t: teeth together, slightly open
    "CH": "B",  # tʃ, ʎ
    "J": "B",  # x, g
    "K": "B",  # k
    "N": "B",  # n, ɲ
    "R": "B",  # ɾ, r
}
RHUBARB_SHAPES = tuple("ABCDEFGHX")
EDGE_S = 0.1  # longest lead-in of the first viseme and hold of the last, s


@dataclass(frozen=True)
class MouthCue:
    """One mouth shape from ``start_s`` to ``end_s``; ``viseme`` the viseme(s) behind it."""

    start_s: float
    end_s: float
    shape: str
    viseme: str


def shape_of(viseme: str) -> str:
    """The Rhubarb shape of a viseme; InputError for a name this project does not have."""
    try:
        return SHAPES[viseme]
    except KeyError:
        raise InputError(
            f"viseme {viseme!r} has no mouth shape (visemes: {', '.join(SHAPES)})"
        ) from None


def cues_from_instants(visemes, times_s, duration_s: float) -> list[MouthCue]:
    """Mouth cues covering [0, ``duration_s``] from viseme instants.

    Parameters
    ----------
    visemes : k viseme names; times_s : (k,) their instants, s (sorted here).
    duration_s : the end of the last cue (the take's or curve's length), s.
    """
    t = np.asarray(times_s, float)
    order = np.argsort(t, kind="stable")
    t = t[order]
    names = [list(visemes)[i] for i in order]
    shapes = [shape_of(v) for v in names]
    end = max(float(duration_s), float(t[-1]) if len(t) else 0.0)
    if not len(t):
        return [MouthCue(0.0, end, "X", "")] if end > 0 else []
    mids = (t[1:] + t[:-1]) / 2
    gaps = np.diff(t)
    lead = min(EDGE_S, gaps[0] / 2) if len(gaps) else EDGE_S
    hold = min(EDGE_S, gaps[-1] / 2) if len(gaps) else EDGE_S
    starts = np.concatenate([[max(0.0, t[0] - lead)], mids])
    ends = np.concatenate([mids, [min(end, t[-1] + hold)]])
    raw = []
    if starts[0] > 0:
        raw.append(MouthCue(0.0, float(starts[0]), "X", ""))
    raw += [MouthCue(float(s), float(e), sh, v) for s, e, sh, v in zip(starts, ends, shapes, names)]
    if ends[-1] < end:
        raw.append(MouthCue(float(ends[-1]), end, "X", ""))
    merged: list[MouthCue] = []
    for c in raw:
        if merged and merged[-1].shape == c.shape:
            p = merged[-1]
            merged[-1] = MouthCue(
                p.start_s, c.end_s, p.shape, " ".join(filter(None, (p.viseme, c.viseme)))
            )
        elif c.end_s > c.start_s:
            merged.append(c)
    return merged


def _centiseconds(cues: list[MouthCue]) -> list[tuple[float, float, str]]:
    """Cues on Rhubarb's 10 ms grid; those that round to nothing are left out (their
    neighbours meet), neighbours of one shape merge again."""
    out: list[list] = []
    for c in cues:
        s, e = round(c.start_s, 2), round(c.end_s, 2)
        if e <= s:
            continue
        if out and out[-1][2] == c.shape:
            out[-1][1] = e
        else:
            if out:
                s = out[-1][1]
            out.append([s, e, c.shape])
    return [tuple(x) for x in out]


def rhubarb_tsv(cues: list[MouthCue], duration_s: float) -> str:
    """Rhubarb's TSV: ``start<TAB>shape`` per cue, then the end time with X."""
    rows = _centiseconds(cues)
    lines = [f"{s:.2f}\t{sh}" for s, _e, sh in rows]
    end = rows[-1][1] if rows else round(duration_s, 2)
    if not rows or rows[-1][2] != "X":
        lines.append(f"{end:.2f}\tX")
    return "\n".join(lines) + "\n"


def rhubarb_json(cues: list[MouthCue], duration_s: float) -> str:
    """Rhubarb's JSON document (metadata and mouthCues)."""
    rows = _centiseconds(cues)
    doc = {
        "metadata": {"soundFile": "", "duration": round(float(duration_s), 2)},
        "mouthCues": [{"start": s, "end": e, "value": sh} for s, e, sh in rows],
    }
    return json.dumps(doc, indent=2) + "\n"


#: format name -> (file suffix, renderer(cues, duration_s))
FORMATS = {"rhubarb-tsv": (".tsv", rhubarb_tsv), "rhubarb-json": (".json", rhubarb_json)}
