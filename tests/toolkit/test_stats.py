"""Statistics of the evaluation against independent computations written out with NumPy."""

import numpy as np
import pytest
from scipy import stats as sps

from visemecap.errors import InputError
from visemecap.toolkit.evaluation.findings import judge
from visemecap.toolkit.evaluation.stats import analyse

# A small hand-made table: RMS of three experiments over a few takes (unequal group sizes).
TABLE = {
    0: [2.1, 2.5, 1.9, 2.8, 2.2],
    4: [1.2, 1.0, 1.5, 1.1],
    9: [0.8, 0.9, 0.7, 1.3, 0.6, 0.9],
}


def _flat(table):
    values = np.concatenate([np.asarray(v, float) for v in table.values()])
    labels = np.concatenate([[k] * len(v) for k, v in table.items()])
    return values, labels


def _anova_by_hand(groups):
    """F = (SSB / (k-1)) / (SSW / (N-k)), p = F distribution's survival function."""
    allv = np.concatenate(groups)
    k, n = len(groups), len(allv)
    grand = allv.mean()
    ssb = sum(len(g) * (np.mean(g) - grand) ** 2 for g in groups)
    ssw = sum(np.sum((np.asarray(g) - np.mean(g)) ** 2) for g in groups)
    f = (ssb / (k - 1)) / (ssw / (n - k))
    return f, sps.f.sf(f, k - 1, n - k), k - 1, n - k


def test_anova_matches_the_formula_by_hand():
    values, labels = _flat(TABLE)
    a = analyse(values, labels)
    f, p, df1, df2 = _anova_by_hand([np.asarray(v) for v in TABLE.values()])
    assert (a.anova.df1, a.anova.df2) == (df1, df2) == (2, 12)
    assert a.anova.statistic == pytest.approx(f, rel=1e-12)
    assert a.anova.p == pytest.approx(p, rel=1e-9)


def test_levene_is_the_classic_mean_centred_test():
    values, labels = _flat(TABLE)
    a = analyse(values, labels)
    # Levene (1960): the ANOVA of the absolute deviations from each group's MEAN
    z = [np.abs(np.asarray(v) - np.mean(v)) for v in TABLE.values()]
    w, p, df1, df2 = _anova_by_hand(z)
    assert (a.levene.df1, a.levene.df2) == (df1, df2)
    assert a.levene.statistic == pytest.approx(w, rel=1e-12)
    assert a.levene.p == pytest.approx(p, rel=1e-9)
    # and not the Brown–Forsythe (median) variant SciPy uses by default
    zm = [np.abs(np.asarray(v) - np.median(v)) for v in TABLE.values()]
    assert abs(a.levene.statistic - _anova_by_hand(zm)[0]) > 1e-3


def test_tukey_pairs_match_the_studentized_range_by_hand():
    values, labels = _flat(TABLE)
    a = analyse(values, labels)
    groups = {k: np.asarray(v) for k, v in TABLE.items()}
    n = sum(len(g) for g in groups.values())
    k = len(groups)
    mse = sum(np.sum((g - g.mean()) ** 2) for g in groups.values()) / (n - k)
    for i, j in ((0, 4), (0, 9), (4, 9)):
        gi, gj = groups[i], groups[j]
        diff = gi.mean() - gj.mean()
        se = np.sqrt(mse / 2 * (1 / len(gi) + 1 / len(gj)))
        p = sps.studentized_range.sf(abs(diff) / se, k, n - k)
        c = a.pair(i, j)
        assert c.diff == pytest.approx(diff, rel=1e-12)
        assert c.p == pytest.approx(p, rel=1e-4, abs=1e-8)
        half = sps.studentized_range.ppf(0.95, k, n - k) * se
        assert (c.ci_low, c.ci_high) == pytest.approx((diff - half, diff + half), rel=1e-4)
    assert a.pair(9, 0).diff == pytest.approx(-a.pair(0, 9).diff)


def test_group_summaries_and_nan_rows_left_out():
    values, labels = _flat(TABLE)
    values = np.append(values, np.nan)  # an infeasible synthesis
    labels = np.append(labels, 9)
    a = analyse(values, labels)
    g9 = next(g for g in a.groups if g.experiment == 9)
    assert g9.n == 6
    assert g9.mean == pytest.approx(np.mean(TABLE[9]))
    assert g9.sd == pytest.approx(np.std(TABLE[9], ddof=1))
    assert a.anova.df2 == 12


def test_one_group_is_refused_with_a_clear_error():
    with pytest.raises(InputError, match="at least two experiments"):
        analyse([1.0, 2.0, 3.0], [5, 5, 5])


def test_findings_follow_the_data_in_both_directions():
    rng = np.random.default_rng(3)
    # a subset of the experiments (pairs of experiments not run are skipped)
    means = {0: 4.0, 4: 2.0, 5: 1.5, 6: 1.0, 9: 0.5, 15: 0.5}

    def table(m):
        return _flat({e: rng.normal(mu, 0.05, 30) for e, mu in m.items()})

    verdicts = {f.key: f for f in judge(analyse(*table(means)))}
    assert verdicts["coarticulated-beat-static"].pairs[0].verdict == "holds"  # 4 vs 0
    assert verdicts["enhanced-t3-equals-coart-t3"].verdict == "holds"
    chain = {(p.a, p.b): p.verdict for p in verdicts["type3-type2-type1"].pairs}
    assert chain[(5, 4)] == chain[(6, 5)] == "holds"
    # the same table with the spline/constraint pair swapped is judged reversed
    swapped = {**means, 9: 1.2}
    v = {f.key: f for f in judge(analyse(*table(swapped)))}
    pair = next(p for p in v["constraints-beat-spline"].pairs if (p.a, p.b) == (9, 6))
    assert pair.verdict == "reversed"
    assert v["enhanced-t3-equals-coart-t3"].verdict == "does not hold"
