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


@pytest.mark.parametrize(
    "sizes, spread, seed",
    [
        ((5, 4, 6), 0.4, 0),  # small groups: df 12, the outer integral wide
        ((3, 3), 1.0, 1),  # two groups, df 4
        ((30,) * 16, 0.05, 2),  # Table 4's 16 experiments, equal sizes
        ((360, 358, 359, 360) * 4, 0.02, 3),  # an evaluation's size: df ~5,700, unequal sizes
    ],
)
def test_tukey_matches_scipy_tukey_hsd(sizes, spread, seed):
    import warnings

    from scipy.integrate import IntegrationWarning

    rng = np.random.default_rng(seed)
    groups = [rng.normal(1.0 + spread * i, 0.3, n) for i, n in enumerate(sizes)]
    values = np.concatenate(groups)
    labels = np.concatenate([[i] * n for i, n in enumerate(sizes)])
    a = analyse(values, labels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)
        ref = sps.tukey_hsd(*groups)
        ci = ref.confidence_interval(0.95)
    assert len(a.pairs) == len(sizes) * (len(sizes) - 1) // 2
    for c in a.pairs:
        assert c.diff == ref.statistic[c.a, c.b]
        assert abs(c.p - ref.pvalue[c.a, c.b]) < 1e-9
        assert abs(c.ci_low - ci.low[c.a, c.b]) < 1e-9
        assert abs(c.ci_high - ci.high[c.a, c.b]) < 1e-9
    # the cases span significant and not significant pairs
    assert any(c.p < 0.05 for c in a.pairs) or len(sizes) == 2


def test_studentized_range_matches_scipy_over_k_and_df():
    from visemecap.toolkit.evaluation import studentized_range

    q = np.array([0.1, 0.7, 1.5, 2.5, 3.5, 4.5, 6.0, 9.0])
    for k in (2, 3, 7, 16):
        for df in (2, 9, 120, 5000, 200_000):
            ref = sps.studentized_range.sf(q, k, df)
            assert np.abs(studentized_range.sf(q, k, df) - ref).max() < 1e-10, (k, df)
    assert studentized_range.ppf(0.95, 16, 700) == pytest.approx(
        sps.studentized_range.ppf(0.95, 16, 700), abs=1e-9
    )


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


# --- design-aware statistics (toolkit/evaluation/paired.py) --------------------------------
from visemecap.toolkit.evaluation import paired  # noqa: E402


def _columns(rows):
    """Result columns from (experiment, take_id, item, rms) rows, PC 1."""
    e, t, i, r = zip(*rows)
    return {
        "experiment": np.array(e),
        "take_id": np.array(t, dtype=object),
        "item": np.array(i, dtype=object),
        "rms": np.array(r, float),
        "pc": np.ones(len(rows), int),
    }


def _design(n_items, reps, effect, item_sd, take_sd, seed=0, exps=(9, 6)):
    """RMS of two experiments on the same takes: b = base, a = base + effect + noise."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n_items):
        item_shift = rng.normal(0, item_sd)
        for r in range(reps):
            base = 1.0 + rng.normal(0, 0.2)
            take = f"i{k}-r{r}"
            rows.append((exps[1], take, f"i{k}", base))
            rows.append(
                (exps[0], take, f"i{k}", base + effect + item_shift + rng.normal(0, take_sd))
            )
    return _columns(rows)


def test_paired_differences_are_per_take_and_skip_missing_results():
    cols = _columns(
        [
            (9, "t1", "x", 1.0),
            (6, "t1", "x", 1.5),
            (9, "t2", "y", np.nan),
            (6, "t2", "y", 2.0),
            (9, "t3", "y", 0.5),
            (6, "t3", "y", 0.25),
        ]
    )
    d, items, va, vb = paired.paired_differences(cols, 1, 9, 6)
    np.testing.assert_array_equal(d, [-0.5, 0.25])
    assert list(items) == ["x", "y"]


def test_item_t_test_and_tost_match_the_formulas():
    means = np.array([0.03, -0.01, 0.02, 0.05, 0.00, 0.01, -0.02, 0.04])
    n, m, sd = len(means), means.mean(), means.std(ddof=1)
    t = m / (sd / np.sqrt(n))
    assert paired.item_t_test(means) == pytest.approx(2 * sps.t.sf(abs(t), n - 1), rel=1e-12)
    assert paired.item_t_test(means) == pytest.approx(sps.ttest_1samp(means, 0).pvalue, rel=1e-10)
    margin = 0.05
    se = sd / np.sqrt(n)
    p1 = sps.t.sf((m + margin) / se, n - 1)
    p2 = sps.t.cdf((m - margin) / se, n - 1)
    assert paired.tost(means, margin) == pytest.approx(max(p1, p2), rel=1e-12)
    # the same two one-sided tests through SciPy's t-test
    q1 = sps.ttest_1samp(means + margin, 0, alternative="greater").pvalue
    q2 = sps.ttest_1samp(means - margin, 0, alternative="less").pvalue
    assert paired.tost(means, margin) == pytest.approx(max(q1, q2), rel=1e-10)


def test_blocked_bootstrap_equals_the_plain_bootstrap_with_one_take_per_item():
    rng = np.random.default_rng(5)
    d = rng.normal(0.1, 0.3, 40)
    items = np.array([f"i{k}" for k in range(40)], dtype=object)
    lo, hi = paired.blocked_bootstrap_ci(d, items, n_boot=4000, seed=11)
    # by hand: items sorted by name, resampled with the same generator
    order = np.argsort(items.astype(str))
    draws = np.random.default_rng(11).integers(0, 40, size=(4000, 40))
    boot = d[order][draws].mean(axis=1)
    np.testing.assert_allclose([lo, hi], np.quantile(boot, [0.025, 0.975]), rtol=1e-12)
    # and its width is the normal theory's 2 x 1.96 sd / sqrt(n) within 15 %
    assert hi - lo == pytest.approx(2 * 1.96 * d.std(ddof=1) / np.sqrt(40), rel=0.15)


def test_blocked_interval_is_not_narrowed_by_repetitions_of_one_item():
    """Repetitions that share their item's shift carry no new information about the mean."""
    ten = _design(30, 10, 0.0, item_sd=0.3, take_sd=0.0, seed=2)
    d, items = paired.paired_differences(ten, 1, 9, 6)[:2]
    lo, hi = paired.blocked_bootstrap_ci(d, items)
    naive = 2 * 1.96 * d.std(ddof=1) / np.sqrt(len(d))  # as if the 300 takes were independent
    means = paired.item_means(d, items)
    by_item = 2 * 1.96 * means.std(ddof=1) / np.sqrt(len(means))  # 30 independent items
    assert hi - lo > 2 * naive
    assert hi - lo == pytest.approx(by_item, rel=0.15)


def test_pair_verdicts_follow_the_data():
    holds = paired.compare_pair(_design(20, 5, -0.3, 0.05, 0.05), 1, 9, 6)
    assert holds.verdict == "holds" and holds.ci_high < 0 and holds.n_items == 20
    rev = paired.compare_pair(_design(20, 5, +0.3, 0.05, 0.05), 1, 9, 6)
    assert rev.verdict == "reversed"
    eq = paired.compare_pair(_design(20, 5, 0.0, 0.005, 0.005), 1, 9, 6)
    assert eq.verdict == "equivalent" and eq.p_equivalence < 0.05
    assert eq.margin == pytest.approx(paired.EQUIVALENCE_MARGIN * eq.mean_b)
    vague = paired.compare_pair(_design(4, 2, 0.0, 0.3, 0.3), 1, 9, 6)
    assert vague.verdict == "n.s."


def test_design_verdicts_of_an_equal_finding():
    cols = _design(20, 5, 0.0, 0.005, 0.005, exps=(15, 9))
    f = next(v for v in paired.judge_design(cols, 1) if v.key == "enhanced-t3-equals-coart-t3")
    assert f.verdict == "holds" and f.pairs[0].verdict == "equivalent"
    cols = _design(20, 5, 0.4, 0.01, 0.01, exps=(15, 9))
    f = next(v for v in paired.judge_design(cols, 1) if v.key == "enhanced-t3-equals-coart-t3")
    assert f.verdict == "differs"


def _dict_paired_differences(columns, pc, a, b):
    """The previous paired_differences (dictionaries keyed by take), as the reference."""
    m = columns["pc"] == pc
    take, exp = columns["take_id"][m], columns["experiment"][m]
    rms, item = columns["rms"][m], columns["item"][m]
    ra = dict(zip(take[exp == a], rms[exp == a]))
    rb = dict(zip(take[exp == b], rms[exp == b]))
    items = dict(zip(take, item))
    keys = [t for t in ra if t in rb and np.isfinite(ra[t]) and np.isfinite(rb[t])]
    va = np.array([ra[t] for t in keys], float)
    vb = np.array([rb[t] for t in keys], float)
    return va - vb, np.array([items[t] for t in keys], dtype=object), va, vb


def test_paired_comparisons_equal_the_dictionary_implementation():
    """Takes shuffled, missing in one experiment, NaN in the other, items of unequal sizes and
    names out of order, two PCs: the arrays of every pair and the comparisons made from them
    are exactly the previous implementation's."""
    rng = np.random.default_rng(3)
    rows, pcs = [], []
    for k in rng.permutation(25):
        for r in range(int(rng.integers(1, 6))):
            for e in (4, 6, 9, 15):
                if rng.random() < 0.07:
                    continue  # this take lacks this experiment
                value = np.nan if rng.random() < 0.05 else 1.0 + 0.1 * e + rng.normal(0, 0.3)
                for pc in (1, 2):
                    rows.append((e, f"z{k:02d}-r{r}", f"item{k}", value + pc))
                    pcs.append(pc)
    order = rng.permutation(len(rows))
    cols = _columns([rows[i] for i in order])
    cols["pc"] = np.array(pcs)[order]
    for pc in (1, 2):
        for a, b in ((9, 6), (6, 9), (15, 4), (4, 15)):
            ref = _dict_paired_differences(cols, pc, a, b)
            got = paired.paired_differences(cols, pc, a, b)
            for x, y in zip(ref, got):
                assert list(x) == list(y)
            c = paired.compare_pair(cols, pc, a, b)
            d, items, va, vb = ref
            assert c.diff == d.mean() and (c.mean_a, c.mean_b) == (va.mean(), vb.mean())
            assert (c.ci_low, c.ci_high) == paired.blocked_bootstrap_ci(d, items)
            means = paired.item_means(d, items)
            assert c.n_items == len(means) and c.p == paired.item_t_test(means)
            assert c.p_equivalence == paired.tost(means, paired.EQUIVALENCE_MARGIN * vb.mean())
