"""Synthetic speaker: articulatory task dynamics with target pliancy, rendered through the face
model into 7 PC curves, marker trajectories and ground truth.

The mechanism (documented for phoneticians in ``docs/speaker-model.md``) is deliberately not
the model under test (no B-spline through ranges, no viseme categories):

1. **Targets with pliancy.** Each viseme has a target articulation (jaw angle, lip opening,
   spread, rounding, ...) and a per-articulator stiffness. Within an utterance neighbouring
   targets are coupled by springs whose strength decays with their distance in time, and the
   in-context targets are the equilibrium of that spring network. A stiff articulator (the lips
   of /b/) resists its context; a pliant one (anything in /d/) is pulled strongly.
2. **Repetitions vary.** Every execution perturbs its targets (more for pliant articulators) and
   its timing (jitter around the beat, plus a per-take shift).
3. **Gestures and dynamics.** Each viseme is a gesture active for a while around its scheduled
   instant; the articulators follow the stiffness-weighted blend of the active targets (or relax
   towards rest when none is active) as critically damped second-order systems. At 200 spm the
   gestures are shorter and overlap more, so targets are undershot more than at 100 spm.
4. **Held visemes** are single long gestures without neighbours, so they reach the isolated
   target: static visemes differ from visemes in context.

Ground truth per viseme: the instant of production (the minimum of the articulation speed —
the noise-free PC curve band-limited to 10 Hz, ``kinematics.articulation_speed`` — inside the
gesture's window, sub-frame), the in-context target in PC space, and the value produced at that
instant.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from visemecap import default_face as df
from visemecap.corpus import Corpus, VcvItem, load_corpus
from visemecap.face_model import FaceModel, load_default_face_model
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.kinematics import ARTICULATION_HZ, articulation_speed
from visemecap.simulators import speaker_loops

VISIBLE_DIP = 0.5  # PC units/s: a visible instant slows the articulation at least this much
DETERMINATE_FRAMES = 1.0  # frames (of the speaker's fps) a determinate instant may move with
# its part's edges
SUBSTEPS = 4  # integration steps per frame (exact discretisation; sub-steps smooth the blend)
RAMP_S = 0.025  # gesture activation ramps on and off over 25 ms
REST_WEIGHT = 0.05  # pull of the rest posture relative to a gesture of stiffness 1
REST_OMEGA_RATIO = 0.2  # the rest attractor is this much slower than a gesture (task dynamics'
# weak neutral attractor): between gestures the articulators drift, they do not snap back
STIFFNESS_SPEED_EXPONENT = 0.35  # gesture frequency scales as stiffness ** 0.35 ...
STIFFNESS_SPEED_RANGE = (0.6, 2.5)  # ... within these factors

# Per-viseme stiffness of each articulator (PARAMS order: jaw, lip_open, spread, round, tuck,
# upper_raise, puff, corner_raise). 1 is ordinary; >1 resists context; <1 is pliant.
STIFFNESS: dict[str, tuple[float, ...]] = {
    "NEUTRAL": (1, 1, 1, 1, 1, 1, 1, 1),
    "a": (1.2, 1.0, 0.8, 0.8, 1, 1, 1, 1),
    "e": (1.0, 1.0, 1.5, 0.8, 1, 1, 1, 1),
    "i": (1.0, 1.0, 2.5, 1.0, 1, 1, 1, 1),
    "o": (1.0, 1.0, 1.5, 2.5, 1, 1, 1, 1),
    "B": (1.0, 25.0, 0.5, 0.5, 5, 1, 1, 0.5),
    "F": (1.0, 3.0, 0.5, 0.5, 25, 3, 1, 0.5),
    "CH": (0.7, 1.0, 2.0, 6.0, 1, 2, 1, 0.5),
    "D": (0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3),
    "J": (0.6, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
    "K": (0.6, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
    "N": (0.8, 0.6, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
    "R": (0.6, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
    "L": (0.7, 0.6, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
}


@dataclass(frozen=True)
class SpeakerPreset:
    """Parameters of one synthetic speaker. Arrays are in ``default_face.PARAMS`` order."""

    name: str
    target_scale: tuple[float, ...]  # multiplies every viseme's articulatory target
    omega: tuple[float, ...]  # natural frequency of each articulator at 100 spm, rad/s
    tempo_exponent: float  # omega scales as (spm / 100) ** exponent (partial speed-up)
    lead_s: float  # a gesture starts this long before its instant at 100 spm
    hold_s: float  # and stays active this long after it
    cv_gap_fraction: float  # consonant -> vowel interval as a fraction of the beat period
    phase_s: float  # the speaker's vowel instant relative to the beat
    jitter_s: float  # standard deviation of each viseme's timing
    take_shift_s: float  # standard deviation of a whole take's shift against the beats
    coupling: float  # spring constant between simultaneous targets
    coupling_tau_s: float  # coupling decays as exp(-|dt| / tau)
    rep_sigma: tuple[float, ...]  # per-execution target variation at stiffness 1
    face_scale: float  # the speaker's face size relative to the face model
    head_motion_deg: float  # amplitude of small rigid head rotations
    head_motion_mm: float  # amplitude of small head translations


PRESETS = {
    "female": SpeakerPreset(
        name="female",
        target_scale=(0.9, 1.0, 1.1, 0.95, 1.0, 1.0, 1.0, 1.1),
        omega=(24, 32, 30, 28, 30, 30, 20, 28),
        tempo_exponent=0.25,
        lead_s=0.12,
        hold_s=0.03,
        cv_gap_fraction=0.32,
        phase_s=0.020,
        jitter_s=0.010,
        take_shift_s=0.012,
        coupling=0.9,
        coupling_tau_s=0.16,
        rep_sigma=(0.7, 0.45, 0.5, 0.45, 0.4, 0.3, 0.2, 0.3),
        face_scale=0.95,
        head_motion_deg=1.0,
        head_motion_mm=1.5,
    ),
    "male": SpeakerPreset(
        name="male",
        target_scale=(1.1, 0.95, 0.9, 1.1, 1.0, 1.0, 1.0, 0.9),
        omega=(20, 28, 26, 24, 26, 26, 18, 24),
        tempo_exponent=0.2,
        lead_s=0.13,
        hold_s=0.035,
        cv_gap_fraction=0.30,
        phase_s=0.035,
        jitter_s=0.014,
        take_shift_s=0.018,
        coupling=1.1,
        coupling_tau_s=0.20,
        rep_sigma=(0.85, 0.55, 0.6, 0.55, 0.5, 0.35, 0.25, 0.35),
        face_scale=1.06,
        head_motion_deg=1.4,
        head_motion_mm=2.0,
    ),
}


def syllable_beats(sequence, is_vowel) -> tuple[int, ...]:
    """The beat (from 1) each viseme of a word is said on: one (C)V syllable per beat, a
    consonant before another consonant or at the end as the previous syllable's coda.

    ``is_vowel``: viseme name -> bool.
    """
    beats: list[int] = []
    beat = 0
    for i, v in enumerate(sequence):
        prev_cons = i > 0 and not is_vowel(sequence[i - 1])
        if not is_vowel(v):
            coda = i == len(sequence) - 1 or not is_vowel(sequence[i + 1])
            if not coda:
                beat += 1
        elif not prev_cons:
            beat += 1
        beats.append(beat)
    return tuple(beats)


@dataclass(frozen=True)
class UtterancePlan:
    """What the speaker is asked to say, on which beats.

    ``beats_s`` are beat times in seconds from the start of the utterance's recording window
    (0 .. ``duration_s``); ``key`` makes the execution's randomness reproducible.
    """

    kind: str  # vcv | word | static
    sequence: tuple[str, ...]
    speed_spm: int
    beats_s: tuple[float, ...]
    duration_s: float
    key: str
    syllable_beats: tuple[int, ...] = ()  # for each viseme, the beat its syllable is on


@dataclass
class Utterance:
    """One simulated execution.

    Attributes
    ----------
    plan : the request.
    times_s : (n_frames,) seconds from the start of the recording window.
    pcs : (n_frames, 7) noise-free PC curves, mm.
    params : (n_frames, 8) articulatory trajectory (``default_face.PARAMS``).
    instants_s : (n_visemes,) true instant each viseme is produced, s.
    targets_pc : (n_visemes, 7) in-context targets (this execution), PC mm.
    produced_pc : (n_visemes, 7) noise-free PC values at the true instants, mm.
    scheduled_s : (n_visemes,) instants the speaker aimed at (beats + phase + jitter), s.
    visible : (n_visemes,) bool, False where the curve neither turns nor dwells inside the
        viseme's window (no minimum of the articulation speed there that dips by
        ``VISIBLE_DIP``): the instant is then the scheduled one, and a labeller cannot be
        expected to find it from the curves.
    determinate : (n_visemes,) bool, visible and not moved by the speaker's timing jitter
        (see ``SyntheticSpeaker._instants``): the instants any labeller can be held to.
    """

    plan: UtterancePlan
    times_s: np.ndarray
    pcs: np.ndarray
    params: np.ndarray
    instants_s: np.ndarray
    targets_pc: np.ndarray
    produced_pc: np.ndarray
    scheduled_s: np.ndarray
    visible: np.ndarray
    determinate: np.ndarray
    speaker: SyntheticSpeaker = field(repr=False)

    @property
    def sequence(self) -> tuple[str, ...]:
        return self.plan.sequence

    @cached_property
    def markers_head(self) -> np.ndarray:
        """(n_frames, n_markers, 3) mm, head frame: the speaker's markers (mesh then rigid)."""
        return self.speaker.markers_head(self.params)

    @cached_property
    def head_pose(self) -> np.ndarray:
        """(n_frames, 4, 4) head -> world rigid transforms (world origin at the rest head)."""
        return self.speaker.head_pose(self.times_s, self.plan.key)

    @cached_property
    def markers_world(self) -> np.ndarray:
        """(n_frames, n_markers, 3) mm in the world frame."""
        pose = self.head_pose
        return np.einsum("nij,nmj->nmi", pose[:, :3, :3], self.markers_head) + pose[:, None, :3, 3]


def _rng(seed: int, speaker: str, key: str) -> np.random.Generator:
    """Independent stream per (seed, speaker, execution key): any subset of a corpus simulates
    exactly as it does inside the whole corpus."""
    return np.random.default_rng([seed, zlib.crc32(f"{speaker}/{key}".encode())])


class SyntheticSpeaker:
    """A seeded, deterministic synthetic speaker (the ``task-dynamics`` generator; the others
    are in :mod:`simulators.generators`).

    Parameters
    ----------
    preset : ``"female"``, ``"male"`` or a :class:`SpeakerPreset`.
    seed : base seed; the same seed gives the same executions.
    fps : frame rate of the produced curves, Hz.
    face_model : the model whose PCs the curves are expressed in (default: shipped model).
    """

    generator = "task-dynamics"

    def __init__(
        self,
        preset: str | SpeakerPreset = "female",
        seed: int = 0,
        fps: float = NOMINAL_FPS,
        face_model: FaceModel | None = None,
        corpus: Corpus | None = None,
    ):
        if isinstance(preset, str):
            if preset not in PRESETS:
                raise ValueError(f"unknown speaker preset {preset!r}; use one of {sorted(PRESETS)}")
            preset = PRESETS[preset]
        self.preset = preset
        self.seed = int(seed)
        self.fps = float(fps)
        self.model = face_model or load_default_face_model()
        self.corpus = corpus or load_corpus()
        self.face = df.articulatory_face()
        # PC coefficients as an exact function of the articulation (no mesh built per frame).
        self._pc_map = self.face.mesh_map.project(
            self.model.pcs / np.sqrt(self.model.n_vertices), offset=self.model.pc_mean
        )
        cols = (self.face.marker_vertices()[:, None] * 3 + np.arange(3)).ravel()
        m = self.face.mesh_map
        self._marker_map = df.AffineMap(
            m.const[cols], m.lin[:, cols], m.c0[cols], m.c1[:, cols], m.s0[cols], m.s1[:, cols]
        )
        self._targets = {
            v: np.array(df.POSES[df.VISEME_POSE[v]]) * np.array(preset.target_scale)
            for v in df.VISEME_POSE
        }

    # --- public API ----------------------------------------------------------------------

    def pcs_of(self, params: np.ndarray) -> np.ndarray:
        """PC coefficients (..., 7) of articulations (..., 8)."""
        return self._pc_map(params)

    def viseme_target(self, viseme: str) -> np.ndarray:
        """The isolated articulatory target (8,) of a viseme for this speaker."""
        return self._targets[viseme].copy()

    def vcv_plan(self, item: VcvItem, speed_spm: int, repetition: int) -> UtterancePlan:
        """t-V-C-V-t: V1 on beat 1 of the window, C and V2 on beat 2. The window runs from
        beat 0 to the first beat at least 1 s after beat 2, so the face is back near rest."""
        period = 60.0 / speed_spm
        n_beats = max(4, int(np.ceil(2 + 1.0 / period - 1e-9)))
        beats = tuple(period * k for k in range(n_beats + 1))
        return UtterancePlan(
            "vcv",
            item.sequence,
            speed_spm,
            beats,
            n_beats * period,
            f"vcv/{item.name}/{speed_spm}/{repetition}",
            (1, 1, 2, 2, 2),
        )

    def word_plan(
        self, sequence: tuple[str, ...], speed_spm: int, repetition: int, name: str | None = None
    ) -> UtterancePlan:
        """A word, one syllable (C)V per beat starting on beat 1, a final consonant as a coda."""
        period = 60.0 / speed_spm
        sylls = syllable_beats(sequence, lambda v: self.corpus.visemes[v].is_vowel)
        n_beats = (sylls[-1] if sylls else 0) + 3
        beats = tuple(period * k for k in range(n_beats + 1))
        label = name or "".join(sequence)
        return UtterancePlan(
            "word",
            tuple(sequence),
            speed_spm,
            beats,
            n_beats * period,
            f"word/{label}/{speed_spm}/{repetition}",
            sylls,
        )

    def static_plan(self, viseme: str) -> UtterancePlan:
        """A viseme held for 1.2 s inside a 2.4 s window (no beats involved)."""
        return UtterancePlan("static", (viseme,), 0, (), 2.4, f"static/{viseme}", (0,))

    def speak(self, plan: UtterancePlan) -> Utterance:
        return self.speak_many([plan])[0]

    def speak_vcv(self, item: VcvItem, speed_spm: int, repetition: int) -> Utterance:
        return self.speak(self.vcv_plan(item, speed_spm, repetition))

    def speak_word(self, sequence, speed_spm: int, repetition: int) -> Utterance:
        return self.speak(self.word_plan(tuple(sequence), speed_spm, repetition))

    def speak_static(self, viseme: str) -> Utterance:
        return self.speak(self.static_plan(viseme))

    def nominal(self, plan: UtterancePlan) -> Utterance:
        """The execution with no randomness (no jitter, no target variation): its
        ``produced_pc`` are the true in-context values a viseme library estimates."""
        return self._simulate([plan], randomness=False)[0]

    def speak_many(self, plans: list[UtterancePlan]) -> list[Utterance]:
        """Simulate many executions, vectorised over those with the same shape."""
        out: list[Utterance | None] = [None] * len(plans)
        groups: dict[tuple, list[int]] = {}
        for i, p in enumerate(plans):
            groups.setdefault((len(p.sequence), self._n_frames(p)), []).append(i)
        for idx in groups.values():
            for i, utt in zip(idx, self._simulate([plans[i] for i in idx], randomness=True)):
                out[i] = utt
        return out  # type: ignore[return-value]

    def markers_head(self, params: np.ndarray) -> np.ndarray:
        """Markers (..., n_markers, 3) mm of the speaker's face (face model scaled by
        ``face_scale``) for articulations (..., 8); rigid markers last."""
        mesh = self._marker_map(params).reshape(params.shape[:-1] + (-1, 3))
        rigid = np.broadcast_to(
            self.model.rigid_points, params.shape[:-1] + (len(self.model.rigid_points), 3)
        )
        return self.preset.face_scale * np.concatenate([mesh, rigid], axis=-2)

    def head_pose(self, times_s: np.ndarray, key: str) -> np.ndarray:
        """Small, slow rigid head motion: (n, 4, 4) head -> world, from sums of sines."""
        rng = _rng(self.seed, self.preset.name, "head/" + key)
        t = np.asarray(times_s, float)[:, None]
        freqs = np.array([0.21, 0.47, 0.83])

        def wave(amp):
            phases = rng.uniform(0, 2 * np.pi, (3,))
            weights = rng.uniform(0.5, 1.0, (3,))
            return amp * (np.sin(2 * np.pi * freqs * t + phases) @ weights) / weights.sum()

        ang = np.deg2rad(np.stack([wave(self.preset.head_motion_deg) for _ in range(3)], -1))
        trans = np.stack([wave(self.preset.head_motion_mm) for _ in range(3)], -1)
        return _rigid(ang, trans)

    # --- the mechanism -------------------------------------------------------------------

    def _n_frames(self, plan: UtterancePlan) -> int:
        return int(round(plan.duration_s * self.fps)) + 1

    def _schedule(self, plan: UtterancePlan, rng: np.random.Generator | None):
        """Scheduled instants (n,) s and gesture activation windows (onset, offset)."""
        p = self.preset
        n = len(plan.sequence)
        if plan.kind == "static":
            tau = np.array([plan.duration_s / 2])
            return tau, tau - 0.6, tau + 0.6
        period = 60.0 / plan.speed_spm
        gap = p.cv_gap_fraction * period
        tempo = plan.speed_spm / 100.0
        tau = np.empty(n)
        beats = np.array(plan.beats_s)
        for i, (v, b) in enumerate(zip(plan.sequence, plan.syllable_beats)):
            vowel = self.corpus.visemes[v].is_vowel
            if plan.kind == "vcv" and i == 0:  # the carrier /t/ leads into V1 on its beat
                tau[i] = beats[b] - gap
            elif plan.kind == "vcv" and i == 1:  # the paper: the first vowel on a beat
                tau[i] = beats[b]
            elif vowel:
                onset_cons = (
                    i > 0
                    and not self.corpus.visemes[plan.sequence[i - 1]].is_vowel
                    and plan.syllable_beats[i - 1] == b
                )
                tau[i] = beats[b] + (gap if onset_cons else 0.0)
            else:
                coda = i == n - 1 or not self.corpus.visemes[plan.sequence[i + 1]].is_vowel
                tau[i] = tau[i - 1] + 0.9 * gap if coda else beats[b]
            tau[i] += p.phase_s
        if rng is not None:
            tau = tau + rng.normal(0, p.jitter_s, n) + rng.normal(0, p.take_shift_s)
            tau = np.maximum.accumulate(tau) + np.arange(n) * 1e-6  # order survives jitter
        lead = p.lead_s * tempo**-0.5
        hold = p.hold_s * tempo**-0.5
        return tau, tau - lead, tau + hold

    def _noisy_targets(self, seqs, rng_list):
        """Isolated targets with this execution's variation (B, n, 8), and stiffness (B, n, 8)."""
        base = np.array([[self._targets[v] for v in s] for s in seqs])  # (B, n, 8)
        stiff = np.array([[STIFFNESS[v] for v in s] for s in seqs], float)
        # Rest (NEUTRAL) is the attractor's own posture: it does not vary between executions.
        moving = np.array([[v != "NEUTRAL" for v in s] for s in seqs])[..., None]
        for b, rng in enumerate(rng_list):
            if rng is not None:
                noise = rng.normal(size=base[b].shape) * np.array(self.preset.rep_sigma)
                base[b] += noise / np.sqrt(stiff[b]) * moving[b]
        return base, stiff

    def _context_targets(
        self,
        seqs: list[tuple[str, ...]],
        taus: np.ndarray,
        rng_list: list[np.random.Generator | None],
    ):
        """In-context articulatory targets (B, n, 8): equilibrium of the pliancy springs."""
        p = self.preset
        base, stiff = self._noisy_targets(seqs, rng_list)
        dt = np.abs(taus[:, :, None] - taus[:, None, :])  # (B, n, n)
        c = p.coupling * np.exp(-dt / p.coupling_tau_s)
        n = taus.shape[1]
        c[:, np.arange(n), np.arange(n)] = 0.0
        lap = np.eye(n) * c.sum(axis=2)[:, :, None] - c  # (B, n, n) graph Laplacian
        # Per articulator k: (diag(s_k) + L) e_k = diag(s_k) t_k
        a = lap[:, None, :, :] + np.einsum("bik,ij->bkij", stiff, np.eye(n))
        rhs = (stiff * base).transpose(0, 2, 1)[..., None]
        eff = np.linalg.solve(a, rhs)[..., 0].transpose(0, 2, 1)
        return eff, stiff

    def _simulate(self, plans: list[UtterancePlan], randomness: bool) -> list[Utterance]:
        p = self.preset
        rngs = [_rng(self.seed, p.name, pl.key) if randomness else None for pl in plans]
        sched = [self._schedule(pl, r) for pl, r in zip(plans, rngs)]
        tau = np.array([s[0] for s in sched])  # (B, n)
        onset = np.array([s[1] for s in sched])
        offset = np.array([s[2] for s in sched])
        eff, stiff = self._context_targets([pl.sequence for pl in plans], tau, rngs)
        n_frames = self._n_frames(plans[0])
        speed = np.array([max(pl.speed_spm, 100) for pl in plans], float)
        omega = np.array(p.omega)[None, :] * (speed[:, None] / 100.0) ** p.tempo_exponent  # (B, 8)

        dt = 1.0 / (self.fps * SUBSTEPS)
        n_steps = (n_frames - 1) * SUBSTEPS
        # Each step holds its gestures' activations at its mid-point. Outside the ramps they are
        # exactly 0 or 1, so most steps repeat the previous step's: the blend below runs once
        # per change (about one step in eight), the state's update step by step.
        act, starts_row, first_row = speaker_loops.activation_rows(
            onset, offset, n_steps, dt, RAMP_S
        )
        # the activation-weighted sums sum_i act_i s_i, sum_i act_i s_i e_i and sum_i act_i s_i^2
        # as one (1, n) @ (n, 3*8) product per row
        weighted = np.concatenate((stiff, stiff * eff, stiff * stiff), axis=2)
        n_par = stiff.shape[2]
        sums = np.empty((len(act), weighted.shape[2]))
        for b in range(len(plans)):
            rows = slice(first_row[b], first_row[b + 1])
            sums[rows] = (act[rows, None, :] @ weighted[b])[:, 0]
        wsum = sums[..., :n_par]
        u = sums[..., n_par : 2 * n_par] / (REST_WEIGHT + wsum)
        # A stiffer gesture is also a faster one (a spring's frequency grows with its
        # stiffness); with nothing active the weak rest attractor takes over. Damping stays
        # critical for the current frequency.
        s_mean = sums[..., 2 * n_par :] / np.maximum(wsum, 1e-12)
        speedup = np.clip(s_mean**STIFFNESS_SPEED_EXPONENT, *STIFFNESS_SPEED_RANGE)
        g = wsum / (REST_WEIGHT + wsum)
        row_omega = np.repeat(omega, np.diff(first_row), axis=0)
        om = row_omega * np.sqrt(g * speedup**2 + (1 - g) * REST_OMEGA_RATIO**2)
        decay = np.exp(-om * dt)
        params = np.zeros((len(plans), n_frames, df.N_PARAMS))  # frame 0: rest (neutral)
        speaker_loops.integrate(u, om, decay, starts_row, first_row, dt, SUBSTEPS, params)
        pcs = self._pc_map(params)
        targets_pc = self._pc_map(eff)
        times = np.arange(n_frames) / self.fps
        # the articulation speed of every curve at once (the same filter along each curve)
        speeds = articulation_speed(pcs, self.fps, ARTICULATION_HZ)
        # the instants of every execution at once; held visemes keep the middle of the hold
        instants = tau.copy()
        visible = np.ones(tau.shape, bool)
        determinate = np.ones(tau.shape, bool)
        moving = np.array([pl.kind != "static" for pl in plans])
        if moving.any():
            found = self._instants_of_batch(onset[moving], tau[moving], speeds[moving])
            instants[moving], visible[moving], determinate[moving] = found
        out = []
        for b, pl in enumerate(plans):
            inst = instants[b]
            produced = np.stack([np.interp(inst, times, pcs[b, :, j]) for j in range(7)], axis=1)
            out.append(
                Utterance(
                    pl,
                    times,
                    pcs[b],
                    params[b],
                    inst,
                    targets_pc[b],
                    produced,
                    tau[b],
                    visible[b],
                    determinate[b],
                    self,
                )
            )
        return out

    def production_instants(
        self, utt: Utterance, cutoff_hz: float | None = ARTICULATION_HZ
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The production instants (n,) s, visible and determinate (n,) of an utterance's
        noise-free curve under another band limit of the speed (None: the raw curve's central
        difference); ``utt.instants_s`` uses :data:`ARTICULATION_HZ`."""
        tempo = utt.plan.speed_spm / 100.0
        lead = self.preset.lead_s * tempo**-0.5 if utt.plan.kind != "static" else 0.6
        return self._instants(utt.plan, utt.pcs, utt.scheduled_s - lead, utt.scheduled_s, cutoff_hz)

    def _instants(
        self, plan, pcs, onset, tau, cutoff_hz, speed=None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True production instants (n,) s, visible (n,) and determinate (n,) bool.

        The instant is the minimum of the articulation speed (|dS/dt| of the PC curve
        band-limited to ``cutoff_hz``) inside the gesture's own part of the utterance (the
        kinematic landmark used to segment articulography: a turning point, or the dwell of a
        pass-through). The band limit keeps the landmark a property of the articulation: the
        raw speed also dips for a few ms where one gesture's activation hands over to the next,
        sub-millimetre details whose position moves by tens of frames under perturbations far
        below any rig's noise. The part runs from half-way after the previous scheduled instant
        to half-way to the next one, both shifted by half the gesture lead (production lags
        the plan), and never starts before the gesture's onset. Sub-frame by a parabola through
        the three samples around the minimum.

        *Visible*: the minimum is inside the part, not on its edge, and the speed rises by at
        least :data:`VISIBLE_DIP` on both sides of it within the part: a slowing by less deviates
        the face from moving on by ~10 µm over the tens of ms such a dip lasts — a shoulder of a
        movement that goes on (the final /t/ at 200 spm), which no camera sees as a turn or a
        dwell. *Determinate*: visible, and the same minimum (within
        :data:`DETERMINATE_FRAMES`) when either or both edges of the part move by one standard
        deviation of the speaker's timing jitter — the edges follow the scheduled instants,
        which no observer sees, so a minimum that changes with them (two dips of nearly equal
        depth, one near an edge) is the speaker's coin toss, not a property of the curve."""
        n = len(tau)
        visible = np.ones(n, bool)
        if plan.kind == "static":  # held: the middle of the hold (the curve is flat there)
            return tau.copy(), visible, visible.copy()
        if speed is None:  # (n_frames,) articulation_speed(pcs, fps, cutoff_hz), when not given
            speed = articulation_speed(pcs, self.fps, cutoff_hz)
        inst, visible, determinate = self._instants_of_batch(onset[None], tau[None], speed[None])
        return inst[0], visible[0], determinate[0]

    def _instants_of_batch(self, onset, tau, speed):
        """:meth:`_instants` of B executions of one shape that are not held: onset and tau
        (B, n) s, speed (B, n_frames) -> instants (B, n) s, visible and determinate (B, n)."""
        lag = 0.5 * (tau - onset)
        mid = 0.5 * (tau[:, 1:] + tau[:, :-1])
        start = np.concatenate([onset[:, :1], np.maximum(onset[:, 1:], mid + lag[:, 1:])], axis=1)
        end = np.concatenate([mid, tau[:, -1:] + 0.15], axis=1) + lag
        j = self.preset.jitter_s
        # the part's edges moved by one jitter sigma, either or both (a determinate minimum
        # stays within DETERMINATE_FRAMES under every one)
        moves = np.array([(a, b) for a in (-j, 0.0, j) for b in (-j, 0.0, j) if a or b])
        return speaker_loops.instant_search(
            np.ascontiguousarray(speed, dtype=float),
            start,
            end,
            np.ascontiguousarray(tau, dtype=float),
            self.fps,
            moves,
            VISIBLE_DIP,
            DETERMINATE_FRAMES,
        )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.minimum(np.maximum(x, 0.0), 1.0)  # np.clip's Python wrapper cost more than the math
    return x * x * (3 - 2 * x)


def _rigid(angles: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(n, 4, 4) transforms from (n, 3) XYZ Euler angles (rad) and (n, 3) translations (mm)."""
    cx, cy, cz = np.cos(angles).T
    sx, sy, sz = np.sin(angles).T
    n = len(angles)
    rx = np.zeros((n, 3, 3))
    ry = np.zeros((n, 3, 3))
    rz = np.zeros((n, 3, 3))
    rx[:, 0, 0] = 1
    rx[:, 1, 1] = cx
    rx[:, 1, 2] = -sx
    rx[:, 2, 1] = sx
    rx[:, 2, 2] = cx
    ry[:, 1, 1] = 1
    ry[:, 0, 0] = cy
    ry[:, 0, 2] = sy
    ry[:, 2, 0] = -sy
    ry[:, 2, 2] = cy
    rz[:, 2, 2] = 1
    rz[:, 0, 0] = cz
    rz[:, 0, 1] = -sz
    rz[:, 1, 0] = sz
    rz[:, 1, 1] = cz
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = rz @ ry @ rx
    out[:, :3, 3] = trans
    out[:, 3, 3] = 1.0
    return out
