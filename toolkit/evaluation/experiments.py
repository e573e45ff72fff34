"""The paper's Section 5 evaluation: every Table 4 experiment synthesises every take, and the
synthetic curve is compared with the recorded one.

For a take and an experiment:

* the **instants** are the take's labelled ones (manual labels where it has them, automatic
  otherwise; never the simulator's truth);
* **centres and ranges** come from the viseme library with the experiment's viseme type and
  range type, and **local acceleration bounds** (enhanced experiments 10–15) from Type 4, all
  through :func:`toolkit.extraction.targets.targets_for_sequence` (VCV cells for a VCV take, the
  paper's word rules for a word);
* the curve is the **spline** baseline or the **constraint** QP (Table 4's interpolation), with
  the global limit gamma of :class:`EvaluationSettings`. By default (``span="take"``) it runs
  over the whole take and starts and ends at rest in the speaker's neutral face (Table 1; the
  "neutral state such as silence" of the paper is the library's static NEUTRAL viseme), and is
  compared with the recorded curve over every frame of the take. ``span="utterance"`` runs it
  from the first to the last labelled instant (the carriers t … t of ``taNat``, as in the
  paper's Figure 5), at rest on those targets, and compares those frames;
* the comparison gives the **RMS**, **Pearson r**, and the **DTW distance** (dtaidistance's
  banded DTW, Sakoe–Chiba band of ``dtw_window_s``, compiled in :mod:`.dtw`) for curves that are
  not aligned.

:func:`evaluate_job` is the unit of parallel work (a list of takes with one library); it is a
pure function of its inputs, so local processes and a Dask cluster give identical results.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from visemecap.corpus import Experiment, load_corpus
from visemecap.errors import InputError, VisemecapError
from visemecap.toolkit.extraction.library import LabelledTake, VisemeLibrary
from visemecap.toolkit.extraction.targets import targets_for_sequence
from visemecap.toolkit.synthesis.model import SynthesisConfig, Targets
from visemecap.toolkit.synthesis.solve import one_blas_thread

from .baselines import BaselineExperiment, baseline_curves, load_baselines
from .dtw import dtw_distances
from .solver import TakeCurves, TakeProblem, solve_take_problem, solve_takes

#: Columns of a result block that an analysis file stores (``evaluation/<set>`` tables).
STORED_COLUMNS = (
    "experiment",
    "take_id",
    "pc",
    "rms",
    "corr",
    "dtw",
    "rms_utterance",
    "status",
    "gamma",
)
#: Columns of a result block, in the order of ``rms.csv`` after speaker, speed and set.
RESULT_COLUMNS = STORED_COLUMNS + ("item", "repetition", "label_source")
GAMMA_RULES = ("data", "auto")
#: Eq. 2.7 variants: S''(t_i) = 0 at every target as printed; S'(t_i) = 0 instead (a turning
#: point at every target, the aim the paper states for Eq. 2.7; the equality rows are added by
#: :func:`.solver.zero_velocity_structure`); or no condition at the targets.
TARGET_ACCEL = ("as-printed", "zero-velocity", "off")
TABLE4 = tuple(range(16))
#: Table 4's experiments and the baselines beyond it (``configs/experiments.toml``).
ALL_EXPERIMENTS = TABLE4 + tuple(b.number for b in load_baselines())


def experiment_by_number(number: int) -> Experiment | BaselineExperiment:
    """A Table 4 experiment or a baseline of the ``baseline`` table, by its number."""
    if number in TABLE4:
        return load_corpus().experiment(number)
    for b in load_baselines():
        if b.number == number:
            return b
    raise InputError(
        f"no experiment {number}; Table 4 has 0-15, the baselines "
        f"{', '.join(str(b.number) for b in load_baselines())}"
    )


SPANS = ("utterance", "take")


@dataclass(frozen=True)
class EvaluationSettings:
    """How curves are synthesised and compared (reported with every result).

    Parameters
    ----------
    pcs : 0-based PCs to evaluate (``(0,)`` = PC1, the paper's; ``range(7)`` = all).
    experiments : experiment numbers to run: Table 4's 0-15 and the baselines beyond it
        (:data:`ALL_EXPERIMENTS`, ``configs/experiments.toml``).
    gamma_rule : "data" — per speaker and speed, the ``gamma_percentile`` of |S''| of that
        speaker's recorded VCV curves (``toolkit.synthesis.gamma_from_curves``), raised for a
        take to the smallest feasible gamma where its constraints need more (counted as
        ``gamma-raised``); "auto" — the smallest feasible gamma of each take (the most damped
        curve its ranges allow); or a number (units/s², every PC).
    mu, knots_per_gap : the synthesis engine's smoothness weight and knot placement.
    dtw_window_s : Sakoe–Chiba band of the DTW distance, s.
    span : "take" (default) — the curve runs over the whole take, at rest in the neutral face
        (static NEUTRAL) at both ends (Table 1), and is compared over every frame;
        "utterance" — it runs from the first to the last labelled instant (the carriers t … t),
        at rest on the first and last targets, and is compared over those frames.
    """

    pcs: tuple[int, ...] = (0,)
    experiments: tuple[int, ...] = ALL_EXPERIMENTS
    gamma_rule: str | float = "data"
    gamma_percentile: float = 95.0
    mu: float = 1e-6
    knots_per_gap: int = 2
    dtw_window_s: float = 0.05
    span: str = "take"
    target_accel: str = "as-printed"  # Eq. 2.7: one of TARGET_ACCEL
    global_accel: bool = True  # Eq. 2.6 (switched off only in the report's ablation)

    @property
    def zero_accel(self) -> bool:
        """Eq. 2.7 as printed: S''(t_i) = 0 at every target."""
        return self.target_accel == "as-printed"

    @property
    def zero_velocity(self) -> bool:
        """The zero-velocity variant: S'(t_i) = 0 at every target."""
        return self.target_accel == "zero-velocity"

    def __post_init__(self):
        if self.span not in SPANS:
            raise InputError(f"span must be one of {', '.join(SPANS)}, got {self.span!r}")
        if isinstance(self.gamma_rule, str) and self.gamma_rule not in GAMMA_RULES:
            raise InputError(
                f"gamma rule must be 'data', 'auto' or a number, got {self.gamma_rule!r}"
            )
        if self.target_accel not in TARGET_ACCEL:
            raise InputError(
                f"target_accel must be one of {', '.join(TARGET_ACCEL)}, got {self.target_accel!r}"
            )
        if not self.pcs or any(not 0 <= p < 7 for p in self.pcs):
            raise InputError(f"PCs must be among 1-7, got {[p + 1 for p in self.pcs]}")

    def describe(self) -> dict:
        rule = self.gamma_rule
        if rule == "data":
            rule = (
                f"data: {self.gamma_percentile:g}th percentile of |S''| of the speaker's "
                f"recorded VCV curves at that speed (Savitzky-Golay, 50 ms); raised per take "
                f"to the smallest feasible gamma where the constraints need more"
            )
        elif rule == "auto":
            rule = "auto: smallest feasible gamma per take and PC (bisection, 0.1 %)"
        else:
            rule = f"fixed: {float(rule):g} units/s^2"
        return {
            "pcs": [p + 1 for p in self.pcs],
            "experiments": list(self.experiments),
            "gamma_rule": rule,
            "mu": self.mu,
            "knots_per_gap": self.knots_per_gap,
            "knot_placement": f"breakpoints at the domain ends and every labelled instant, "
            f"{self.knots_per_gap} further knots equally spaced in each gap",
            "span": "the whole take, at rest in the neutral face (static NEUTRAL) at both "
            "ends; compared over every frame"
            if self.span == "take"
            else "from the first to the last labelled instant (the carriers t ... t), at "
            "rest on the first and last targets (centre, moved into the range when "
            "outside it); compared over those frames",
            "dtw_window_s": self.dtw_window_s,
            "target_accel": {
                "as-printed": "Eq. 2.7 as printed: S''(t_i) = 0 at every target",
                "zero-velocity": "zero-velocity: S'(t_i) = 0 at every target instead of Eq. 2.7 "
                "(a turning point at each target, the aim stated for Eq. 2.7)",
                "off": "off: no condition on S'' at the targets (Eq. 2.7 dropped)",
            }[self.target_accel],
        }


@dataclass
class Job:
    """One unit of work: ``takes`` evaluated with ``library`` at ``speed_spm``; ``gamma`` (7,)
    per PC for the "data" rule (None otherwise); ``context`` "vcv" or "word"."""

    takes: list[LabelledTake]
    library: VisemeLibrary
    speed_spm: float
    gamma: np.ndarray | None
    settings: EvaluationSettings
    context: str = "vcv"
    tag: dict = field(default_factory=dict)  # carried through to the result (speaker, set, ...)
    fits: object = None  # baselines.BaselineFits of the fitted baselines (dominance, dynamics)


@dataclass
class ResultBlock:
    """Rows of results: ``columns`` name -> (n_rows,) array, see :data:`RESULT_COLUMNS`;
    ``errors`` take_id -> message for takes that could not be evaluated at all."""

    columns: dict[str, np.ndarray]
    tag: dict
    errors: dict = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        return len(self.columns["rms"])


def compare(synthetic: np.ndarray, recorded: np.ndarray, window: int):
    """RMS, Pearson r and DTW distance of curves sampled at the same instants.

    Parameters
    ----------
    synthetic, recorded : (n,) or (n, m) curves (column against column).
    window : Sakoe–Chiba band of the DTW, frames.

    Returns
    -------
    rms, corr, dtw : floats, or (m,) arrays. RMS = sqrt(mean((s - r)^2)); r is NaN when a
    curve is constant; the DTW distance is dtaidistance's (square root of the summed squared
    differences along the best warping path within the band; :mod:`.dtw`), so it is at most
    sqrt(n)·RMS.
    A curve with NaN (an infeasible synthesis) gives NaN for all three.
    """
    one = np.ndim(synthetic) == 1
    s = np.asarray(synthetic, float).reshape(len(synthetic), -1)
    r = np.asarray(recorded, float).reshape(len(recorded), -1)
    d = s - r
    rms = np.sqrt(np.mean(d * d, axis=0))
    ss, rr = s - s.mean(axis=0), r - r.mean(axis=0)
    den = np.sqrt(np.sum(ss * ss, axis=0) * np.sum(rr * rr, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(den > 0, np.sum(ss * rr, axis=0) / den, np.nan)
    dist = np.where(np.isfinite(rms), dtw_distances(s, r, window), np.nan)
    if one:
        return float(rms[0]), float(corr[0]), float(dist[0])
    return rms, corr, dist


def _gamma_for(settings: EvaluationSettings, gamma: np.ndarray | None, pc: int) -> float:
    """The requested gamma of a PC; NaN = the smallest feasible ("auto")."""
    rule = settings.gamma_rule
    if rule == "auto":
        return np.nan
    if rule == "data":
        if gamma is None:
            raise InputError("gamma rule 'data' needs the speaker's gamma (gamma_from_curves)")
        return float(gamma[pc])
    return float(rule)


def evaluate_job(job: Job, batched: bool = True) -> ResultBlock:
    """Run the job's experiments over its takes (see the module docstring). Pure.

    ``batched``: the syntheses of all the job's takes solved together
    (:func:`.solver.solve_takes`); False: take by take (:func:`.solver.solve_take`, the
    previous implementation, kept for the comparison of ``benchmarks/evaluate.py``)."""
    settings = job.settings
    exps = [experiment_by_number(n) for n in settings.experiments]
    table4 = [e for e in exps if not isinstance(e, BaselineExperiment)]
    cache: dict = {}
    rows: dict[str, list] = {c: [] for c in RESULT_COLUMNS}
    errors: dict[str, str] = {}
    curves: list = [None] * len(job.takes)
    if table4:
        problems: dict[int, TakeProblem] = {}
        metas: dict[int, list] = {}
        for i, take in enumerate(job.takes):
            try:
                problems[i], metas[i] = _take_problem(take, job, table4, cache, settings.pcs)
            except VisemecapError as exc:
                curves[i] = exc
        order = sorted(problems)
        # matrices of tens of rows: a threaded BLAS only waits for cores on a shared machine
        with one_blas_thread():
            if batched:
                solved = solve_takes([problems[i] for i in order])
            else:
                solved = [_solve_one(problems[i]) for i in order]
        for i, c in zip(order, solved):
            curves[i] = c if isinstance(c, Exception) else (c, metas[i])
    for take, done in zip(job.takes, curves):
        try:
            if isinstance(done, Exception):
                raise done
            _evaluate_take(take, job, exps, cache, rows, done)
        except VisemecapError as exc:  # a take whose cells the library lacks, bad labels
            errors[take.take_id] = str(exc)
    columns = {
        c: np.asarray(
            v,
            dtype=object
            if c in ("take_id", "status", "item", "label_source")
            else float
            if c in ("rms", "corr", "dtw", "rms_utterance", "gamma")
            else int,
        )
        for c, v in rows.items()
    }
    return ResultBlock(columns, dict(job.tag), errors)


def _solve_one(tp: TakeProblem):
    """:func:`.solver.solve_take` of one take, its error returned (as :func:`solve_takes`)."""
    try:
        return solve_take_problem(tp)
    except VisemecapError as exc:
        return exc


def _sequence_targets(take: LabelledTake, job: Job, exp: Experiment, cache: dict):
    key = (take.sequence, exp.number)
    if key not in cache:
        cache[key] = targets_for_sequence(
            take.sequence,
            job.library,
            exp.viseme_type,
            exp.range_type,
            job.speed_spm,
            exp.enhanced,
            context=job.context,
        )
    return cache[key]


def _neutral(job: Job, cache: dict) -> np.ndarray:
    """The rest value (7,) the curves start and end at: the static NEUTRAL viseme."""
    if "neutral" not in cache:
        cache["neutral"] = np.asarray(job.library.cell("type0", "NEUTRAL").centre, float)
    return cache["neutral"]


def _check_instants(take: LabelledTake, settings: EvaluationSettings) -> np.ndarray:
    """The take's labelled instants (k,) s, refused unless one per viseme, increasing and
    inside the take."""
    inst = np.asarray(take.instants_s, float)
    if len(inst) != len(take.sequence):
        raise InputError(
            f"take {take.take_id}: {len(inst)} labels for the {len(take.sequence)} "
            f"visemes {' '.join(take.sequence)}; relabel it"
        )
    t0, t1 = float(take.times_s[0]), float(take.times_s[-1])
    if not (t0 < inst[0] and inst[-1] < t1) or np.any(np.diff(inst) <= 0):
        raise InputError(
            f"take {take.take_id}: labelled instants must increase and lie inside "
            f"the take ({t0:.3f}-{t1:.3f} s); relabel it"
        )
    return inst


def _take_problem(take: LabelledTake, job: Job, exps: list[Experiment], cache: dict, pcs):
    """The synthesis problems of ``exps`` x ``pcs`` for one take, sampled at the compared frames.

    Returns (TakeProblem, meta) with meta (experiment, pc column, pc) per column, spline
    experiments first (see :mod:`.solver` for how the columns share one QP structure)."""
    settings = job.settings
    inst = _check_instants(take, settings)
    whole = settings.span == "take"
    t0, t1 = float(take.times_s[0]), float(take.times_s[-1])
    neutral = _neutral(job, cache) if whole else None
    cols = {"spline": [], "constraints": []}  # (experiment, j, pc, centre, lo, hi, acc, start, end)
    for exp in exps:
        st = _sequence_targets(take, job, exp, cache)
        if exp.interpolation == "constraints" and exp.range_type == "none":
            raise InputError(
                f"experiment {exp.number}: constraints without ranges are not "
                f"supported by the evaluation (Table 4 has none)"
            )
        for j, pc in enumerate(pcs):
            centre, lo, hi = st.centre[:, pc], st.lower[:, pc], st.upper[:, pc]
            acc = None if st.accel_bound is None else st.accel_bound[:, pc]
            if whole:  # at rest in the neutral face at both ends of the take
                start = end = float(neutral[pc])
            elif exp.interpolation == "spline":  # at rest on the first and last centres
                start, end = float(centre[0]), float(centre[-1])
            else:  # ... moved into their ranges where a centre lies outside (static centres)
                start = float(np.clip(centre[0], lo[0], hi[0]))
                end = float(np.clip(centre[-1], lo[-1], hi[-1]))
            cols[exp.interpolation].append((exp.number, j, pc, centre, lo, hi, acc, start, end))
    spline = spline_cfg = constrained = cfg = gamma = None
    if cols["spline"]:
        c = cols["spline"]
        centre = np.column_stack([x[3] for x in c])
        if whole:
            spline = Targets(inst, centre, centre, centre, start_s=t0, end_s=t1)
        else:
            # the first and last centres are boundary values, the inner ones are interpolated
            # (same breakpoints as the QP's, hence the same knots)
            inner = centre[1:-1]
            spline = Targets(
                inst[1:-1], inner, inner, inner, start_s=float(inst[0]), end_s=float(inst[-1])
            )
        spline_cfg = SynthesisConfig(
            boundary=True,
            ranges=False,
            local_accel=False,
            global_accel=False,
            zero_accel=False,
            gamma=None,
            mu=settings.mu,
            knots_per_gap=settings.knots_per_gap,
            start_value=np.array([x[7] for x in c]),
            end_value=np.array([x[8] for x in c]),
        )
    if cols["constraints"]:
        c = cols["constraints"]
        n = len(inst)
        acc = np.column_stack([np.full(n - 1, np.inf) if x[6] is None else x[6] for x in c])
        constrained = Targets(
            inst,
            np.column_stack([x[3] for x in c]),
            np.column_stack([x[4] for x in c]),
            np.column_stack([x[5] for x in c]),
            accel_bounds=acc,
            start_s=t0 if whole else None,
            end_s=t1 if whole else None,
        )
        cfg = SynthesisConfig(
            boundary=True,
            ranges=True,
            local_accel=bool(np.isfinite(acc).any()),
            global_accel=settings.global_accel,
            zero_accel=settings.zero_accel,
            gamma="auto" if settings.global_accel else None,
            mu=settings.mu,
            knots_per_gap=settings.knots_per_gap,
            start_value=np.array([x[7] for x in c]),
            end_value=np.array([x[8] for x in c]),
        )
        gamma = np.array(
            [_gamma_for(settings, job.gamma, x[2]) if settings.global_accel else np.inf for x in c],
            float,
        )
    times = take.times_s if whole else take.times_s[_span(take)]
    problem = TakeProblem(
        spline, spline_cfg, constrained, cfg, gamma, times, zero_velocity=settings.zero_velocity
    )
    meta = [x[:3] for x in cols["spline"]] + [x[:3] for x in cols["constraints"]]
    return problem, meta


def _all_curves(take: LabelledTake, job: Job, exps, cache: dict, pcs, table4_curves=None):
    """Curves of Table 4's experiments (the QP and its spline) and of the baselines.

    ``table4_curves``: (TakeCurves, meta) of Table 4's experiments when already solved."""
    table4 = [e for e in exps if not isinstance(e, BaselineExperiment)]
    others = [e for e in exps if isinstance(e, BaselineExperiment)]
    times = take.times_s if job.settings.span == "take" else take.times_s[_span(take)]
    parts, meta = [], []
    if table4:
        if table4_curves is None:
            problem, meta = _take_problem(take, job, table4, cache, pcs)
            table4_curves = (_solve_one(problem), meta)
            if isinstance(table4_curves[0], Exception):
                raise table4_curves[0]
        curves, meta = table4_curves
        parts.append(curves)
    if others:
        _check_instants(take, job.settings)
        values, bmeta = baseline_curves(take, job, others, pcs, times, cache)
        m = len(bmeta)
        parts.append(TakeCurves(values, ["ok"] * m, np.full(m, np.nan)))
        meta = meta + bmeta
    return TakeCurves(
        np.hstack([p.values for p in parts]),
        [s for p in parts for s in p.status],
        np.concatenate([p.gamma for p in parts]),
    ), meta


def _span(take: LabelledTake) -> np.ndarray:
    """Frames from the first to the last labelled instant (bool mask)."""
    return (take.times_s >= take.instants_s[0]) & (take.times_s <= take.instants_s[-1])


def _evaluate_take(
    take: LabelledTake,
    job: Job,
    exps: list[Experiment],
    cache: dict,
    rows: dict[str, list],
    table4_curves=None,
) -> None:
    settings = job.settings
    curves, meta = _all_curves(take, job, exps, cache, settings.pcs, table4_curves)
    fps = 1.0 / float(np.median(np.diff(take.times_s)))
    window = int(round(settings.dtw_window_s * fps))
    recorded = take.pcs if settings.span == "take" else take.pcs[_span(take)]
    js = [j for (_n, j, _pc) in meta]
    rms, corr, dist = compare(curves.values, recorded[:, js], window)
    # also the RMS over the labelled span only (first to last instant): with span="take" it
    # shows how much of the RMS comes from the rest before and after the utterance
    inner = _span(take) if settings.span == "take" else slice(None)
    d = curves.values[inner] - recorded[inner][:, js]
    rms_utt = np.sqrt(np.mean(d * d, axis=0))
    m = len(meta)
    rows["experiment"] += [number for (number, _j, _pc) in meta]
    rows["take_id"] += [take.take_id] * m
    rows["pc"] += [pc + 1 for (_n, _j, pc) in meta]
    rows["rms"] += rms.tolist()
    rows["corr"] += corr.tolist()
    rows["dtw"] += dist.tolist()
    rows["rms_utterance"] += rms_utt.tolist()
    rows["status"] += list(curves.status)
    rows["gamma"] += curves.gamma.tolist()
    rows["item"] += [take.item] * m
    rows["repetition"] += [take.repetition] * m
    rows["label_source"] += [take.label_source] * m


def synthesize_take(
    take: LabelledTake,
    library: VisemeLibrary,
    speed_spm: float,
    experiments: list[int],
    settings: EvaluationSettings,
    gamma: np.ndarray | None,
    context: str = "vcv",
    pc_index: int = 0,
    fits=None,
):
    """Synthetic curves of one take for a few experiments, for plotting (Figure 5).

    ``take.pcs`` holds the columns of ``settings.pcs``; ``pc_index`` picks one of them.
    Returns (times (n,), recorded (n,), {experiment: curve (n,)}) over the compared span
    (infeasible experiments left out).
    """
    job = Job([take], library, speed_spm, gamma, settings, context, fits=fits)
    exps = [experiment_by_number(n) for n in experiments]
    if fits is None:
        exps = [
            e
            for e in exps
            if not (isinstance(e, BaselineExperiment) and e.method != "interpolating-spline")
        ]
    pc = settings.pcs[pc_index]
    curves, meta = _all_curves(take, job, exps, {}, (pc,))
    out = {
        number: curves.values[:, col]
        for col, (number, _j, _pc) in enumerate(meta)
        if np.all(np.isfinite(curves.values[:, col]))
    }
    sel = slice(None) if settings.span == "take" else _span(take)
    return take.times_s[sel], take.pcs[sel, pc_index], out
