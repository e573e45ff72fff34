"""Baselines beyond Table 4: other ways to draw a curve through the same viseme targets.

The paper compares its constraint model with "a simple spline curve fitted through the
targets". Table 4's spline experiments (0, 4–6) are evaluated as the least-curvature spline on
the QP's own knots (the QP with its constraints switched off). These baselines are independent
of the QP (no knots, no mu, no gamma) and each has its own experiment number in the
``baseline`` table of ``configs/experiments.toml``:

* ``interpolating-spline`` — the spline as the paper writes it: the cubic spline through the
  viseme centres at the labelled instants, at rest at the ends (first derivative zero;
  ``scipy.interpolate.CubicSpline(bc_type="clamped")``). Over the whole take the rest value
  (static NEUTRAL) at the take's first and last frame are two more interpolated points.
* ``dominance`` — Cohen & Massaro's dominance functions (1993): every segment s (a viseme at
  its labelled instant t_s) has a dominance D_s(t) = α_s exp(−θ_s |t − t_s|^c_s), with one rate
  θ before the centre (anticipation) and one after (carry-over), and the curve is the blend
  F(t) = Σ D_s(t) T_s / Σ D_s(t). The parameters (T, α, θ_before, θ_after, c) are fitted by
  ``scipy.optimize.least_squares`` to the recorded curves of the training takes, either per
  viseme (``context = "free"``, the usual tuning) or per VCV item and position
  (``context = "item"``: every viseme in every context its own parameters; sequences whose
  item has no fit, e.g. words, use the context-free fit). Over the whole take the rest
  (static NEUTRAL, α fixed at 1) is a segment at the take's first and last frame.
* ``task-dynamics`` — a critically damped second-order system x'' = ω²(u − x) − 2ω x' at rest
  in the rest value, driven by a piecewise constant target u: the viseme centres, each
  commanded ``lead`` s before its instant, and the rest again ``hold`` s after the last one.
  Closed form: x(t) = u_0 + Σ_i (u_i − u_{i−1}) s(t − σ_i), s(τ) = 1 − (1 + ωτ) e^{−ωτ} for
  τ > 0. ω, lead and hold are fitted (least squares) on the training takes, per PC.

The fitted parameters are computed once per library (session, or cross-validation fold) by
:func:`fit_baselines` and travel with the evaluation job; :func:`baseline_curves` is pure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from threadpoolctl import threadpool_limits

from visemecap.config_files import load_toml
from visemecap.corpus import BASELINE_CONTEXTS, BASELINE_METHODS, ExperimentsFile
from visemecap.errors import InputError
from visemecap.paths import CONFIGS

METHODS = BASELINE_METHODS
CONTEXTS = BASELINE_CONTEXTS
REST = "NEUTRAL"
ITEM_NFEV = 30  # per-item fits start from the context-free one and take at most this many steps
FIT_FPS = 15.0  # the training curves are sampled at this rate for fitting (they are band-limited
# to ~10 Hz; 15 Hz keeps the least-squares problems small)
TR_SOLVER = "lsmr"  # iterative trust-region steps: an SVD of the Jacobian per step costs more
SPARSE_MIN_ENTRIES = 200_000  # Jacobians with at least this many entries are passed as CSR

# dominance parameters per key: target T, log alpha, log theta before, log theta after, c
_DOM_LOWER = np.array([-np.inf, -4.0, -2.0, -2.0, 0.5])
_DOM_UPPER = np.array([np.inf, 4.0, 9.0, 9.0, 3.0])
_DOM_INIT = np.array([0.0, 0.0, np.log(20.0), np.log(20.0), 1.0])
# task dynamics per PC: log omega (rad/s), lead (s), hold (s)
_TD_LOWER = np.array([np.log(2.0), -0.15, -0.3])
_TD_UPPER = np.array([np.log(200.0), 0.4, 0.8])
_TD_INIT = np.array([np.log(25.0), 0.08, 0.1])


@dataclass(frozen=True)
class BaselineExperiment:
    """A row of the ``baseline`` table: ``number`` (after Table 4's), ``method`` (one of
    :data:`METHODS`), ``viseme_type`` (the library centres it interpolates; "fitted" for the
    dominance model, whose targets are its own), ``context`` ("free" | "item", dominance)."""

    number: int
    method: str
    viseme_type: str
    context: str = "free"

    @property
    def interpolation(self) -> str:
        return self.method

    @property
    def enhanced(self) -> bool:
        return False

    @property
    def range_type(self) -> str:
        return "none"

    @property
    def label(self) -> str:
        if self.method == "dominance":
            ctx = "per viseme" if self.context == "free" else "per item and position"
            return f"{self.number}: dominance functions, fitted {ctx}"
        centres = "static" if self.viseme_type == "static" else f"coart. T{self.viseme_type[-1]}"
        name = {"interpolating-spline": "interpolating spline", "task-dynamics": "task dynamics"}
        return f"{self.number}: {centres}, {name[self.method]}"


def load_baselines() -> tuple[BaselineExperiment, ...]:
    """The ``baseline`` rows of ``configs/experiments.toml``, numbered after Table 4."""
    rows = load_toml(CONFIGS / "experiments.toml", ExperimentsFile).baseline
    return tuple(BaselineExperiment(r.number, r.method, r.viseme_type, r.context) for r in rows)


# --------------------------------------------------------------------------------------------
# the three curves (pure functions of their parameters)
# --------------------------------------------------------------------------------------------
def interpolating_spline(points_s, values, at_s) -> np.ndarray:
    """Cubic spline through ``values`` (k,) or (k, m) at ``points_s`` (k,) s, first derivative
    zero at both ends (clamped), sampled at ``at_s`` (n,) -> (n,) or (n, m)."""
    return CubicSpline(np.asarray(points_s, float), values, bc_type="clamped")(at_s)


def dominance_blend(at_s, centres_s, targets, alpha, theta_before, theta_after, c) -> np.ndarray:
    """Cohen–Massaro blend F(t) = Σ_s D_s(t) T_s / Σ_s D_s(t).

    Parameters
    ----------
    at_s : (..., n) sample times, s.
    centres_s, targets, alpha, theta_before, theta_after, c : (..., k) per segment: its
        centre time (s), target, magnitude, rates before / after the centre (1/s^c) and
        exponent. Leading dimensions broadcast (a batch of takes).

    Returns
    -------
    (..., n) the blended curve.
    """
    centres_s, targets, alpha, theta_before, theta_after, c = (
        np.asarray(v, float)[..., None, :]
        for v in (centres_s, targets, alpha, theta_before, theta_after, c)
    )
    tau = centres_s - np.asarray(at_s, float)[..., :, None]  # (..., n, k): > 0 before a centre
    theta = np.where(tau > 0, theta_before, theta_after)
    log_d = np.log(alpha) - theta * np.abs(tau) ** c
    # normalised in the log domain: far from every centre each D_s underflows, their ratios do not
    d = np.exp(log_d - log_d.max(axis=-1, keepdims=True))
    return (d * targets).sum(axis=-1) / d.sum(axis=-1)


def critically_damped(at_s, switch_s, targets, start, omega) -> np.ndarray:
    """Response of x'' = ω²(u − x) − 2ω x', at rest in ``start`` before the first switch, to
    a target u that steps to ``targets[..., i]`` at ``switch_s[..., i]``.

    Parameters
    ----------
    at_s : (..., n) s; switch_s, targets : (..., k); start : (...,) or float; omega : rad/s.

    Returns
    -------
    (..., n).
    """
    targets = np.asarray(targets, float)
    prev = np.concatenate(
        [np.asarray(start, float)[..., None] + 0 * targets[..., :1], targets[..., :-1]], axis=-1
    )
    tau = np.asarray(at_s)[..., :, None] - np.asarray(switch_s)[..., None, :]
    wt = omega * np.maximum(tau, 0.0)
    step = np.where(tau > 0, 1.0 - (1.0 + wt) * np.exp(-wt), 0.0)
    return np.asarray(start, float)[..., None] + (step * (targets - prev)[..., None, :]).sum(-1)


# --------------------------------------------------------------------------------------------
# fitting on training takes
# --------------------------------------------------------------------------------------------
@dataclass
class DominanceFit:
    """Fitted dominance parameters: ``keys`` -> row of ``params`` (n_keys, n_pcs, 5) with
    columns T, log α, log θ_before, log θ_after, c; ``rms`` (n_pcs,) of the fit."""

    keys: dict
    params: np.ndarray
    rms: np.ndarray


@dataclass
class BaselineFits:
    """Everything the fitted baselines need for one library: ``pcs`` the PC columns they were
    fitted on (0-based), ``dominance`` context -> fit (``"item"`` -> {item: fit}),
    ``task_dynamics`` viseme type -> (n_pcs, 3) parameters (log ω, lead, hold)."""

    pcs: tuple[int, ...]
    dominance_free: DominanceFit | None = None
    dominance_item: dict = field(default_factory=dict)
    task_dynamics: dict = field(default_factory=dict)


def _sample(take, fps=FIT_FPS):
    step = max(1, int(round(1.0 / (FIT_FPS * float(np.median(np.diff(take.times_s)))))))
    return take.times_s[::step], take.pcs[::step]


def _segments(take, rest: bool, key_of) -> tuple[np.ndarray, list]:
    """Segment centre times (k,) and keys of a take (with rest segments at both ends)."""
    times = list(np.asarray(take.instants_s, float))
    keys = [key_of(take, i) for i in range(len(take.sequence))]
    if rest:
        times = [float(take.times_s[0])] + times + [float(take.times_s[-1])]
        keys = [REST] + keys + [REST]
    return np.array(times), keys


def _dominance_stacks(takes, key_of, rest: bool):
    """The fitting data of a dominance fit: ``keys`` key -> row, ``free`` (n_keys, 5) the
    parameters fitted (the rest's target and magnitude are fixed), and ``stacks``: per group
    of takes with the same sample and segment counts, (times (B, n), curves (B, n, n_pcs),
    segment centres (B, k), segment key rows (B, k))."""
    batches: dict = {}
    keys: dict = {}
    for t in takes:
        ts, ys = _sample(t)
        seg_t, seg_k = _segments(t, rest, key_of)
        for k in seg_k:
            keys.setdefault(k, len(keys))
        batches.setdefault((len(ts), len(seg_t)), []).append(
            (ts, ys, seg_t, [keys[k] for k in seg_k])
        )
    free = np.ones((len(keys), 5), bool)
    if REST in keys:
        free[keys[REST], :2] = False  # the rest's target is the neutral face, its alpha 1
    stacks = [
        tuple(np.stack([np.asarray(b[i]) for b in group]) for i in range(4))
        for group in batches.values()
    ]
    return keys, free, stacks


def _fit_dominance(
    takes,
    pcs,
    rest_value,
    key_of,
    rest: bool,
    start=None,
    max_nfev: int = 100,
    sparse_jacobian: bool | None = None,
) -> DominanceFit:
    """Least-squares fit of the dominance parameters of every key the takes use.

    ``start`` (key -> (n_pcs, 5) or None) gives starting values (the context-free fit for the
    per-item fits); otherwise the targets start at the mean recorded value at the key's
    instants and the rates at 20 /s. ``sparse_jacobian``: True hands the solver the Jacobian
    as a CSR matrix (a sample depends only on its own take's segments: about a quarter of the
    entries of the context-free problem are structural non-zeros), False as the same entries
    in a dense array; None (default) chooses sparse from :data:`SPARSE_MIN_ENTRIES` entries
    on (the per-item problems are small: there the dense products cost less)."""
    keys, free, stacks = _dominance_stacks(takes, key_of, rest)
    n_keys = len(keys)
    pattern = _JacobianPattern(stacks, n_keys, free)
    if sparse_jacobian is None:
        sparse_jacobian = pattern.shape[0] * pattern.shape[1] >= SPARSE_MIN_ENTRIES
    params = np.zeros((n_keys, len(pcs), 5))
    rms = np.zeros(len(pcs))
    for j, pc in enumerate(pcs):
        init = np.tile(_DOM_INIT, (n_keys, 1))
        # initial targets: the mean recorded value at the key's instants
        sums = np.zeros(n_keys)
        counts = np.zeros(n_keys)
        for t in takes:
            seg_t, seg_k = _segments(t, rest, key_of)
            vals = np.interp(seg_t, t.times_s, t.pcs[:, j])
            np.add.at(sums, [keys[k] for k in seg_k], vals)
            np.add.at(counts, [keys[k] for k in seg_k], 1)
        init[:, 0] = sums / np.maximum(counts, 1)
        if REST in keys:
            init[keys[REST], 0] = rest_value[pc]
        if start is not None:
            for k, row in keys.items():
                got = start(k)
                if got is not None:
                    init[row] = got[j]

        def unpack(x, init=init):
            p = init.copy()
            p[free] = x
            return p

        residuals, jacobian = _dominance_problem(stacks, pattern, unpack, j, sparse_jacobian)
        lo = np.broadcast_to(_DOM_LOWER, (n_keys, 5))[free]
        hi = np.broadcast_to(_DOM_UPPER, (n_keys, 5))[free]
        x0 = np.clip(init[free], lo + 1e-9, hi - 1e-9)
        sol = least_squares(
            residuals,
            x0,
            jac=jacobian,
            bounds=(lo, hi),
            method="trf",
            tr_solver=TR_SOLVER,
            x_scale="jac",
            max_nfev=max_nfev,
        )
        params[:, j] = unpack(sol.x)
        rms[j] = float(np.sqrt(np.mean(sol.fun**2)))
    return DominanceFit(keys, params, rms)


class _JacobianPattern:
    """Where the partials of :func:`_blend_partials` go in the Jacobian of the free
    parameters: the CSR structure is the same at every x, so each evaluation only scatters
    values (``np.bincount`` sums a key's entries when it is used twice in one take, e.g. the
    rest at both ends or a repeated vowel, in a fixed order)."""

    def __init__(self, stacks, n_keys: int, free: np.ndarray):
        col_of = np.full(n_keys * 5, -1)
        col_of[free.ravel()] = np.arange(int(free.sum()))
        rows, cols, offset = [], [], 0
        for ts, _ys, _seg, idx in stacks:
            b, n = ts.shape
            k = idx.shape[1]
            r = offset + np.arange(b * n).reshape(b, n)
            rows.append(np.broadcast_to(r[:, :, None, None], (b, n, k, 5)).ravel())
            c = idx[:, None, :, None] * 5 + np.arange(5)
            cols.append(np.broadcast_to(col_of[c], (b, n, k, 5)).ravel())
            offset += b * n
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self.keep = cols >= 0  # entries of the fixed rest target and magnitude are dropped
        self.shape = (offset, int(free.sum()))
        # one CSR slot per distinct (row, col); entries of a slot are summed into it
        flat = rows[self.keep] * self.shape[1] + cols[self.keep]
        slots, self.slot_of = np.unique(flat, return_inverse=True)
        self.indices = (slots % self.shape[1]).astype(np.int32)
        self.indptr = np.searchsorted(slots // self.shape[1], np.arange(offset + 1)).astype(
            np.int32
        )

    def matrix(self, parts: list, sparse: bool):
        """The Jacobian (n_rows, n_free) from each stack's partials (B, n, k, 5)."""
        values = np.concatenate([p.ravel() for p in parts])[self.keep]
        data = np.bincount(self.slot_of, weights=values, minlength=len(self.indices))
        jac = csr_matrix((data, self.indices, self.indptr), shape=self.shape)
        return jac if sparse else jac.toarray()


def _dominance_problem(stacks, pattern: _JacobianPattern, unpack, j: int, sparse: bool):
    """Residual and Jacobian functions of one PC's dominance fit. The partials are computed
    with the residual and kept for the Jacobian, which the solver asks for at the same x."""
    last: dict = {}

    def evaluate(x):
        if last.get("x") is None or not np.array_equal(last["x"], x):
            p = unpack(x)
            out = [_blend_partials(ts, seg_t, p[idx]) for ts, _ys, seg_t, idx in stacks]
            last.update(x=np.array(x), out=out)
        return last["out"]

    def residuals(x):
        return np.concatenate(
            [(f - ys[..., j]).ravel() for (f, _), (_t, ys, _s, _i) in zip(evaluate(x), stacks)]
        )

    def jacobian(x):
        return pattern.matrix([part for _f, part in evaluate(x)], sparse)

    return residuals, jacobian


def _blend_partials(at_s, centres_s, q):
    """The dominance blend (B, n) of parameter rows ``q`` (B, k, 5) (T, log α, log θ_before,
    log θ_after, c) and its partial derivatives (B, n, k, 5) with respect to them."""
    tau = centres_s[:, None, :] - at_s[:, :, None]  # (B, n, k)
    before = tau > 0
    theta = np.exp(np.where(before, q[:, None, :, 2], q[:, None, :, 3]))
    c = q[:, None, :, 4]
    a = np.abs(tau)
    pw = np.where(a > 0, a**c, 0.0)
    log_d = q[:, None, :, 1] - theta * pw
    d = np.exp(log_d - log_d.max(axis=-1, keepdims=True))
    w = d / d.sum(axis=-1, keepdims=True)
    f = (w * q[:, None, :, 0]).sum(axis=-1)
    g = w * (q[:, None, :, 0] - f[..., None])  # dF / d log D_s
    part = np.empty(w.shape + (5,))
    part[..., 0] = w
    part[..., 1] = g
    part[..., 2] = np.where(before, -g * theta * pw, 0.0)
    part[..., 3] = np.where(before, 0.0, -g * theta * pw)
    part[..., 4] = -g * theta * pw * np.log(np.where(a > 0, a, 1.0))
    return f, part


def _viseme_key(take, i):
    return take.sequence[i]


def _item_key(take, i):
    return (take.item, i)


def _td_targets(take, library, viseme_type, speed, context, cache):
    from visemecap.toolkit.extraction.targets import targets_for_sequence

    key = (take.sequence, viseme_type)
    if key not in cache:
        cache[key] = targets_for_sequence(
            take.sequence, library, viseme_type, "none", speed, False, context=context
        ).centre
    return cache[key]


def _td_switches(instants, params_lead, params_hold, rest: bool):
    """Switch times (..., k[+1]) of the task-dynamic target."""
    if rest:
        return np.concatenate(
            [instants - params_lead[..., None], instants[..., -1:] + params_hold[..., None]],
            axis=-1,
        )
    return instants[..., 1:] - params_lead[..., None]


def _td_curve(at, instants, centres, rest_value, p, rest: bool):
    """Task-dynamic curve of one PC: p = (log ω, lead, hold)."""
    omega, lead, hold = np.exp(p[0]), p[1], p[2]
    sw = _td_switches(instants, np.asarray(lead), np.asarray(hold), rest)
    if rest:
        tg = np.concatenate([centres, np.full(centres.shape[:-1] + (1,), rest_value)], axis=-1)
        return critically_damped(at, sw, tg, np.full(centres.shape[:-1], rest_value), omega)
    return critically_damped(at, sw, centres[..., 1:], centres[..., 0], omega)


def _fit_task_dynamics(takes, pcs, library, viseme_type, speed, context, rest, rest_value):
    cache: dict = {}
    groups: dict = {}
    for t in takes:
        ts, ys = _sample(t)
        c = _td_targets(t, library, viseme_type, speed, context, cache)
        groups.setdefault((len(ts), len(t.instants_s)), []).append((ts, ys, t.instants_s, c))
    stacks = [tuple(np.stack([g[i] for g in grp]) for i in range(4)) for grp in groups.values()]
    out = np.zeros((len(pcs), 3))
    for j, pc in enumerate(pcs):

        def residuals(p, j=j, pc=pc):
            return np.concatenate(
                [
                    (_td_curve(ts, inst, c[..., pc], rest_value[pc], p, rest) - ys[..., j]).ravel()
                    for ts, ys, inst, c in stacks
                ]
            )

        sol = least_squares(residuals, _TD_INIT, bounds=(_TD_LOWER, _TD_UPPER), method="trf")
        out[j] = sol.x
    return out


def fit_baselines(
    takes, library, speed_spm, pcs, experiments, span: str = "take", context: str = "vcv"
) -> BaselineFits:
    """Fit the fitted baselines among ``experiments`` (BaselineExperiment) on the training
    ``takes`` (LabelledTake with all 7 PCs or with the columns ``pcs``), with ``library``'s rest."""
    pcs = tuple(pcs)
    rest = span == "take"
    rest_value = np.asarray(library.cell("type0", REST).centre, float)
    cols = [t.pcs.shape[1] for t in takes]
    if cols and cols[0] == 7:
        takes = [_with_columns(t, pcs) for t in takes]
    fits = BaselineFits(pcs)
    methods = {(e.method, e.context, e.viseme_type) for e in experiments}
    if not takes:
        return fits
    # One BLAS thread: the products are at most a few MB, and on a shared machine a threaded
    # BLAS makes each one wait for cores (measured 5-8x slower at load 10); it also makes the
    # sums, hence the solver's path, depend on the thread count.
    with threadpool_limits(limits=1, user_api="blas"):
        _fit_into(fits, takes, library, speed_spm, methods, context, rest, rest_value)
    return fits


def _fit_into(fits, takes, library, speed_spm, methods, context, rest, rest_value) -> None:
    """Fill ``fits`` with the fitted baselines ``methods`` asks for ((method, context, viseme
    type) triples)."""
    pcs = fits.pcs
    if any(m == "dominance" for m, _c, _v in methods):  # per item falls back to it
        fits.dominance_free = _fit_dominance(takes, pcs, rest_value, _viseme_key, rest)
    if any(m == "dominance" and c == "item" for m, c, _v in methods):
        by_item: dict = {}
        for t in takes:
            by_item.setdefault(t.item, []).append(t)
        free_fit = fits.dominance_free

        def start_from(sequence):
            def start(key):  # an item's (item, position) starts from its viseme's fit
                row = free_fit.keys.get(REST if key == REST else sequence[key[1]])
                return None if row is None else free_fit.params[row]

            return start

        fits.dominance_item = {
            item: _fit_dominance(
                ts, pcs, rest_value, _item_key, rest, start_from(ts[0].sequence), ITEM_NFEV
            )
            for item, ts in by_item.items()
        }
    for m, _c, vt in methods:
        if m == "task-dynamics":
            fits.task_dynamics[vt] = _fit_task_dynamics(
                takes, pcs, library, vt, speed_spm, context, rest, rest_value
            )


def _with_columns(take, pcs):
    from .inputs import select_pcs

    return select_pcs(take, pcs)


# --------------------------------------------------------------------------------------------
# curves of one take for the evaluation
# --------------------------------------------------------------------------------------------
def baseline_curves(take, job, experiments, pcs, sample_s, cache: dict):
    """Curves (n_samples, len(experiments) * len(pcs)) of the baselines for one take, and
    meta (experiment, pc column, pc) per column. ``pcs`` are 0-based PCs whose columns j in
    ``take.pcs`` are their positions; the fits (``job.fits``) were made on the same PCs."""
    from visemecap.toolkit.extraction.targets import targets_for_sequence

    st = job.settings
    rest = st.span == "take"
    inst = np.asarray(take.instants_s, float)
    t0, t1 = float(take.times_s[0]), float(take.times_s[-1])
    rest_value = np.asarray(job.library.cell("type0", REST).centre, float)
    values, meta = [], []
    for exp in experiments:
        if exp.method == "dominance":
            fit = job.fits.dominance_free if job.fits is not None else None
            key_of = _viseme_key
            if exp.context == "item" and take.item in job.fits.dominance_item:
                fit, key_of = job.fits.dominance_item[take.item], _item_key
            if fit is None:
                raise InputError(f"experiment {exp.number}: no dominance fit for this library")
            seg_t, seg_k = _segments(take, rest, key_of)
            missing = [k for k in seg_k if k not in fit.keys]
            if missing:
                raise InputError(
                    f"take {take.take_id}: experiment {exp.number} has no dominance "
                    f"parameters for {missing[0]!r} (not in the training takes)"
                )
            idx = [fit.keys[k] for k in seg_k]
            for j, pc in enumerate(pcs):
                q = fit.params[idx, job.fits.pcs.index(pc)]
                values.append(
                    dominance_blend(
                        sample_s,
                        seg_t,
                        q[:, 0],
                        np.exp(q[:, 1]),
                        np.exp(q[:, 2]),
                        np.exp(q[:, 3]),
                        q[:, 4],
                    )
                )
                meta.append((exp.number, j, pc))
            continue
        key = ("baseline-centres", take.sequence, exp.viseme_type)
        if key not in cache:
            cache[key] = targets_for_sequence(
                take.sequence,
                job.library,
                exp.viseme_type,
                "none",
                job.speed_spm,
                False,
                context=job.context,
            ).centre
        centres = cache[key]
        for j, pc in enumerate(pcs):
            c = centres[:, pc]
            if exp.method == "interpolating-spline":
                if rest:
                    pts = np.concatenate([[t0], inst, [t1]])
                    val = np.concatenate([[rest_value[pc]], c, [rest_value[pc]]])
                else:
                    pts, val = inst, c
                values.append(interpolating_spline(pts, val, sample_s))
            else:
                p = job.fits.task_dynamics[exp.viseme_type][job.fits.pcs.index(pc)]
                values.append(_td_curve(sample_s, inst, c, rest_value[pc], p, rest))
            meta.append((exp.number, j, pc))
    return np.column_stack(values) if values else np.zeros((len(sample_s), 0)), meta
