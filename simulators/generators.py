"""Speaker generators: other mechanisms behind the same plans, timing and truth, so that the
evaluation can be run on data whose coarticulation is known (``docs/speaker-model.md``).

Every generator speaks the :class:`~simulators.speaker.SyntheticSpeaker`'s plans with its
schedule (beats, phase, jitter) and per-execution articulatory target noise, and reports truth
the same way (production instants at the minima of the articulation speed, visibility,
determinacy). They differ in where the in-context targets come from and how the curve is drawn:

* ``task-dynamics`` — the default speaker (pliancy springs between neighbouring targets, critically
  damped articulators);
* ``null-context`` — the same dynamics, but every viseme has one target whatever its neighbours
  (no springs): all coarticulation comes from the dynamics' smoothing;
* ``position-only`` — the same dynamics, targets shifted by a fixed amount for each position in
  the utterance (first, second, ... viseme), never by the neighbouring visemes;
* ``dominance`` — a Cohen–Massaro speaker: the PC curve is the dominance-weighted blend of the
  isolated targets (known magnitudes and rates per viseme), no dynamics;
* ``constraint`` — the paper's model itself: the curve is the constraint QP (ranges, γ, Eq. 2.7,
  at rest at both ends; ``toolkit.synthesis``) through the execution's in-context centres, with a
  known library (centres: the default speaker's noise-free in-context targets; ranges: ±
  :data:`RANGE_HALF_WIDTH` execution-noise sd around them; γ: the smallest feasible per take).

The last two draw PC curves directly, not articulations: their utterances have no articulatory
trajectory (``params`` is NaN), so they can feed ``simulate-corpus`` but not the camera scene.
"""

from __future__ import annotations

import numpy as np

from visemecap.kinematics import ARTICULATION_HZ

from .speaker import PRESETS, STIFFNESS, SyntheticSpeaker, Utterance, _rng

GENERATORS = ("task-dynamics", "constraint", "dominance", "null-context", "position-only")
ARTICULATORY = ("task-dynamics", "null-context", "position-only")  # usable by the camera scene

POSITION_SHIFT = 0.5  # position-only: sd of each position's shift, in units of rep_sigma
RANGE_HALF_WIDTH = 1.5  # constraint: a range is the centre ± this many execution-noise sd
DOMINANCE_RATE = (14.0, 20.0)  # dominance: theta before / after the centre at 100 spm, 1/s
DOMINANCE_EXPONENT = 1.0
REST_RATE = 6.0  # dominance: the rest's rate, 1/s (it takes over only far from every viseme)


class NullContextSpeaker(SyntheticSpeaker):
    """Every viseme's target is its isolated one plus execution noise, whatever the context."""

    generator = "null-context"

    def _context_targets(self, seqs, taus, rng_list):
        return self._noisy_targets(seqs, rng_list)


class PositionOnlySpeaker(NullContextSpeaker):
    """Targets shifted by a fixed vector per position in the utterance (not by neighbours)."""

    generator = "position-only"

    def _context_targets(self, seqs, taus, rng_list):
        base, stiff = self._noisy_targets(seqs, rng_list)
        n = base.shape[1]
        if seqs and len(seqs[0]) > 1:  # a held viseme has no position
            shift = self._position_shifts(n)
            moving = np.array([[v != "NEUTRAL" for v in s] for s in seqs])[..., None]
            base = base + shift[None] * moving
        return base, stiff

    def _position_shifts(self, n: int) -> np.ndarray:
        rng = _rng(self.seed, self.preset.name, f"position-shift/{n}")
        return rng.normal(size=(n, len(self.preset.rep_sigma))) * (
            POSITION_SHIFT * np.array(self.preset.rep_sigma)
        )


class _PcSpaceSpeaker(SyntheticSpeaker):
    """A generator that draws PC curves directly from targets and the schedule."""

    def _curves(self, plan, times, tau, onset, offset, eff_pc, rest_pc) -> np.ndarray:
        raise NotImplementedError

    def _simulate(self, plans, randomness: bool) -> list[Utterance]:
        p = self.preset
        rest_pc = self.pcs_of(self._targets["NEUTRAL"])
        out = []
        for pl in plans:
            rng = _rng(self.seed, p.name, pl.key) if randomness else None
            tau, onset, offset = self._schedule(pl, rng)
            eff, _stiff = self._targets_of(pl, tau, rng)
            eff_pc = self.pcs_of(eff)  # (n, 7)
            times = np.arange(self._n_frames(pl)) / self.fps
            pcs = self._curves(pl, times, tau, onset, offset, eff_pc, rest_pc)
            inst, visible, determinate = self._instants(pl, pcs, onset, tau, ARTICULATION_HZ)
            produced = np.stack([np.interp(inst, times, pcs[:, j]) for j in range(7)], axis=1)
            params = np.full((len(times), len(p.omega)), np.nan)
            out.append(
                Utterance(
                    pl, times, pcs, params, inst, eff_pc, produced, tau, visible, determinate, self
                )
            )
        return out

    def markers_head(self, params):
        raise ValueError(
            f"the {self.generator!r} generator draws PC curves, not articulations: it has no "
            f"markers; use one of {', '.join(ARTICULATORY)} for the camera scene"
        )


class DominanceSpeaker(_PcSpaceSpeaker):
    """Cohen–Massaro: F(t) = Σ D_s T_s / Σ D_s, D_s = α_s exp(−θ |t − t_s|^c), with the isolated
    targets (plus execution noise), α_s the viseme's mean stiffness, θ before / after the centre
    :data:`DOMINANCE_RATE` scaled with the tempo, and the rest at both ends of the window."""

    generator = "dominance"

    def _targets_of(self, plan, tau, rng):
        return self._noisy_targets([plan.sequence], [rng])[0][0], None

    def dominance_parameters(self, viseme: str) -> tuple[float, float, float, float]:
        """(α, θ before, θ after, c) of a viseme at 100 spm."""
        alpha = float(np.exp(np.mean(np.log(STIFFNESS[viseme]))))
        return alpha, DOMINANCE_RATE[0], DOMINANCE_RATE[1], DOMINANCE_EXPONENT

    def _curves(self, plan, times, tau, onset, offset, eff_pc, rest_pc):
        tempo = max(plan.speed_spm, 100) / 100.0
        seg_t = np.concatenate([[times[0]], tau, [times[-1]]])
        targets = np.vstack([rest_pc, eff_pc, rest_pc])  # (k, 7)
        par = np.array([self.dominance_parameters(v) for v in plan.sequence])
        alpha = np.concatenate([[1.0], par[:, 0], [1.0]])
        before = np.concatenate([[REST_RATE], par[:, 1] * tempo, [REST_RATE]])
        after = np.concatenate([[REST_RATE], par[:, 2] * tempo, [REST_RATE]])
        c = np.concatenate([[1.0], par[:, 3], [1.0]])
        dt = seg_t[None, :] - times[:, None]  # (n, k), > 0 before a centre
        log_d = np.log(alpha) - np.where(dt > 0, before, after) * np.abs(dt) ** c
        d = np.exp(log_d - log_d.max(axis=1, keepdims=True))
        return (d @ targets) / d.sum(axis=1, keepdims=True)


class ConstraintSpeaker(_PcSpaceSpeaker):
    """The paper's constraint QP through the execution's in-context centres, inside the known
    ranges (nominal in-context centre ± :data:`RANGE_HALF_WIDTH` noise sd), γ the smallest
    feasible, Eq. 2.7 as printed, at rest in the neutral face at both ends of the window."""

    generator = "constraint"

    def _targets_of(self, plan, tau, rng):
        return SyntheticSpeaker._context_targets(self, [plan.sequence], tau[None], [rng])[0][
            0
        ], None

    def range_half_width(self) -> np.ndarray:
        """(7,) PC half-width of every range: RANGE_HALF_WIDTH sd of the execution noise."""
        if not hasattr(self, "_half"):
            rng = np.random.default_rng(0)
            rest = self._targets["NEUTRAL"]
            draws = rest + rng.normal(size=(512, len(rest))) * np.array(self.preset.rep_sigma)
            self._half = RANGE_HALF_WIDTH * self.pcs_of(draws).std(axis=0)
        return self._half

    def _curves(self, plan, times, tau, onset, offset, eff_pc, rest_pc):
        from visemecap.toolkit.synthesis import SynthesisConfig, Targets, synthesize

        if plan.kind == "static":  # a hold: the same target at its start, middle and end
            inst = np.array([onset[0], tau[0], offset[0]])
            centre = np.repeat(eff_pc, 3, axis=0)
            nominal = np.repeat(self.pcs_of(self._targets[plan.sequence[0]])[None], 3, axis=0)
        else:
            inst = tau
            centre = eff_pc
            planned = self._schedule(plan, None)[0]  # the known library: no jitter, no noise
            nominal = self.pcs_of(
                SyntheticSpeaker._context_targets(self, [plan.sequence], planned[None], [None])[0][
                    0
                ]
            )
        half = self.range_half_width()
        targets = Targets(
            inst, centre, nominal - half, nominal + half, start_s=times[0], end_s=times[-1]
        )
        # the execution's centre can lie outside the known range: the range wins (Eq. 2.4)
        cfg = SynthesisConfig(gamma="auto", start_value=rest_pc, end_value=rest_pc)
        return synthesize(targets, cfg).evaluate(times)


_CLASSES = {
    "task-dynamics": SyntheticSpeaker,
    "null-context": NullContextSpeaker,
    "position-only": PositionOnlySpeaker,
    "dominance": DominanceSpeaker,
    "constraint": ConstraintSpeaker,
}


def make_speaker(generator: str = "task-dynamics", preset="female", **kwargs) -> SyntheticSpeaker:
    """A speaker of ``generator`` (one of :data:`GENERATORS`) with the preset's timing."""
    if generator not in _CLASSES:
        raise ValueError(f"unknown generator {generator!r}; use one of {', '.join(GENERATORS)}")
    if isinstance(preset, str) and preset not in PRESETS:
        raise ValueError(f"unknown speaker preset {preset!r}; use one of {sorted(PRESETS)}")
    return _CLASSES[generator](preset, **kwargs)
