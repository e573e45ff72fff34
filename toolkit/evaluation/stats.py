"""Statistics of an evaluation, laid out like the paper's Tables 5 and 7.

Per speaker, speed and set (e.g. the VCV takes, PC1) the RMS values of the experiments are the
groups of a one-way design:

* **Levene's test** for equal variances, the *classic* one (deviations from the group *mean*,
  ``scipy.stats.levene(center="mean")``; SciPy's default is the Brown–Forsythe median variant);
* **one-way ANOVA** on the experiment (``scipy.stats.f_oneway``): F with df1 = k − 1 groups and
  df2 = N − k, and its p-value;
* **Tukey's HSD** (``scipy.stats.tukey_hsd``'s statistic; the studentized range of all pairs
  evaluated at once by :mod:`.studentized_range`): every pair of experiments, the difference of
  their mean RMS, its 95 % family-wise confidence interval and adjusted p-value.

The functions take plain arrays and return dataclasses; they do no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

from visemecap.errors import InputError

from . import studentized_range


@dataclass(frozen=True)
class TestResult:
    """One test: ``test`` "levene" | "anova", F-type ``statistic`` (``df1``, ``df2``), ``p``."""

    test: str
    df1: int
    df2: int
    statistic: float
    p: float


@dataclass(frozen=True)
class PairComparison:
    """Tukey HSD for experiments ``a`` < ``b``: ``diff`` = mean(a) − mean(b), its family-wise
    confidence interval (``ci_low``, ``ci_high``) and adjusted ``p``."""

    a: int
    b: int
    diff: float
    ci_low: float
    ci_high: float
    p: float

    def significant(self, alpha: float = 0.05) -> bool:
        return self.p < alpha


@dataclass(frozen=True)
class GroupSummary:
    """Per experiment: ``n`` values, ``mean``, ``sd`` (ddof 1) and ``sem`` of the RMS."""

    experiment: int
    n: int
    mean: float
    sd: float
    sem: float


@dataclass(frozen=True)
class Analysis:
    """Statistics of one speaker, speed and set."""

    groups: tuple[GroupSummary, ...]
    levene: TestResult
    anova: TestResult
    pairs: tuple[PairComparison, ...]

    def pair(self, a: int, b: int) -> PairComparison:
        """The comparison of experiments ``a`` and ``b`` (diff = mean(a) − mean(b))."""
        for c in self.pairs:
            if (c.a, c.b) == (a, b):
                return c
            if (c.a, c.b) == (b, a):
                return PairComparison(a, b, -c.diff, -c.ci_high, -c.ci_low, c.p)
        raise KeyError(f"no comparison of experiments {a} and {b}")

    def mean(self, experiment: int) -> float:
        for g in self.groups:
            if g.experiment == experiment:
                return g.mean
        raise KeyError(f"no experiment {experiment}")


def _groups(values: np.ndarray, labels: np.ndarray) -> tuple[list[int], list[np.ndarray]]:
    values = np.asarray(values, float)
    labels = np.asarray(labels)
    if values.shape != labels.shape or values.ndim != 1:
        raise InputError(
            f"statistics: values {values.shape} and experiment labels "
            f"{labels.shape} must be 1-D of one length"
        )
    keep = np.isfinite(values)
    names = sorted(int(v) for v in np.unique(labels[keep]))
    groups = [values[keep & (labels == n)] for n in names]
    if len(groups) < 2:
        raise InputError(f"statistics: need at least two experiments with results, got {names}")
    small = [n for n, g in zip(names, groups) if len(g) < 2]
    if small:
        raise InputError(f"statistics: experiments {small} have fewer than two finite results")
    return names, groups


def levene_classic(groups: list[np.ndarray]) -> TestResult:
    """Levene's test with deviations from the group means (the 1960 test)."""
    w, p = sps.levene(*groups, center="mean")
    k, n = len(groups), sum(len(g) for g in groups)
    return TestResult("levene", k - 1, n - k, float(w), float(p))


def one_way_anova(groups: list[np.ndarray]) -> TestResult:
    """One-way ANOVA F test of equal means."""
    f, p = sps.f_oneway(*groups)
    k, n = len(groups), sum(len(g) for g in groups)
    return TestResult("anova", k - 1, n - k, float(f), float(p))


def tukey(
    names: list[int], groups: list[np.ndarray], confidence: float = 0.95
) -> tuple[PairComparison, ...]:
    """Tukey HSD for every pair (a < b in ``names`` order), Tukey–Kramer for unequal sizes.

    The statistic and standard errors are those of ``scipy.stats.tukey_hsd`` (equal variances),
    written out so the p-values of all pairs come from one vectorised evaluation of the
    studentized range (:mod:`.studentized_range`; SciPy integrates it pair by pair, twice).
    """
    k = len(groups)
    means = np.asarray([np.mean(g) for g in groups])
    sizes = np.asarray([g.size for g in groups])
    variances = np.asarray([np.var(g, ddof=1) for g in groups])
    df = int(sizes.sum() - k)
    mse = np.sum(variances * (sizes - 1)) / df
    i, j = np.triu_indices(k, 1)
    if np.unique(sizes).size == 1:
        normalize = np.full(len(i), 2 / sizes[0])
    else:
        normalize = 1 / sizes[j] + 1 / sizes[i]
    stand_err = np.sqrt(normalize * mse / 2)
    diff = means[i] - means[j]
    p = studentized_range.sf(np.abs(diff) / stand_err, k, df)
    radius = studentized_range.ppf(confidence, k, df) * stand_err
    return tuple(
        PairComparison(names[a], names[b], d, d - r, d + r, pv)
        for a, b, d, r, pv in zip(
            i.tolist(), j.tolist(), diff.tolist(), radius.tolist(), p.tolist()
        )
    )


def analyse(values, experiments, pairwise: bool = True) -> Analysis:
    """Levene, ANOVA and (if ``pairwise``) Tukey HSD of ``values`` (N,) grouped by
    ``experiments`` (N,) ints; non-finite values (infeasible syntheses) are left out."""
    names, groups = _groups(values, experiments)
    summary = tuple(
        GroupSummary(
            n, len(g), float(g.mean()), float(g.std(ddof=1)), float(g.std(ddof=1) / np.sqrt(len(g)))
        )
        for n, g in zip(names, groups)
    )
    return Analysis(
        summary,
        levene_classic(groups),
        one_way_anova(groups),
        tukey(names, groups) if pairwise else (),
    )


def format_p(p: float) -> str:
    """p as the paper prints it: below 0.0001 shown as '< 0.0001'."""
    if not np.isfinite(p):
        return "n/a"
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def anova_row(label: str, a: Analysis) -> list[str]:
    """A Table 5/7 row: speaker (speed), ANOVA F(df1,df2), F, significance."""
    return [
        label,
        f"F({a.anova.df1},{a.anova.df2})",
        f"{a.anova.statistic:.3f}",
        format_p(a.anova.p),
    ]
