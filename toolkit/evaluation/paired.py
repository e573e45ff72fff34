"""Design-aware comparisons of two experiments: the takes are repeated measures (every take is
synthesised by every experiment) nested in items (the repetitions of one VCV item or word).

For experiments a and b on one speaker, speed, set and PC:

* the **paired difference** of each take, d = RMS_a − RMS_b (takes where both are finite);
* its mean and a **bootstrap confidence interval blocked by item**: whole items are resampled
  with replacement (all the repetitions of a drawn item come along), so the interval reflects
  that repetitions of one item are not independent; percentile interval, :data:`N_BOOT`
  resamples, a fixed seed (the same data give the same interval);
* a **t-test on the item means** of d (one value per item, df = items − 1), the simplest
  test that respects the nesting, and its two-sided p;
* an **equivalence test** (TOST, two one-sided t-tests on the item means) with the margin
  ±``margin`` × mean RMS of b (:data:`EQUIVALENCE_MARGIN`, stated in the report): equivalent
  when both one-sided p < α, i.e. the (1 − 2α) interval of the item-mean t lies inside the
  margin.

A pair's verdict: ``holds`` (the whole 95 % interval below 0: a is lower), ``reversed`` (above
0), ``equivalent`` (neither, and TOST says the difference is inside the margin) or ``n.s.``
(neither: the data cannot tell). The verdicts do not depend on which answer the paper gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

N_BOOT = 2000
CONFIDENCE = 0.95
ALPHA = 0.05
EQUIVALENCE_MARGIN = 0.05  # relative to the mean RMS of the reference experiment b
SEED = 20_240_917


@dataclass(frozen=True)
class PairedComparison:
    """a vs b: ``diff`` = mean over takes of RMS_a − RMS_b, its item-blocked bootstrap interval
    (``ci_low``, ``ci_high``), the item-mean t-test ``p``, the TOST ``p_equivalence`` with the
    absolute ``margin``, and the ``verdict`` (holds | reversed | equivalent | n.s.)."""

    a: int
    b: int
    n_takes: int
    n_items: int
    mean_a: float
    mean_b: float
    diff: float
    ci_low: float
    ci_high: float
    p: float
    p_equivalence: float
    margin: float
    verdict: str

    @property
    def relative(self) -> float:
        return self.diff / self.mean_b if self.mean_b else float("nan")


def paired_differences(columns: dict, pc: int, a: int, b: int):
    """Per-take differences RMS_a − RMS_b (m,), their items (m,), and the two RMS (m,) each, for
    the takes of PC ``pc`` (1-based) where both experiments have a finite RMS."""
    m = columns["pc"] == pc
    take = columns["take_id"][m]
    exp = columns["experiment"][m]
    rms = columns["rms"][m]
    item = columns["item"][m]
    ia, ib = exp == a, exp == b
    ra = dict(zip(take[ia], rms[ia]))
    rb = dict(zip(take[ib], rms[ib]))
    items = dict(zip(take, item))
    keys = [t for t in ra if t in rb and np.isfinite(ra[t]) and np.isfinite(rb[t])]
    va = np.array([ra[t] for t in keys], float)
    vb = np.array([rb[t] for t in keys], float)
    return va - vb, np.array([items[t] for t in keys], dtype=object), va, vb


def item_means(d: np.ndarray, items: np.ndarray) -> np.ndarray:
    """Mean of ``d`` per item (n_items,), items in sorted order."""
    _names, inv = np.unique(items.astype(str), return_inverse=True)
    return np.bincount(inv, weights=d) / np.bincount(inv)


def blocked_bootstrap_ci(
    d: np.ndarray,
    items: np.ndarray,
    confidence: float = CONFIDENCE,
    n_boot: int = N_BOOT,
    seed: int = SEED,
) -> tuple[float, float]:
    """Percentile interval of the mean of ``d`` under resampling whole items with replacement."""
    _names, inv = np.unique(items.astype(str), return_inverse=True)
    sums = np.bincount(inv, weights=d)
    counts = np.bincount(inv).astype(float)
    k = len(sums)
    draws = np.random.default_rng(seed).integers(0, k, size=(n_boot, k))
    boot = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    lo, hi = np.quantile(boot, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(lo), float(hi)


def item_t_test(means: np.ndarray) -> float:
    """Two-sided p of the one-sample t-test of the item means against 0."""
    n = len(means)
    if n < 2:
        return float("nan")
    se = means.std(ddof=1) / np.sqrt(n)
    if se == 0:
        return 0.0 if means.mean() != 0 else 1.0
    t = means.mean() / se
    return float(2 * sps.t.sf(abs(t), n - 1))


def tost(means: np.ndarray, margin: float) -> float:
    """p of the two one-sided t-tests that the mean of ``means`` lies in (−margin, margin):
    max of P(T ≥ (m + margin)/se) lower test and P(T ≤ (m − margin)/se) upper test."""
    n = len(means)
    if n < 2 or not margin > 0:
        return float("nan")
    m = means.mean()
    se = means.std(ddof=1) / np.sqrt(n)
    if se == 0:
        return 0.0 if abs(m) < margin else 1.0
    p_lower = sps.t.sf((m + margin) / se, n - 1)  # H0: mean <= -margin
    p_upper = sps.t.cdf((m - margin) / se, n - 1)  # H0: mean >= +margin
    return float(max(p_lower, p_upper))


def compare_pair(columns: dict, pc: int, a: int, b: int) -> PairedComparison | None:
    """The design-aware comparison of experiments a and b on PC ``pc``; None without data
    (fewer than two items with both experiments)."""
    d, items, va, vb = paired_differences(columns, pc, a, b)
    if len(d) == 0:
        return None
    means = item_means(d, items)
    if len(means) < 2:
        return None
    lo, hi = blocked_bootstrap_ci(d, items)
    margin = EQUIVALENCE_MARGIN * float(vb.mean())
    p_eq = tost(means, margin)
    if hi < 0:
        verdict = "holds"
    elif lo > 0:
        verdict = "reversed"
    elif p_eq < ALPHA:
        verdict = "equivalent"
    else:
        verdict = "n.s."
    return PairedComparison(
        a,
        b,
        len(d),
        len(means),
        float(va.mean()),
        float(vb.mean()),
        float(d.mean()),
        lo,
        hi,
        item_t_test(means),
        p_eq,
        margin,
        verdict,
    )


@dataclass(frozen=True)
class DesignVerdict:
    """A finding judged on the paired comparisons of its pairs."""

    key: str
    title: str
    kind: str
    pairs: tuple[PairedComparison, ...]
    verdict: str  # holds | partly | reversed | equivalent | n.s. | differs | not evaluated


def judge_design(columns: dict, pc: int, findings=None) -> list[DesignVerdict]:
    """Every finding of :data:`.findings.FINDINGS` judged on the paired comparisons.

    "lower" findings: ``holds`` when every pair holds, ``partly`` when some do, ``reversed``
    when none holds and at least one is reversed, ``equivalent`` when every pair is
    equivalent, ``n.s.`` otherwise. "equal" (≈) findings: ``holds`` when every pair is
    equivalent, ``partly`` when some are, ``differs`` when a pair differs significantly and
    none is equivalent, ``n.s.`` otherwise (the data cannot tell)."""
    from .findings import FINDINGS

    out = []
    have = set(int(e) for e in columns["experiment"][columns["pc"] == pc])
    for key, title, kind, pairs in findings or FINDINGS:
        got = tuple(
            c
            for c in (compare_pair(columns, pc, a, b) for a, b in pairs if a in have and b in have)
            if c is not None
        )
        v = [c.verdict for c in got]
        want = "holds" if kind == "lower" else "equivalent"
        if not v:
            overall = "not evaluated"
        elif all(x == want for x in v):
            overall = "holds"
        elif any(x == want for x in v):
            overall = "partly"
        elif kind == "lower" and "reversed" in v:
            overall = "reversed"
        elif kind == "lower" and all(x == "equivalent" for x in v):
            overall = "equivalent"
        elif kind == "equal" and any(x in ("holds", "reversed") for x in v):
            overall = "differs"
        else:
            overall = "n.s."
        out.append(DesignVerdict(key, title, kind, got, overall))
    return out
