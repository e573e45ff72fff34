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


class _PairIndex:
    """The rows of one PC arranged once for all the pairs a judgement compares: take and item
    codes (items coded in sorted name order), experiment and RMS of every row."""

    def __init__(self, columns: dict, pc: int):
        m = columns["pc"] == pc
        self.experiment = columns["experiment"][m]
        self.rms = np.asarray(columns["rms"][m], float)
        item = columns["item"][m]
        take_names, self.take = np.unique(columns["take_id"][m].astype(str), return_inverse=True)
        self.n_takes = len(take_names)
        _names, item_code = np.unique(item.astype(str), return_inverse=True)
        last = _last_rows(self.take, self.n_takes)  # a take's item: its last row's (as a dict)
        self.item_of_take = np.full(self.n_takes, -1)
        self.item_of_take[self.take[last]] = item_code[last]
        self.item_name_of_take = np.empty(self.n_takes, dtype=object)
        self.item_name_of_take[self.take[last]] = item[last]

    def values(self, experiment: int) -> tuple[np.ndarray, np.ndarray]:
        """Takes of ``experiment`` in the order of their first row, and each one's RMS (its last
        row's, NaN where the take has none) by take code."""
        rows = np.flatnonzero(self.experiment == experiment)
        codes = self.take[rows]
        _u, first = np.unique(codes, return_index=True)
        order = codes[np.sort(first)]
        value = np.full(self.n_takes, np.nan)
        last = _last_rows(codes, self.n_takes)
        value[codes[last]] = self.rms[rows[last]]
        return order, value

    def pair(self, a: int, b: int):
        """(d, items, va, vb, item codes) of :func:`paired_differences`."""
        order, value_a = self.values(a)
        _order_b, value_b = self.values(b)
        keys = order[np.isfinite(value_a[order]) & np.isfinite(value_b[order])]
        va, vb = value_a[keys], value_b[keys]
        return va - vb, self.item_name_of_take[keys], va, vb, self.item_of_take[keys]


def _last_rows(codes: np.ndarray, n: int) -> np.ndarray:
    """Index of the last occurrence of every code present in ``codes``."""
    rev = np.unique(codes[::-1], return_index=True)[1]
    return len(codes) - 1 - rev


def paired_differences(columns: dict, pc: int, a: int, b: int):
    """Per-take differences RMS_a − RMS_b (m,), their items (m,), and the two RMS (m,) each, for
    the takes of PC ``pc`` (1-based) where both experiments have a finite RMS; takes in the
    order of their first row of experiment a."""
    return _PairIndex(columns, pc).pair(a, b)[:4]


def _inverse(items: np.ndarray) -> np.ndarray:
    """Item of each value as 0..k-1 in sorted name order."""
    return np.unique(items.astype(str), return_inverse=True)[1]


def item_means(d: np.ndarray, items: np.ndarray) -> np.ndarray:
    """Mean of ``d`` per item (n_items,), items in sorted order."""
    return _item_means(d, _inverse(items))


def _item_means(d: np.ndarray, inv: np.ndarray) -> np.ndarray:
    return np.bincount(inv, weights=d) / np.bincount(inv)


def blocked_bootstrap_ci(
    d: np.ndarray,
    items: np.ndarray,
    confidence: float = CONFIDENCE,
    n_boot: int = N_BOOT,
    seed: int = SEED,
) -> tuple[float, float]:
    """Percentile interval of the mean of ``d`` under resampling whole items with replacement."""
    return _blocked_bootstrap_ci(d, _inverse(items), confidence, n_boot, seed)


def _blocked_bootstrap_ci(d, inv, confidence=CONFIDENCE, n_boot=N_BOOT, seed=SEED):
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


def compare_pair(
    columns: dict, pc: int, a: int, b: int, index: _PairIndex | None = None
) -> PairedComparison | None:
    """The design-aware comparison of experiments a and b on PC ``pc``; None without data
    (fewer than two items with both experiments). ``index``: the rows of ``pc`` arranged
    already (:func:`judge_design` arranges them once for all its pairs)."""
    d, _items, va, vb, codes = (index or _PairIndex(columns, pc)).pair(a, b)
    if len(d) == 0:
        return None
    inv = np.unique(codes, return_inverse=True)[1]  # codes are in sorted name order
    means = _item_means(d, inv)
    if len(means) < 2:
        return None
    lo, hi = _blocked_bootstrap_ci(d, inv)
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
    index = _PairIndex(columns, pc)
    for key, title, kind, pairs in findings or FINDINGS:
        got = tuple(
            c
            for c in (
                compare_pair(columns, pc, a, b, index) for a, b in pairs if a in have and b in have
            )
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
