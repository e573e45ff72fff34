"""The task-dynamics speaker's integration and instant search as they were before they were
rewritten as compiled loops, kept unchanged to pin the rewrite: on the same plans it must give
the same bits (curves, articulation, instants, visibility, determinacy).

Used by tests/simulators/test_speaker_loops.py and, as the same-run baseline, by
benchmarks/simulate.py.
"""

from __future__ import annotations

import numpy as np

from visemecap import default_face as df
from visemecap.kinematics import ARTICULATION_HZ, articulation_speed
from visemecap.simulators.speaker import (
    DETERMINATE_FRAMES,
    RAMP_S,
    REST_OMEGA_RATIO,
    REST_WEIGHT,
    STIFFNESS_SPEED_EXPONENT,
    STIFFNESS_SPEED_RANGE,
    SUBSTEPS,
    VISIBLE_DIP,
    SyntheticSpeaker,
    Utterance,
    UtterancePlan,
    _rng,
    _smoothstep,
)

STEP_BLOCK = 128  # integration steps whose activations are computed at once


class ReferenceSpeaker(SyntheticSpeaker):
    """:class:`SyntheticSpeaker` with the previous NumPy step loop and Python instant search."""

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
        x = np.zeros((len(plans), df.N_PARAMS))  # start at rest (neutral articulation)
        v = np.zeros_like(x)
        params = np.empty((len(plans), n_frames, df.N_PARAMS))
        params[:, 0] = x
        # the activation-weighted sums of every step as one (B, 1, n) @ (B, n, 3*8) product:
        # sum_i act_i s_i, sum_i act_i s_i e_i and sum_i act_i s_i^2
        weighted = np.concatenate((stiff, stiff * eff, stiff * stiff), axis=2)
        n_par = stiff.shape[2]
        n_steps = (n_frames - 1) * SUBSTEPS
        for first in range(1, n_steps + 1, STEP_BLOCK):
            steps = np.arange(first, min(first + STEP_BLOCK, n_steps + 1))
            # what the state does not enter (the activations, the blended target u, the
            # frequency and its decay) for a block of steps at once; the state's update below
            t = ((steps - 0.5) * dt)[:, None, None]  # target held over the step at its mid-point
            act = _smoothstep((t - onset) / RAMP_S) * _smoothstep((offset - t) / RAMP_S)
            sums = (act[:, :, None, :] @ weighted)[:, :, 0]  # (S, B, 3*8)
            wsum = sums[..., :n_par]
            u = sums[..., n_par : 2 * n_par] / (REST_WEIGHT + wsum)
            # A stiffer gesture is also a faster one (a spring's frequency grows with its
            # stiffness); with nothing active the weak rest attractor takes over. Damping stays
            # critical for the current frequency.
            s_mean = sums[..., 2 * n_par :] / np.maximum(wsum, 1e-12)
            speedup = np.clip(s_mean**STIFFNESS_SPEED_EXPONENT, *STIFFNESS_SPEED_RANGE)
            g = wsum / (REST_WEIGHT + wsum)
            om = omega * np.sqrt(g * speedup**2 + (1 - g) * REST_OMEGA_RATIO**2)
            decay = np.exp(-om * dt)
            for j, step in enumerate(steps.tolist()):
                e = x - u[j]
                k = v + om[j] * e
                x = u[j] + (e + k * dt) * decay[j]
                v = (v - om[j] * k * dt) * decay[j]
                if step % SUBSTEPS == 0:
                    params[:, step // SUBSTEPS] = x
        pcs = self._pc_map(params)
        targets_pc = self._pc_map(eff)
        times = np.arange(n_frames) / self.fps
        # the articulation speed of every curve at once (the same filter along each curve)
        speeds = articulation_speed(pcs, self.fps, ARTICULATION_HZ)
        out = []
        for b, pl in enumerate(plans):
            inst, visible, determinate = self._instants(
                pl, pcs[b], onset[b], tau[b], ARTICULATION_HZ, speeds[b]
            )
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
                    visible,
                    determinate,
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
        lag = 0.5 * (tau - onset)
        mid = 0.5 * (tau[1:] + tau[:-1])
        start = np.concatenate([[onset[0]], np.maximum(onset[1:], mid + lag[1:])])
        end = np.concatenate([mid, [tau[-1] + 0.15]]) + lag

        def minimum(i, d_start=0.0, d_end=0.0):
            lo = max(int(np.floor((start[i] + d_start) * self.fps)), 1)
            hi = min(int(np.ceil((end[i] + d_end) * self.fps)), len(pcs) - 2)
            seg = speed[lo : hi + 1]
            k = int(np.argmin(seg)) if len(seg) else 0
            if not 0 < k < len(seg) - 1:
                return None
            if min(seg[: k + 1].max(), seg[k:].max()) - seg[k] < VISIBLE_DIP:
                return None  # a shoulder of a movement that goes on, not a turn or a dwell
            den = seg[k - 1] - 2 * seg[k] + seg[k + 1]
            return lo + k + (0.5 * (seg[k - 1] - seg[k + 1]) / den if den > 0 else 0.0)

        out = np.empty(n)
        determinate = np.zeros(n, bool)
        j = self.preset.jitter_s
        moves = [(a, b) for a in (-j, 0.0, j) for b in (-j, 0.0, j) if a or b]
        for i in range(n):
            f = minimum(i)
            if f is None:
                # No dwell or turn inside the part: the viseme is not visibly produced; its
                # instant is the one the speaker aimed at, kept between its neighbours below.
                out[i], visible[i] = tau[i], False
                continue
            out[i] = f / self.fps
            moved = [minimum(i, a, b) for a, b in moves]
            determinate[i] = all(m is not None and abs(m - f) <= DETERMINATE_FRAMES for m in moved)
        # An unseen viseme's scheduled instant may fall beyond a seen neighbour's (production
        # lags the plan): keep it between its neighbours, half a frame clear of each.
        half = 0.5 / self.fps
        for i in np.flatnonzero(~visible):
            lo_t = out[i - 1] + half if i > 0 else -np.inf
            hi_t = out[i + 1] - half if i + 1 < len(out) else np.inf
            out[i] = min(max(out[i], lo_t), hi_t) if lo_t < hi_t else 0.5 * (lo_t + hi_t)
        return out, visible, determinate
