"""Dataclasses at the synthesis boundary: what goes in (targets, config) and what comes out.

Units: times in seconds; values in the units of the parameter being synthesised (a PC
coordinate); accelerations in those units per s².
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from visemecap.errors import InputError

from . import bspline

#: Names of the switchable constraint groups, in the order used in messages and files.
CONSTRAINT_GROUPS = ("boundary", "ranges", "local_accel", "global_accel", "zero_accel")
GROUP_TITLES = {
    "boundary": "boundary constraints (Table 1: start/end value, zero velocity and acceleration)",
    "ranges": "range constraints (Eq. 2.4)",
    "local_accel": "local acceleration limits (Eq. 2.5)",
    "global_accel": "global acceleration limit gamma (Eq. 2.6)",
    "zero_accel": "zero acceleration at targets (Eq. 2.7)",
}


_GROUPS_ON: dict[tuple, tuple[str, ...]] = {}


def _as_2d(name: str, value, n_rows: int, n_pcs: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] != n_rows or (n_pcs is not None and arr.shape[1] != n_pcs):
        want = f"({n_rows},)" + (f" or ({n_rows}, {n_pcs})" if n_pcs else " or (n, n_pcs)")
        raise InputError(f"targets: '{name}' has shape {np.shape(value)}, expected {want}")
    return arr


@dataclass(frozen=True)
class Targets:
    """Viseme targets of one utterance (one or several PCs sharing the instants).

    Parameters
    ----------
    times_s : (n,) strictly increasing instants t_i, s.
    centre : (n,) or (n, n_pcs) ideal targets V_i.
    lower, upper : like ``centre``: the range [V_i_min, V_i_max] of Eq. 2.4 (lower <= upper;
        the centre may lie outside, e.g. a static viseme with coarticulated ranges).
    a : like ``centre`` or None: over/under-articulation a_i in [-1, 1] (Eq. 2.3); None = 0.
    accel_bounds : (n-1,) or (n-1, n_pcs) or None: lambda of Eq. 2.5 for the segment
        [t_i, t_i+1], a magnitude in units/s²; ``inf`` or NaN leaves a segment free.
    start_s, end_s : domain of the curve; None = first / last instant.
    labels : optional viseme names, used in messages and plots.

    Arrays are stored 2-D, ``(n, n_pcs)``, whatever was given.
    """

    times_s: np.ndarray
    centre: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    a: np.ndarray | None = None
    accel_bounds: np.ndarray | None = None
    start_s: float | None = None
    end_s: float | None = None
    labels: tuple[str, ...] | None = None

    def __post_init__(self):
        t = np.asarray(self.times_s, dtype=float).ravel()
        # ndarray methods, not np.all / np.any: a take's problems build ~2 of these per take
        if len(t) < 1 or not np.isfinite(t).all():
            raise InputError("targets: need at least one finite target time")
        if (t[1:] <= t[:-1]).any():
            i = int(np.argmax(t[1:] <= t[:-1]))
            raise InputError(
                f"targets: times must be strictly increasing; target {i + 1} "
                f"({t[i + 1]:.6g} s) does not follow target {i} ({t[i]:.6g} s)"
            )
        n = len(t)
        centre = _as_2d("centre", self.centre, n, None)
        n_pcs = centre.shape[1]
        lower = _as_2d("lower", self.lower, n, n_pcs)
        upper = _as_2d("upper", self.upper, n, n_pcs)
        for name, arr in (("centre", centre), ("lower", lower), ("upper", upper)):
            if not np.isfinite(arr).all():
                raise InputError(f"targets: '{name}' has non-finite values")
        if (lower > upper).any():
            i, p = np.argwhere(lower > upper)[0]
            raise InputError(
                f"targets: target {i} (t={t[i]:.6g} s, PC {p + 1}) has min "
                f"{lower[i, p]:.6g} above max {upper[i, p]:.6g}"
            )
        if self.a is None:
            a = np.zeros_like(centre)
        else:
            a = _as_2d("a", self.a, n, n_pcs)
        if self.a is not None and not (np.abs(a) <= 1).all():  # NaN fails too
            raise InputError("targets: over/under-articulation 'a' must lie in [-1, 1]")
        acc = None
        if self.accel_bounds is not None and n > 1:
            acc = _as_2d("accel_bounds", self.accel_bounds, n - 1, n_pcs).copy()
            acc[np.isnan(acc)] = np.inf
            if (acc < 0).any():
                raise InputError("targets: accel_bounds are magnitudes and must be >= 0")
        start = t[0] if self.start_s is None else float(self.start_s)
        end = t[-1] if self.end_s is None else float(self.end_s)
        if not (start <= t[0] and end >= t[-1] and end > start):
            raise InputError(
                f"targets: the domain [{start:.6g}, {end:.6g}] s must contain every "
                f"target instant ({t[0]:.6g}..{t[-1]:.6g} s) and have positive length"
            )
        if self.labels is not None and len(self.labels) != n:
            raise InputError(f"targets: {len(self.labels)} labels for {n} targets")
        for k, v in dict(
            times_s=t,
            centre=centre,
            lower=lower,
            upper=upper,
            a=a,
            accel_bounds=acc,
            start_s=start,
            end_s=end,
        ).items():
            object.__setattr__(self, k, v)
        if self.labels is not None:
            object.__setattr__(self, "labels", tuple(self.labels))

    @property
    def n_targets(self) -> int:
        return len(self.times_s)

    @property
    def n_pcs(self) -> int:
        return self.centre.shape[1]

    @property
    def goal(self) -> np.ndarray:
        """V_i + a_i k_i of Eq. 2.2/2.3, shape ``(n, n_pcs)``."""
        k = np.where(self.a >= 0, self.upper - self.centre, self.centre - self.lower)
        return self.centre + self.a * k

    def pc(self, index: int) -> Targets:
        """The same targets restricted to one PC."""
        sl = slice(index, index + 1)
        return replace(
            self,
            centre=self.centre[:, sl],
            lower=self.lower[:, sl],
            upper=self.upper[:, sl],
            a=self.a[:, sl],
            accel_bounds=None if self.accel_bounds is None else self.accel_bounds[:, sl],
        )

    def to_dict(self) -> dict:
        return {
            "times_s": self.times_s.tolist(),
            "centre": self.centre.tolist(),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "a": self.a.tolist(),
            "accel_bounds": None
            if self.accel_bounds is None
            else [
                [None if not np.isfinite(v) else float(v) for v in row] for row in self.accel_bounds
            ],
            "start_s": self.start_s,
            "end_s": self.end_s,
            "labels": None if self.labels is None else list(self.labels),
        }


@dataclass(frozen=True)
class SynthesisConfig:
    """Which constraints are on and the model's parameters.

    Parameters
    ----------
    boundary : Table 1 (start/end value, zero velocity and zero acceleration at both ends).
    ranges : Eq. 2.4, S(t_i) in [lower_i, upper_i].
    local_accel : Eq. 2.5, |S''| <= lambda_i on [t_i, t_i+1] (where ``Targets.accel_bounds``
        gives one).
    global_accel : Eq. 2.6, |S''| <= gamma on the whole domain.
    zero_accel : Eq. 2.7, S''(t_i) = 0 at every target.
    gamma : float, (n_pcs,) array, or "auto" (smallest feasible gamma per PC, by bisection;
        see :mod:`toolkit.synthesis.gamma`). Required when ``global_accel`` is on.
    mu : weight of the smoothness term mu ∫S''² dt (units: s³, so the term is in value units²).
    start_value, end_value : boundary values epsilon (scalar or (n_pcs,)); None = the first /
        last target centre.
    knots_per_gap : knots between consecutive breakpoints (see :mod:`toolkit.synthesis.bspline`).
    """

    boundary: bool = True
    ranges: bool = True
    local_accel: bool = False
    global_accel: bool = True
    zero_accel: bool = True
    gamma: float | Sequence[float] | str | None = "auto"
    mu: float = 1e-6
    start_value: float | Sequence[float] | None = None
    end_value: float | Sequence[float] | None = None
    knots_per_gap: int = 2

    def __post_init__(self):
        if not (np.isfinite(self.mu) and self.mu > 0):
            raise InputError(f"mu must be a positive number (got {self.mu!r}); default 1e-6")
        if self.knots_per_gap < 1:
            raise InputError("knots_per_gap must be at least 1 (2 recommended)")
        if self.global_accel:
            if self.gamma is None:
                raise InputError(
                    "global_accel is on but gamma is not set: give a value, 'auto', "
                    "or a data-driven default (toolkit.synthesis.gamma.gamma_from_curves)"
                )
            if isinstance(self.gamma, str):
                if self.gamma != "auto":
                    raise InputError(f"gamma must be a number or 'auto', got {self.gamma!r}")
            elif np.any(~(np.asarray(self.gamma, float) >= 0)):
                raise InputError(f"gamma must be >= 0, got {self.gamma!r}")

    @property
    def constraints(self) -> tuple[str, ...]:
        """Names of the constraint groups switched on."""
        flags = (self.boundary, self.ranges, self.local_accel, self.global_accel, self.zero_accel)
        names = _GROUPS_ON.get(flags)
        if names is None:  # (a batch asks this of every problem: 32 combinations at most)
            names = _GROUPS_ON[flags] = tuple(g for g, on in zip(CONSTRAINT_GROUPS, flags) if on)
        return names

    def with_(self, **changes) -> SynthesisConfig:
        return replace(self, **changes)


@dataclass(frozen=True)
class SynthesisResult:
    """A synthesised trajectory: a clamped cubic B-spline per PC.

    Attributes
    ----------
    knots : full (clamped) knot vector, s, shape ``(n_ctrl + degree + 1,)``.
    degree : 3.
    control_points : ``(n_ctrl, n_pcs)``.
    status : ``"optimal"`` when every PC was solved to optimality (reference solvers may report
        ``"failed: ..."``); ``pc_status`` has one entry per PC.
    objective : ``(n_pcs,)`` Eq. 2.2 + mu ∫S''²; ``fit`` and ``smoothness`` are its two parts.
    gamma : ``(n_pcs,)`` the gamma used (NaN when the global limit is off).
    mu, constraints, solver : what produced it. ``targets`` and ``config`` are the inputs.
    """

    knots: np.ndarray
    degree: int
    control_points: np.ndarray
    status: str
    pc_status: tuple[str, ...]
    objective: np.ndarray
    fit: np.ndarray
    smoothness: np.ndarray
    gamma: np.ndarray
    mu: float
    constraints: tuple[str, ...]
    solver: str
    targets: Targets
    config: SynthesisConfig
    start_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    end_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, int))

    @property
    def domain_s(self) -> tuple[float, float]:
        return float(self.knots[0]), float(self.knots[-1])

    @property
    def ok(self) -> bool:
        return self.status in ("optimal", "converged")

    def evaluate(self, t, derivative: int = 0) -> np.ndarray:
        """S^(derivative)(t), shape ``(len(t), n_pcs)``; at rest outside the domain."""
        return bspline.evaluate(
            self.knots, self.control_points, np.atleast_1d(t), derivative, self.degree
        )

    def to_dict(self) -> dict:
        """Everything needed to re-evaluate the curve independently (JSON-ready)."""
        nan_to_none = lambda arr: [None if not np.isfinite(v) else float(v) for v in arr]  # noqa: E731
        return {
            "format": "visemecap.curve",
            "version": 1,
            "degree": self.degree,
            "knots": self.knots.tolist(),
            "control_points": self.control_points.T.tolist(),  # one list per PC
            "domain_s": list(self.domain_s),
            "targets": self.targets.to_dict(),
            "gamma": nan_to_none(self.gamma),
            "gamma_setting": self.config.gamma
            if isinstance(self.config.gamma, (str, type(None)))
            else np.atleast_1d(np.asarray(self.config.gamma, float)).tolist(),
            "mu": self.mu,
            "constraints": {g: g in self.constraints for g in CONSTRAINT_GROUPS},
            "start_value": self.start_value.tolist(),
            "end_value": self.end_value.tolist(),
            "knots_per_gap": self.config.knots_per_gap,
            "solver": self.solver,
            "status": self.status,
            "pc_status": list(self.pc_status),
            "objective": self.objective.tolist(),
            "fit": self.fit.tolist(),
            "smoothness": self.smoothness.tolist(),
        }
