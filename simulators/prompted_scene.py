"""A virtual speaker that says what the rig prompts, on the metronome's beats.

:class:`PromptedSpeakerScene` is a :class:`~simulators.virtual_camera.Scene` for the ``sim:``
camera source (``sim:prompted?...``). It is at rest (neutral face, slow continuous head motion)
until told, by the rig's take protocol, that a take starts: then it speaks that utterance with
the synthetic speaker's plans (``vcv_plan`` / ``word_plan`` / a static hold as long as the
take), its window starting on the take's first beat, and the metronome's LED flashes on the
beats it was told. What it said is written as ground truth per take, so that a test can check
what the toolkit recovers "from camera frames alone".

Real time: the speaker's dynamics take ~1-2 s of CPU per utterance shape, far longer than the
gap between a take's first beat and the first movement (~0.1-0.3 s). So the rig hands the
scene its whole plan when the camera opens (:meth:`prepare` simulates every entry then, one
vectorised batch per shape), and :meth:`say` only looks the utterance up.

Time bases: scene seconds (``t_s``) are host ``CLOCK_MONOTONIC`` seconds minus the source's
``t0_ns``; both cameras of a rig get the same ``t0_ns`` so they see the same head. The truth
is stored in host ns.

Truth files (one ``.npz`` per take in a folder, written when the take is said; see
:func:`load_truth`): ``take_id``, ``kind``, ``item``, ``sequence``, ``repetition``,
``speed_spm``, ``window_start_ns``, ``window_end_ns``, ``times_ns`` (n,) on the speaker's grid
over the take window, ``pcs`` (n, 7) noise-free PC curves (mm), ``instants_ns`` (k,) true
production instants, ``visible`` (k,) bool (the viseme is visibly produced: an articulation-speed
minimum inside its window), ``determinate`` (k,) bool (visible, and not moved by the speaker's
timing jitter), ``targets_pc`` (k, 7), ``produced_pc`` (k, 7), ``told_ns`` (when the scene
was told), ``onset_ns`` (first movement), ``late`` (told less than :data:`LATE_MARGIN_S` before
the first movement: frames already rendered may miss the start of the speech).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from visemecap.atomic import atomic_open
from visemecap.simulators.speaker import SyntheticSpeaker, UtterancePlan, _smoothstep
from visemecap.simulators.virtual_camera import Scene

FADE_S = 0.2  # an utterance's last posture relaxes to rest over this (s)
TAIL_S = 0.6  # each utterance is simulated this long past its window (relaxing)
LATE_MARGIN_S = 0.05  # told closer than this to the first movement: flagged late
MOTION_MM = 0.01  # PC change that counts as the first movement (mm)


@dataclass
class _Segment:
    """One said utterance, on the scene clock."""

    start_s: float
    times_s: np.ndarray  # (n,) from start_s
    params: np.ndarray  # (n, 8) articulation
    carry: np.ndarray  # (8,) the previous utterance's residual at start_s (fades out)

    @property
    def end_s(self) -> float:
        return self.start_s + float(self.times_s[-1])


class PromptedSpeakerScene(Scene):
    """The synthetic speaker, saying what it is told (see the module docstring).

    Parameters
    ----------
    seed : int
        Speaker seed (the same seed and prompt give the same execution in every camera).
    preset : ``"female"`` or ``"male"``
    fps : float
        Frame rate of the speaker's simulation (its curves are interpolated linearly for
        camera exposures); 150 Hz keeps the CPU cost low for 60-fps cameras.
    truth_dir : path, optional
        Folder for the per-take truth files (created); None = keep the truth in memory only.
    """

    def __init__(
        self,
        seed: int = 0,
        preset: str = "female",
        fps: float = 150.0,
        truth_dir: str | os.PathLike | None = None,
    ):
        self.speaker = SyntheticSpeaker(preset, seed=seed, fps=fps)
        model = self.speaker.model
        self.marker_names = list(model.marker_names)
        self.layout_world = model.markers_from_vertices(model.neutral)
        self.face_world = (model.neutral, model.triangles)
        self.t0_ns = 0
        self.truth_dir = Path(truth_dir) if truth_dir else None
        self.truth: dict[str, dict] = {}
        self._ready: dict[tuple, tuple[UtterancePlan, object]] = {}
        self._segments: list[_Segment] = []
        self._rest = np.zeros(8)
        self._beat_anchor_s: float | None = None
        self._beat_period_s = 0.0
        self._beats_from_s = np.inf
        self._beats_until_s = -np.inf

    # --- what to say ------------------------------------------------------------------

    def plan_for(
        self, kind: str, item: str, sequence, speed_spm: float, repetition: int, window_s: float
    ) -> UtterancePlan:
        """The speaker's plan for a prompt, simulated ``TAIL_S`` past the take window."""
        sp, seq = self.speaker, tuple(sequence)
        if kind == "vcv":
            vcv = next((i for i in sp.corpus.vcv_items if i.name == item), None)
            if vcv is None:
                raise ValueError(f"prompted scene: unknown VCV item {item!r}")
            plan = sp.vcv_plan(vcv, int(speed_spm), int(repetition))
        elif kind == "word":
            plan = sp.word_plan(seq, int(speed_spm), int(repetition), name=item)
        elif kind == "static":
            # the hold sits in the middle of the take, where the labeller looks for it
            # (the hold's centre is half the plan's length, so no tail is added here)
            plan = replace(sp.static_plan(seq[0]), duration_s=round(window_s * sp.fps) / sp.fps)
            return plan
        else:
            raise ValueError(f"prompted scene: unknown take kind {kind!r}")
        length = max(plan.duration_s, window_s) + TAIL_S
        return replace(plan, duration_s=round(length * sp.fps) / sp.fps)

    @staticmethod
    def _key(kind, item, repetition, speed_spm, window_s) -> tuple:
        # the window in whole beats: the rig's true beat period differs from 60/spm by ppm
        beats = round(float(window_s) * float(speed_spm) / 60.0) if speed_spm else window_s
        return (kind, item, int(repetition), int(speed_spm), beats)

    def prepare(self, entries) -> None:
        """Simulate, ahead of time, every utterance a session may prompt.

        ``entries``: ``(kind, item, sequence, speed_spm, repetition, window_s)`` tuples
        (``window_s`` = the take's length, s). The speaker vectorises entries of one shape.
        """
        todo = []
        for kind, item, seq, spm, rep, window_s in entries:
            key = self._key(kind, item, rep, spm, window_s)
            if key not in self._ready:
                todo.append((key, self.plan_for(kind, item, seq, spm, rep, window_s)))
        if todo:
            for (key, plan), utt in zip(todo, self.speaker.speak_many([p for _, p in todo])):
                self._ready[key] = (plan, utt)

    def say(
        self,
        kind: str,
        sequence,
        speed_spm: float,
        window_start_s: float,
        *,
        window_s: float,
        item: str | None = None,
        repetition: int = 1,
        beat_period_s: float | None = None,
        take_id: str | None = None,
    ) -> dict:
        """Speak an utterance whose recording window starts at ``window_start_s`` (scene s).

        The LED flashes every ``beat_period_s`` on from the window's first beat (and on the
        same grid before it). Returns the take's truth record (also stored and written)."""
        told_ns = time.monotonic_ns()
        item = item or "".join(sequence)
        key = self._key(kind, item, repetition, speed_spm, window_s)
        if key not in self._ready:  # not in the plan handed over at open: simulate now (slow)
            self.prepare([(kind, item, tuple(sequence), speed_spm, repetition, window_s)])
        plan, utt = self._ready[key]
        carry = self.articulation(np.array([window_start_s]))[0]
        # a new utterance replaces what is still being said from its first beat on
        self._segments = [s for s in self._segments if s.start_s < window_start_s][-2:]
        self._segments.append(_Segment(float(window_start_s), utt.times_s, utt.params, carry))
        if beat_period_s:
            self._beat_anchor_s, self._beat_period_s = float(window_start_s), float(beat_period_s)
            self._beats_from_s = min(self._beats_from_s, window_start_s)
            self._beats_until_s = max(self._beats_until_s, window_start_s + window_s)
        rec = self._truth_record(
            take_id or f"{kind}-{item}-r{repetition:02d}",
            kind,
            item,
            tuple(sequence),
            repetition,
            speed_spm,
            window_start_s,
            window_s,
            utt,
            told_ns,
        )
        self.truth[rec["take_id"]] = rec
        if self.truth_dir is not None:
            self.truth_dir.mkdir(parents=True, exist_ok=True)
            # simulated truth can be regenerated: atomic, but no fsync per take
            with atomic_open(self.truth_dir / f"{rec['take_id']}.npz", "wb", fsync=False) as fh:
                np.savez(fh, **rec)
        return rec

    def _truth_record(
        self, take_id, kind, item, sequence, repetition, speed_spm, start_s, window_s, utt, told_ns
    ) -> dict:
        fps = self.speaker.fps
        n = int(np.floor(window_s * fps + 1e-9)) + 1
        rel = np.arange(n) / fps
        art = self.articulation(start_s + rel)
        pcs = self.speaker.pcs_of(art)
        base_ns = self.t0_ns + int(round(start_s * 1e9))
        moved = np.flatnonzero(np.abs(pcs - pcs[0]).max(axis=1) > MOTION_MM)
        onset_s = rel[moved[0]] if len(moved) else window_s
        onset_ns = base_ns + int(round(onset_s * 1e9))
        return {
            "take_id": take_id,
            "kind": kind,
            "item": item,
            "sequence": np.array(sequence),
            "repetition": int(repetition),
            "speed_spm": float(speed_spm),
            "window_start_ns": base_ns,
            "window_end_ns": base_ns + int(round(window_s * 1e9)),
            "times_ns": base_ns + np.round(rel * 1e9).astype(np.int64),
            "pcs": pcs,
            "instants_ns": base_ns + np.round(utt.instants_s * 1e9).astype(np.int64),
            "visible": np.asarray(utt.visible, bool),
            "determinate": np.asarray(utt.determinate, bool),
            "targets_pc": utt.targets_pc,
            "produced_pc": utt.produced_pc,
            "told_ns": int(told_ns),
            "onset_ns": onset_ns,
            "late": bool(onset_ns - told_ns < LATE_MARGIN_S * 1e9),
        }

    # --- the face over time -----------------------------------------------------------

    def articulation(self, times_s: np.ndarray) -> np.ndarray:
        """(n, 8) articulation at scene times (n,): the current utterance (plus the previous
        one's residual fading out), relaxing to rest after its end, rest before any."""
        t = np.atleast_1d(np.asarray(times_s, float))
        out = np.tile(self._rest, (len(t), 1))
        if not self._segments:
            return out
        starts = np.array([s.start_s for s in self._segments])
        which = np.searchsorted(starts, t, side="right") - 1
        for k in np.unique(which[which >= 0]):
            seg = self._segments[int(k)]
            sel = which == k
            rel = t[sel] - seg.start_s
            fps = self.speaker.fps
            pos = np.clip(rel * fps, 0, len(seg.times_s) - 1)
            i0 = np.minimum(np.floor(pos).astype(int), len(seg.times_s) - 2)
            f = (pos - i0)[:, None]
            art = (1 - f) * seg.params[i0] + f * seg.params[i0 + 1]
            art += seg.carry * (1 - _smoothstep(rel / FADE_S))[:, None]
            past = rel - float(seg.times_s[-1])
            art = np.where(
                (past > 0)[:, None], seg.params[-1] * (1 - _smoothstep(past / FADE_S))[:, None], art
            )
            out[sel] = art
        return out

    def markers_world(self, times_s: np.ndarray) -> np.ndarray:
        """(n, n_markers, 3) mm at scene times (n,), with one continuous head motion."""
        t = np.atleast_1d(np.asarray(times_s, float))
        head = self.speaker.markers_head(self.articulation(t))
        pose = self.speaker.head_pose(t, "scene")
        return np.einsum("nij,nmj->nmi", pose[:, :3, :3], head) + pose[:, None, :3, 3]

    # --- the metronome's LED ----------------------------------------------------------

    @property
    def beat_times_s(self) -> np.ndarray:
        """Beats (scene s) from the first window told to the end of the last one."""
        if self._beat_anchor_s is None:
            return np.zeros(0)
        return self.beats_between(self._beats_from_s, self._beats_until_s)

    def beats_between(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Beats in ``[t0_s, t1_s]`` on the grid of the last window told (none before any)."""
        if self._beat_anchor_s is None or self._beat_period_s <= 0:
            return np.zeros(0)
        a, p = self._beat_anchor_s, self._beat_period_s
        k = np.arange(np.ceil((t0_s - a) / p - 1e-9), np.floor((t1_s - a) / p + 1e-9) + 1)
        return a + k * p


def load_truth(path: str | os.PathLike) -> dict[str, dict]:
    """The truth of a prompted session: ``{take_id: record}`` from a truth folder (see the
    module docstring for the fields; arrays as NumPy, scalars as Python values)."""
    out = {}
    folder = Path(path)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no prompted-scene truth folder")
    for f in sorted(folder.glob("*.npz")):
        if f.name.startswith("."):
            continue
        with np.load(f) as z:
            rec = {k: (z[k].item() if z[k].ndim == 0 else z[k]) for k in z.files}
        rec["sequence"] = tuple(str(s) for s in rec["sequence"])
        out[str(rec["take_id"])] = rec
    return out
