"""Wiring between the analysis file (and its raw session) and the labelling / extraction
stages, which themselves do no file I/O.

* :func:`label_inputs` — every take's curves plus its beats (take-relative, from the raw
  session the analysis file names, within the take's own writer segment);
* :func:`store_auto_labels` — auto labels and the ``labelling`` table (status and flags of
  every take) into the analysis file;
* :func:`labelled_takes` — what extraction needs: each take's curves with its manual labels,
  else its auto labels (never truth), leaving out takes the labeller flagged unless a person
  labelled them.
"""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass(frozen=True)
class TakeWindow:
    """A raw take's time window: ``start_ns``, ``end_ns`` host ns (None: the take never
    ended) and the writer ``segment`` whose clock both are on."""

    start_ns: int
    end_ns: int | None
    segment: int


def read_beats(raw_path: Path) -> tuple[dict[int, np.ndarray], dict[str, TakeWindow]]:
    """The beats of a raw session and its takes' windows.

    Returns
    -------
    beats_by_segment : writer segment -> (n,) int64 host ns of its beats, sorted. Host times
        of two segments are not comparable (the clock restarts after a reboot), so beats are
        kept apart by the segment they were recorded in.
    windows : take_id -> :class:`TakeWindow`.
    """
    from visemecap.rig.session_file import RawSession

    if not raw_path.exists():
        raise InputError(
            f"{raw_path}: raw session not found; labelling needs its metronome "
            f"beats: give its path with --raw"
        )
    with RawSession.open(raw_path) as raw:
        b = raw.beats()
        host, seg = np.asarray(b.host_ns, np.int64), np.asarray(b.segment)
        beats = {int(s): np.sort(host[seg == s]) for s in np.unique(seg)}
        windows = {t.take_id: TakeWindow(t.start_ns, t.end_ns, t.segment) for t in raw.takes}
    return beats, windows


def label_inputs(
    analysis, beats_by_segment: dict[int, np.ndarray], windows: dict[str, TakeWindow]
) -> list[TakeInput]:
    """Every take of the analysis file as a :class:`TakeInput` (beats relative to its start).

    A take's beats are those of its own writer segment inside its window; a take the raw
    session does not hold gets none (the labeller then flags it ``missing-beats``).

    Raises
    ------
    InputError
        the analysis file holds no takes with PC curves.
    """
    out = []
    for c in analysis.iter_takes():
        w = windows.get(c.take_id)
        start = c.start_ns if c.start_ns is not None or w is None else w.start_ns
        if c.kind == "static" or start is None or w is None:
            beats = np.empty(0)
        else:
            in_segment = beats_by_segment.get(w.segment, np.empty(0, np.int64))
            stop = w.end_ns
            if stop is None:  # never ended: up to half a frame after its last curve sample
                t = np.asarray(c.times_s, float)
                half_frame = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.0
                stop = start + int(round((t[-1] + half_frame) * 1e9))
            a, b = np.searchsorted(in_segment, [start - 1_000_000, stop], side="left")
            beats = (in_segment[a:b] - start) * 1e-9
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
        out.append(LabelledTake.of(c, lab))
    return out, skipped
