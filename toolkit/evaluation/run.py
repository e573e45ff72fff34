"""The whole evaluation of several analysis files: jobs for every set asked for, run in
parallel, gathered into one table, with the statistics of every speaker, speed, set and PC.

Sets (the ``set`` column of ``rms.csv``):

* ``vcv`` — the paper's first evaluation: every VCV take with its own session's library;
* ``word`` — the paper's second: the Table 6 word takes, with the word rules;
* ``vcv-loro`` — ``--crossval``: leave-one-repetition-out libraries (:mod:`.crossval`);
* ``vcv-loco`` — ``--loco``: leave-contexts-out libraries, the left-out items' cells from
  coarser data (:mod:`.crossval`); the fitted baselines are not run in this set (their fits
  would be made again for every fold);
* ``vcv-xspk-<speaker>`` — ``--cross-speaker``: the library of <speaker> at the same speed;
* ``vcv-xspd-<speed>`` — ``--cross-speed``: the same speaker's library (and gamma) at <speed>.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from visemecap import __version__
from visemecap.errors import InputError

from . import crossval, words
from .baselines import BaselineExperiment, fit_baselines
from .experiments import TABLE4, EvaluationSettings, Job, ResultBlock, experiment_by_number
from .inputs import Session, load_session, select_pcs
from .paired import judge_design
from .parallel import run_jobs, run_tasks
from .stats import Analysis, analyse

DEFAULT_CHUNK = 48  # takes per job: ~0.3 s of work, a few hundred kB to send


@dataclass(frozen=True)
class Options:
    """What to run beyond the paper's VCV and word evaluations, and where."""

    settings: EvaluationSettings = EvaluationSettings()
    words: bool = True
    crossval: bool = False
    loco: bool = False
    cross_speaker: bool = False
    cross_speed: bool = False
    workers: int | None = None
    scheduler: str | None = None
    chunk: int = DEFAULT_CHUNK
    ablation: bool = False
    #: the paper's Levene / ANOVA / Tukey per set and PC (off only where nothing reads them:
    #: the model-recovery matrix is decided by the design-aware verdicts)
    paper_statistics: bool = True


#: The report's ablation: the constraint experiments with coarticulated centres (7, 9) and their
#: spline twins (4, 6), re-run on every ABLATION_STEP-th VCV take without Eq. 2.7 and/or 2.6, to
#: show which constraint makes the constraint model lose to the spline (if it does).
ABLATION_EXPERIMENTS = (4, 6, 7, 9)
ABLATION_STEP = 6
ABLATION_VARIANTS = (
    ("as evaluated", True, True),
    ("without Eq. 2.7 (S''=0 at targets)", False, True),
    ("without Eq. 2.6 (gamma)", True, False),
    ("without both", False, False),
)


#: The report's sensitivity table: experiments 7 and 9 (and their splines 4, 6, 17, 19, which
#: do not depend on gamma or Eq. 2.7) on every SENSITIVITY_STEP-th VCV take, over this grid.
SENSITIVITY_EXPERIMENTS = (4, 6, 7, 9, 17, 19)
SENSITIVITY_STEP = 12
SENSITIVITY_GRID = {
    "target_accel": ("as-printed", "zero-velocity", "off"),
    "gamma_percentile": (90.0, 95.0, 99.0),
    "mu": (1e-6, 1e-4),
    "knots_per_gap": (2, 4),
}


@dataclass
class SetResult:
    """Results of one speaker, speed and set: ``columns`` as in :data:`RESULT_COLUMNS`,
    ``stats`` PC (1-based) -> :class:`~.stats.Analysis` (None where it cannot be computed,
    with the reason in ``stats_errors``)."""

    speaker: str
    speed_spm: float
    set: str
    library: str  # whose library synthesised the takes, e.g. "female 100 spm"
    columns: dict
    stats: dict = field(default_factory=dict)
    stats_errors: dict = field(default_factory=dict)
    design: dict = field(default_factory=dict)  # PC -> [paired.DesignVerdict] per finding

    @property
    def label(self) -> str:
        return f"{self.speaker} {self.speed_spm:g} spm"


@dataclass
class Evaluation:
    """Everything the report needs."""

    sessions: list[Session]
    results: list[SetResult]
    options: Options
    errors: dict  # (speaker, speed, set) -> {take_id: message}
    timings: dict  # stage -> seconds
    n_takes: int  # take evaluations run (takes x sets)
    ablation: list = field(default_factory=list)  # (session label, variant, {exp: mean RMS}, n)
    sensitivity: list = field(default_factory=list)  # (session, {setting: value}, {exp: RMS}, n)
    software_version: str = __version__

    def result(self, speaker: str, speed: float, set_name: str) -> SetResult | None:
        for r in self.results:
            if r.speaker == speaker and abs(r.speed_spm - speed) < 1e-9 and r.set == set_name:
                return r
        return None


def _chunks(takes, size):
    return [takes[i : i + size] for i in range(0, len(takes), size)]


def build_jobs(sessions: list[Session], options: Options) -> list[Job]:
    """Every job of the evaluation, in a fixed order (results do not depend on how they run)."""
    st = options.settings
    jobs: list[Job] = []
    fitted = [
        e
        for e in map(experiment_by_number, st.experiments)
        if isinstance(e, BaselineExperiment) and e.method != "interpolating-spline"
    ]
    fit_cache: dict = {}

    def fits_for(key, train, library, speed):
        """The fitted baselines of one library, fitted on its own VCV training takes."""
        if not fitted:
            return None
        if key not in fit_cache:
            fit_cache[key] = fit_baselines(train, library, speed, st.pcs, fitted, st.span)
        return fit_cache[key]

    def add(
        takes,
        session_lib: Session | None,
        library,
        gamma,
        rec: Session,
        set_name,
        context,
        lib_label,
        fits=None,
    ):
        # the targets are looked up at the library's speed (cross-speed: not the recording's)
        speed = session_lib.speed_spm if session_lib is not None else rec.speed_spm
        for part in _chunks([select_pcs(t, st.pcs) for t in takes], options.chunk):
            jobs.append(
                Job(
                    part,
                    library,
                    speed,
                    gamma,
                    st,
                    context,
                    tag={
                        "speaker": rec.speaker,
                        "speed": rec.speed_spm,
                        "set": set_name,
                        "library": lib_label,
                    },
                    fits=fits,
                )
            )

    def own_fits(s):
        return fits_for(s.label, s.of_kind("vcv"), s.library, s.speed_spm)

    for s in sessions:
        add(s.of_kind("vcv"), s, s.library, s.gamma, s, "vcv", "vcv", s.label, own_fits(s))
        if options.words and words.word_takes(s.takes):
            add(
                words.word_takes(s.takes),
                s,
                s.library,
                s.gamma,
                s,
                "word",
                words.CONTEXT,
                s.label,
                own_fits(s),
            )
        if options.crossval:
            for r, lib, test in crossval.loro_libraries(s):
                train = [t for t in s.of_kind("vcv") if t.repetition != r]
                add(
                    test,
                    s,
                    lib,
                    s.gamma,
                    s,
                    "vcv-loro",
                    "vcv",
                    f"{s.label} without repetition {r}",
                    fits_for((s.label, r), train, lib, s.speed_spm),
                )
        if options.loco:
            unfitted = replace(
                st,
                experiments=tuple(
                    e.number for e in map(experiment_by_number, st.experiments) if e not in fitted
                ),
            )
            for f, lib, test, _train in crossval.loco_libraries(s):
                for part in _chunks([select_pcs(t, st.pcs) for t in test], options.chunk):
                    jobs.append(
                        Job(
                            part,
                            lib,
                            s.speed_spm,
                            s.gamma,
                            unfitted,
                            "vcv",
                            tag={
                                "speaker": s.speaker,
                                "speed": s.speed_spm,
                                "set": "vcv-loco",
                                "library": f"{s.label} without the items of fold {f + 1}",
                            },
                        )
                    )
    # libraries of another speaker or another speed, at the same kind of takes
    crossings = (
        (
            options.cross_speaker,
            crossval.cross_speaker_pairs,
            "--cross-speaker needs analysis files of at least two speakers at the same speed",
            lambda lib: f"vcv-xspk-{lib.speaker}",
        ),
        (
            options.cross_speed,
            crossval.cross_speed_pairs,
            "--cross-speed needs analysis files of one speaker at two or more speeds",
            lambda lib: f"vcv-xspd-{lib.speed_spm:g}",
        ),
    )
    for wanted, make_pairs, missing, set_name in crossings:
        if not wanted:
            continue
        pairs = make_pairs(sessions)
        if not pairs:
            raise InputError(missing)
        for rec, lib in pairs:
            add(
                rec.of_kind("vcv"),
                lib,
                lib.library,
                lib.gamma,
                rec,
                set_name(lib),
                "vcv",
                lib.label,
                own_fits(lib),
            )
    return jobs


def ablation_jobs(sessions: list[Session], options: Options) -> list[Job]:
    jobs = []
    for s in sessions:
        takes = [select_pcs(t, options.settings.pcs[:1]) for t in s.of_kind("vcv")[::ABLATION_STEP]]
        for name, za, ga in ABLATION_VARIANTS:
            st = replace(
                options.settings,
                pcs=options.settings.pcs[:1],
                experiments=ABLATION_EXPERIMENTS,
                target_accel="as-printed" if za else "off",
                global_accel=ga,
            )
            for part in _chunks(takes, options.chunk):
                jobs.append(
                    Job(
                        part,
                        s.library,
                        s.speed_spm,
                        s.gamma,
                        st,
                        "vcv",
                        tag={"session": s.label, "variant": name},
                    )
                )
    return jobs


def sensitivity_jobs(sessions: list[Session], options: Options) -> list[Job]:
    """The sensitivity grid's jobs (PC1 of the evaluated PCs, every SENSITIVITY_STEP-th take)."""
    import itertools

    from .inputs import data_gamma

    st0 = options.settings
    pcs = st0.pcs[:1]
    jobs = []
    for s in sessions:
        vcv = s.of_kind("vcv")
        takes = [select_pcs(t, pcs) for t in vcv[::SENSITIVITY_STEP]]
        gammas = {}
        for acc, pct, mu, kpg in itertools.product(*SENSITIVITY_GRID.values()):
            if pct not in gammas:
                g = np.full(7, np.nan)
                g[list(pcs)] = data_gamma(vcv, list(pcs), pct)
                gammas[pct] = g
            st = replace(
                st0,
                pcs=pcs,
                experiments=SENSITIVITY_EXPERIMENTS,
                target_accel=acc,
                gamma_rule="data",
                gamma_percentile=pct,
                mu=mu,
                knots_per_gap=kpg,
            )
            tag = {
                "session": s.label,
                "variant": (
                    ("target_accel", acc),
                    ("gamma_percentile", pct),
                    ("mu", mu),
                    ("knots_per_gap", kpg),
                ),
            }
            for part in _chunks(takes, options.chunk):
                jobs.append(Job(part, s.library, s.speed_spm, gammas[pct], st, "vcv", tag=tag))
    return jobs


def _sensitivity_summary(blocks: Sequence[ResultBlock]) -> list:
    return [
        (label, dict(variant), means, n)
        for label, variant, means, n in _ablation_summary(blocks, SENSITIVITY_EXPERIMENTS)
    ]


def _ablation_summary(blocks: Sequence[ResultBlock], experiments=ABLATION_EXPERIMENTS) -> list:
    groups: dict = {}
    for b in blocks:
        groups.setdefault((b.tag["session"], b.tag["variant"]), []).append(b)
    out = []
    for (label, variant), bs in groups.items():
        e = np.concatenate([b.columns["experiment"] for b in bs])
        rms = np.concatenate([b.columns["rms"] for b in bs])
        out.append(
            (
                label,
                variant,
                {int(x): float(np.nanmean(rms[e == x])) for x in experiments},
                int(np.sum(e == e[0])),
            )
        )
    return out


def _gather(blocks: Sequence[ResultBlock]) -> tuple[list[SetResult], dict]:
    groups: dict[tuple, list[ResultBlock]] = {}
    for b in blocks:
        groups.setdefault((b.tag["speaker"], b.tag["speed"], b.tag["set"]), []).append(b)
    results, errors = [], {}
    for (speaker, speed, set_name), bs in groups.items():
        cols = {c: np.concatenate([b.columns[c] for b in bs]) for c in bs[0].columns}
        results.append(SetResult(speaker, speed, set_name, bs[0].tag["library"], cols))
        errs = {k: v for b in bs for k, v in b.errors.items()}
        if errs:
            errors[(speaker, speed, set_name)] = errs
    return results, errors


def statistics_task(item: tuple) -> tuple[Analysis | None, str]:
    """(values, experiments) -> (Analysis, "") or (None, why); a task for :func:`run_tasks`."""
    values, experiments = item
    try:
        return analyse(values, experiments), ""
    except InputError as exc:
        return None, str(exc)


def add_statistics(
    results: list[SetResult], workers=None, scheduler=None, paper: bool = True
) -> None:
    """Levene, ANOVA and Tukey per result and PC over Table 4's experiments (rows with a
    finite RMS only), in parallel
    (Tukey's p-values integrate the studentized range: ~2 s for 16 groups), and the
    design-aware paired verdicts of every finding (:mod:`.paired`). ``paper=False``: the
    design-aware verdicts only (``stats`` stays empty)."""
    if not paper:
        for r in results:
            for pc in sorted(set(int(p) for p in r.columns["pc"])):
                r.design[pc] = judge_design(r.columns, pc)
        return
    keys, items = [], []
    for r in results:
        cols = r.columns
        for pc in sorted(set(int(p) for p in cols["pc"])):
            # the paper's one-way analysis over Table 4's experiments only (its family of 16;
            # the baselines are judged by the paired comparisons)
            m = (cols["pc"] == pc) & np.isin(cols["experiment"], TABLE4)
            keys.append((r, pc))
            items.append((cols["rms"][m], cols["experiment"][m]))
    for (r, pc), (analysis, why) in zip(
        keys, run_tasks(statistics_task, items, workers, scheduler)
    ):
        r.stats[pc] = analysis
        if analysis is None:
            r.stats_errors[pc] = why
        # the design-aware verdicts: paired by take, blocked by item (they decide the findings)
        r.design[pc] = judge_design(r.columns, pc)


def evaluate(
    paths: Sequence,
    options: Options = Options(),
    progress: Callable[[int, int], None] | None = None,
) -> Evaluation:
    """Evaluate analysis files (each one speaker at one speed).

    ``progress(done_takes, total_takes)`` is called as jobs finish.
    """
    t0 = time.perf_counter()
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("give at least one analysis file")
    sessions = [
        load_session(p, options.settings.pcs, options.settings.gamma_percentile) for p in paths
    ]
    seen = {}
    for s in sessions:
        key = (s.speaker, s.speed_spm)
        if key in seen:
            raise InputError(
                f"{s.path} and {seen[key]} are both {s.label}; give one analysis "
                f"file per speaker and speed"
            )
        seen[key] = s.path
    t1 = time.perf_counter()
    jobs = build_jobs(sessions, options)
    t2 = time.perf_counter()
    total = sum(len(j.takes) for j in jobs)
    done = [0]

    def tick(n):
        done[0] += n
        if progress:
            progress(done[0], total)

    blocks = run_jobs(jobs, options.workers, options.scheduler, tick)
    t3 = time.perf_counter()
    results, errors = _gather(blocks)
    add_statistics(results, options.workers, options.scheduler, options.paper_statistics)
    t4 = time.perf_counter()
    ablation, sensitivity = [], []
    if options.ablation:
        ablation = _ablation_summary(
            run_jobs(ablation_jobs(sessions, options), options.workers, options.scheduler)
        )
        sensitivity = _sensitivity_summary(
            run_jobs(sensitivity_jobs(sessions, options), options.workers, options.scheduler)
        )
    t5 = time.perf_counter()
    return Evaluation(
        sessions,
        results,
        options,
        errors,
        {
            "load": t1 - t0,
            "jobs": t2 - t1,
            "synthesis": t3 - t2,
            "statistics": t4 - t3,
            "ablation": t5 - t4,
        },
        total,
        ablation=ablation,
        sensitivity=sensitivity,
    )
