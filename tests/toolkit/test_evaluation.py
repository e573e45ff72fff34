"""The evaluation on a tiny simulated corpus (2 VCV items x 3 repetitions + static visemes),
labelled and extracted with the real `toolkit labels auto` / `toolkit extract`."""

import csv
import shutil
from dataclasses import replace

import numpy as np
import pytest

from visemecap.corpus import load_corpus
from visemecap.errors import InputError
from visemecap.toolkit.analysis_file import AnalysisFile
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.evaluation.baselines import BaselineExperiment, fit_baselines
from visemecap.toolkit.evaluation.experiments import (
    ALL_EXPERIMENTS,
    TABLE4,
    EvaluationSettings,
    Job,
    compare,
    evaluate_job,
    experiment_by_number,
)
from visemecap.toolkit.evaluation.inputs import load_session, select_pcs
from visemecap.toolkit.evaluation.run import Options, evaluate
from visemecap.toolkit.extraction.targets import targets_for_sequence
from visemecap.toolkit.synthesis import SynthesisConfig, Targets, spline_baseline, synthesize


def _tiny(root, speaker="female", speed=100):
    corpus = root / "corpus"
    assert (
        toolkit_main(
            [
                "simulate-corpus",
                "--speaker",
                speaker,
                "--speed",
                str(speed),
                "--out",
                str(corpus),
                "--items",
                "aBa,aNo",
                "--reps",
                "3",
                "--plan",
                "static,vcv",
            ]
        )
        == 0
    )
    return corpus / f"{speaker}-{speed}spm.analysis.h5"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    path = _tiny(root)
    unlabelled = root / "unlabelled.analysis.h5"
    shutil.copy(path, unlabelled)
    assert toolkit_main(["labels", "auto", str(path)]) == 0
    no_library = root / "no-library.analysis.h5"
    shutil.copy(path, no_library)
    assert toolkit_main(["extract", str(path), "--out", str(root / "library.json")]) == 0
    return {"root": root, "path": path, "unlabelled": unlabelled, "no_library": no_library}


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_report_for_a_tiny_corpus_has_one_rms_row_per_experiment_take_and_pc(tiny, capsys):
    out = tiny["root"] / "report"
    stored = tiny["root"] / "stored.analysis.h5"
    shutil.copy(tiny["path"], stored)
    assert (
        toolkit_main(
            [
                "evaluate",
                str(stored),
                "--out",
                str(out),
                "--pcs",
                "1,3",
                "--workers",
                "1",
                "--no-words",
                "--store",
            ]
        )
        == 0
    )
    for name in (
        "report.md",
        "report.html",
        "rms.csv",
        "stats.csv",
        "tukey.csv",
        "paired.csv",
        "rms-vcv-pc1.png",
        "rms-vcv-pc3.png",
        "curves-take.png",
    ):
        assert (out / name).stat().st_size > 0, name
    rows = _rows(out / "rms.csv")
    assert list(rows[0]) == [
        "speaker",
        "speed",
        "experiment",
        "set",
        "take_id",
        "pc",
        "rms",
        "corr",
        "dtw",
    ]
    with AnalysisFile.open(tiny["path"]) as a:
        vcv = [t for t in a.takes() if a.take_info(t)["kind"] == "vcv"]
    assert len(vcv) == 6
    keys = {(r["experiment"], r["take_id"], r["pc"]) for r in rows}
    n_exp = len(ALL_EXPERIMENTS)  # Table 4's 16 and the baselines beyond it
    assert n_exp == 25
    assert len(rows) == len(keys) == n_exp * len(vcv) * 2
    assert {r["take_id"] for r in rows} == set(vcv)
    assert all(float(r["rms"]) >= 0 for r in rows if r["rms"])
    stats = _rows(out / "stats.csv")
    assert {(s["set"], s["test"]) for s in stats} == {
        ("vcv", "levene"),
        ("vcv", "anova"),
        ("vcv:pc3", "levene"),
        ("vcv:pc3", "anova"),
    }
    anova = next(s for s in stats if s["set"] == "vcv" and s["test"] == "anova")
    # the paper's one-way analysis over its 16 experiments (the baselines are judged paired)
    assert (int(anova["df1"]), int(anova["df2"])) == (15, 16 * 6 - 16)
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "<img" in html and "src='rms" not in html
    md = (out / "report.md").read_text()
    for needle in (
        "mu = 1e-06",
        "gamma rule",
        "knot placement",
        "daqp",
        "visemecap 0.1",
        "Type 3 <= Type 2 <= Type 1",
        "verdict (paired, by item)",
        "Table S",
        "Eq. 2.7 (--target-accel): Eq. 2.7 as printed",
        "TOST",
        "interpolating spline",
        "dominance functions, fitted per viseme",
    ):
        assert needle in md, needle
    assert "report.html" in capsys.readouterr().out
    pairs = _rows(out / "paired.csv")
    assert {p["finding"] for p in pairs} >= {
        "constraints-beat-spline",
        "constraints-beat-dominance",
    }
    assert {p["pair_verdict"] for p in pairs} <= {"holds", "reversed", "equivalent", "n.s."}
    assert all(int(p["n_items"]) == 2 and int(p["n_takes"]) == 6 for p in pairs)
    with AnalysisFile.open(stored) as a:
        table = a.read_evaluation("vcv")
    assert len(table.columns["rms"]) == len(rows)
    assert table.attrs["settings"]["mu"] == 1e-6


def test_rms_equals_the_synthesis_engine_on_its_own(tiny):
    """The evaluation's batched adapter gives the curve the public synthesize() gives."""
    session = load_session(tiny["path"], (0,))
    take = next(t for t in session.of_kind("vcv") if t.item == "aNo")
    settings = EvaluationSettings(experiments=(6, 9, 15))
    ev = evaluate([tiny["path"]], Options(settings=settings, words=False, workers=1))
    c = ev.results[0].columns
    neutral = session.library.cell("type0", "NEUTRAL").centre[0]
    corpus = load_corpus()
    for number in (6, 9, 15):
        exp = corpus.experiment(number)
        st = targets_for_sequence(
            take.sequence,
            session.library,
            exp.viseme_type,
            exp.range_type,
            session.speed_spm,
            exp.enhanced,
        )
        tg = Targets(
            take.instants_s,
            st.centre[:, 0],
            st.lower[:, 0],
            st.upper[:, 0],
            accel_bounds=None if st.accel_bound is None else st.accel_bound[:, 0],
            start_s=take.times_s[0],
            end_s=take.times_s[-1],
        )
        if exp.interpolation == "spline":
            res = spline_baseline(
                tg,
                SynthesisConfig(
                    ranges=False,
                    global_accel=False,
                    zero_accel=False,
                    gamma=None,
                    start_value=neutral,
                    end_value=neutral,
                ),
            )
        else:
            res = synthesize(
                tg,
                SynthesisConfig(
                    local_accel=exp.enhanced,
                    gamma=float(session.gamma[0]),
                    start_value=neutral,
                    end_value=neutral,
                ),
            )
        curve = res.evaluate(take.times_s)[:, 0]
        expect = np.sqrt(np.mean((curve - take.pcs[:, 0]) ** 2))
        row = (c["take_id"] == take.take_id) & (c["experiment"] == number)
        assert c["rms"][row][0] == pytest.approx(expect, rel=1e-6, abs=1e-9)


def test_compare_on_known_curves():
    t = np.linspace(0, 1, 301)
    rec = np.sin(2 * np.pi * t)
    rms, corr, dist = compare(rec + 0.5, rec, window=15)
    assert rms == pytest.approx(0.5)
    assert corr == pytest.approx(1.0)
    assert dist <= np.sqrt(len(t)) * rms + 1e-9
    shifted = np.sin(2 * np.pi * (t - 0.02))  # 6 frames late: DTW realigns it
    r2, _c2, d2 = compare(shifted, rec, window=15)
    assert d2 < 0.3 * np.sqrt(len(t)) * r2
    assert np.isnan(compare(np.full_like(rec, np.nan), rec, 15)[0])


def test_dtw_column_equals_dtaidistance_on_the_evaluated_curves(tiny):
    """The compiled banded DTW (toolkit.evaluation.dtw) against dtaidistance's C DTW run here:
    on the synthetic and recorded curves of the tiny corpus, at the evaluation's band and at
    other widths, without pruning (the plain recurrence) and with it (the previous setting)."""
    from dtaidistance import dtw_cc
    from dtaidistance.dtw import DTWSettings

    from visemecap.toolkit.evaluation.dtw import dtw_distances
    from visemecap.toolkit.evaluation.experiments import synthesize_take

    session = load_session(tiny["path"], (0,))
    settings = EvaluationSettings(pcs=(0,), experiments=TABLE4)
    takes = [select_pcs(t, (0,)) for t in session.of_kind("vcv")[:3]]
    job = Job(takes, session.library, session.speed_spm, session.gamma, settings)
    rows = evaluate_job(job).columns
    checked = 0
    for take in takes:
        _t, recorded, curves = synthesize_take(
            take, session.library, session.speed_spm, list(TABLE4), settings, session.gamma
        )
        fps = 1.0 / float(np.median(np.diff(take.times_s)))
        window = int(round(settings.dtw_window_s * fps))
        synthetic = np.column_stack(list(curves.values()))
        both = np.column_stack([recorded] * synthetic.shape[1])
        for w, pruning in ((window, True), (window, False), (2, False), (1, False), (40, False)):
            kw = DTWSettings(window=w, use_pruning=pruning).c_kwargs()
            ref = [
                dtw_cc.distance(synthetic[:, k].copy(), recorded.copy(), **kw)
                for k in range(synthetic.shape[1])
            ]
            np.testing.assert_allclose(dtw_distances(synthetic, both, w), ref, rtol=1e-12, atol=0)
        # and the table's column is that distance (the table's curves come from the batched
        # synthesis, which differs from the take-by-take one by a few 1e-9)
        for number, curve in curves.items():
            row = (rows["take_id"] == take.take_id) & (rows["experiment"] == number)
            kw = DTWSettings(window=window, use_pruning=True).c_kwargs()
            ref = dtw_cc.distance(curve.copy(), recorded.copy(), **kw)
            assert rows["dtw"][row][0] == pytest.approx(ref, rel=1e-8, abs=0)
            checked += 1
    assert checked >= 3 * 12


def test_analysis_file_without_labels_says_to_run_toolkit_label(tiny, capsys):
    code = toolkit_main(
        ["evaluate", str(tiny["unlabelled"]), "--out", str(tiny["root"] / "r-unlabelled")]
    )
    assert code == 3
    err = capsys.readouterr().err
    assert "no takes are labelled" in err and "toolkit label" in err and "Traceback" not in err


def test_analysis_file_without_library_says_to_run_toolkit_extract(tiny, capsys):
    code = toolkit_main(
        ["evaluate", str(tiny["no_library"]), "--out", str(tiny["root"] / "r-nolib")]
    )
    assert code == 3
    assert "toolkit extract" in capsys.readouterr().err
    with pytest.raises(InputError, match="no such analysis file"):
        load_session(tiny["root"] / "missing.analysis.h5")


def test_bad_arguments_exit_3(tiny, capsys):
    for extra in (["--pcs", "8"], ["--experiments", "0,25"], ["--gamma", "-1"]):
        assert (
            toolkit_main(
                ["evaluate", str(tiny["path"]), "--out", str(tiny["root"] / "r-bad"), *extra]
            )
            == 3
        )
    assert "--pcs" in capsys.readouterr().err


def test_local_processes_and_a_dask_cluster_give_identical_results(tiny):
    distributed = pytest.importorskip("distributed")
    settings = EvaluationSettings(experiments=(0, 4, 9, 13))
    base = Options(settings=settings, words=False, chunk=2)
    serial = evaluate([tiny["path"]], Options(**{**base.__dict__, "workers": 1}))
    procs = evaluate([tiny["path"]], Options(**{**base.__dict__, "workers": 2}))
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        dask = evaluate(
            [tiny["path"]], Options(**{**base.__dict__, "scheduler": cluster.scheduler_address})
        )
    for other in (procs, dask):
        a, b = serial.results[0].columns, other.results[0].columns
        assert set(a) == set(b)
        for col in a:
            if a[col].dtype.kind == "f":
                np.testing.assert_array_equal(a[col], b[col])
            else:
                assert list(a[col]) == list(b[col]), col
        sa, sb = serial.results[0].stats[1], other.results[0].stats[1]
        assert (sa.anova.statistic, sa.levene.p) == (sb.anova.statistic, sb.levene.p)


def test_selected_pcs_are_sent_to_workers_only(tiny):
    session = load_session(tiny["path"], (0, 2))
    take = session.of_kind("vcv")[0]
    small = select_pcs(take, (0, 2))
    assert small.pcs.shape == (len(take.times_s), 2)
    np.testing.assert_array_equal(small.pcs[:, 1], take.pcs[:, 2])
    assert np.isnan(session.gamma[1]) and np.isfinite(session.gamma[[0, 2]]).all()


def test_data_gamma_equals_the_synthesis_engines_gamma_from_curves(tiny):
    from visemecap.toolkit.evaluation.inputs import data_gamma
    from visemecap.toolkit.synthesis import gamma_from_curves

    with AnalysisFile.open(tiny["path"]) as a:
        curves = [c for c in a.iter_takes() if c.kind == "vcv"]
    expect = gamma_from_curves([(c.times_s, c.pcs[:, [0, 4]]) for c in curves])
    np.testing.assert_allclose(data_gamma(curves, [0, 4]), expect, rtol=1e-12)


def test_crossval_and_cross_speaker_sets(tiny, tmp_path):
    from visemecap.toolkit.evaluation.crossval import loro_libraries

    male = _tiny(tmp_path, "male")
    assert toolkit_main(["labels", "auto", str(male)]) == 0
    assert toolkit_main(["extract", str(male), "--out", str(tmp_path / "m.json")]) == 0
    settings = EvaluationSettings(experiments=(6, 9))
    ev = evaluate(
        [tiny["path"], male],
        Options(settings=settings, words=False, crossval=True, cross_speaker=True, workers=1),
    )
    sets = {(r.speaker, r.set): r for r in ev.results}
    assert set(sets) == {(s, k) for s in ("female", "male") for k in ("vcv", "vcv-loro")} | {
        ("female", "vcv-xspk-male"),
        ("male", "vcv-xspk-female"),
    }
    for r in ev.results:
        assert len(r.columns["rms"]) == 2 * 6
    # the held-out repetition is not in its library: Type 3 cells of 2 executions, not 3
    session = load_session(tiny["path"], (0,))
    for rep, lib, test in loro_libraries(session):
        assert {t.repetition for t in test} == {rep}
        assert lib.cell("type3", "aNo:C").count == 2
    assert session.library.cell("type3", "aNo:C").count == 3
    # out of sample, Type 3 centres lose their in-sample advantage
    f_in, f_out = sets[("female", "vcv")], sets[("female", "vcv-loro")]
    m9 = lambda r: np.nanmean(r.columns["rms"][r.columns["experiment"] == 9])  # noqa: E731
    assert m9(f_out) > m9(f_in)


def test_interpolating_spline_rows_equal_scipy_through_the_library_centres(tiny):
    """Experiment 19 is SciPy's clamped cubic spline through the Type 3 centres and the rest."""
    from scipy.interpolate import CubicSpline

    session = load_session(tiny["path"], (0,))
    ev = evaluate(
        [tiny["path"]],
        Options(settings=EvaluationSettings(experiments=(19, 20, 21, 24)), words=False, workers=1),
    )
    c = ev.results[0].columns
    neutral = session.library.cell("type0", "NEUTRAL").centre[0]
    for take in session.of_kind("vcv"):
        st = targets_for_sequence(
            take.sequence, session.library, "coarticulated3", "none", session.speed_spm
        )
        x = np.concatenate([[take.times_s[0]], take.instants_s, [take.times_s[-1]]])
        y = np.concatenate([[neutral], st.centre[:, 0], [neutral]])
        curve = CubicSpline(x, y, bc_type=((1, 0.0), (1, 0.0)))(take.times_s)
        row = (c["take_id"] == take.take_id) & (c["experiment"] == 19)
        expect = np.sqrt(np.mean((curve - take.pcs[:, 0]) ** 2))
        assert c["rms"][row][0] == pytest.approx(expect, rel=1e-9)
    # the fitted baselines give a finite RMS for every take
    for e in (20, 21, 24):
        assert np.isfinite(c["rms"][c["experiment"] == e]).all()


def test_target_accel_setting_and_sensitivity_grid(tiny):
    from visemecap.toolkit.evaluation.run import SENSITIVITY_GRID

    on = evaluate(
        [tiny["path"]],
        Options(
            settings=EvaluationSettings(experiments=(9, 19)), words=False, workers=1, ablation=True
        ),
    )
    off = evaluate(
        [tiny["path"]],
        Options(
            settings=EvaluationSettings(experiments=(9, 19), target_accel="off"),
            words=False,
            workers=1,
        ),
    )
    a, b = on.results[0].columns, off.results[0].columns
    assert not np.allclose(a["rms"][a["experiment"] == 9], b["rms"][b["experiment"] == 9])
    np.testing.assert_array_equal(a["rms"][a["experiment"] == 19], b["rms"][b["experiment"] == 19])
    assert off.options.settings.target_accel == "off"
    n_grid = int(np.prod([len(v) for v in SENSITIVITY_GRID.values()]))
    assert len(on.sensitivity) == n_grid
    # the interpolating spline does not depend on any setting of the grid
    assert len({round(m[19], 12) for _l, _v, m, _n in on.sensitivity}) == 1
    with pytest.raises(SystemExit) as exc:
        toolkit_main(["evaluate", str(tiny["path"]), "--out", "x", "--target-accel", "zero"])
    assert exc.value.code == 2


def test_leave_contexts_out_set(tiny):
    """--loco: every VCV take again, with a library extracted without its item; the fitted
    baselines are not run there (their fits would be made again per fold)."""
    ev = evaluate(
        [tiny["path"]],
        Options(
            settings=EvaluationSettings(experiments=(6, 9, 19, 22)),
            words=False,
            workers=1,
            loco=True,
        ),
    )
    vcv, loco = (next(r for r in ev.results if r.set == s) for s in ("vcv", "vcv-loco"))
    assert sorted(set(loco.columns["take_id"])) == sorted(set(vcv.columns["take_id"]))
    assert set(loco.columns["experiment"]) == {6, 9, 19}
    assert 22 in set(vcv.columns["experiment"])
    assert np.isfinite(loco.columns["rms"]).all()
    assert "without the items of fold" in loco.library
    # out of its library, an item's Type 3 centres are not its own: the curves change
    for e in (6, 9):
        a = vcv.columns["rms"][vcv.columns["experiment"] == e]
        b = loco.columns["rms"][loco.columns["experiment"] == e]
        assert not np.allclose(a, b)


def test_cross_speed_set(tiny, tmp_path):
    """--cross-speed: the female 200 spm takes with her 100 spm library and the reverse; the
    targets are the library's (its centres), the instants the recording's."""
    fast = _tiny(tmp_path, "female", 200)
    assert toolkit_main(["labels", "auto", str(fast)]) == 0
    assert toolkit_main(["extract", str(fast), "--out", str(tmp_path / "f200.json")]) == 0
    ev = evaluate(
        [tiny["path"], fast],
        Options(
            settings=EvaluationSettings(experiments=(6, 19)),
            words=False,
            workers=1,
            cross_speed=True,
        ),
    )
    sets = {(r.speed_spm, r.set): r for r in ev.results}
    assert set(sets) == {(100, "vcv"), (200, "vcv"), (100, "vcv-xspd-200"), (200, "vcv-xspd-100")}
    assert sets[(200, "vcv-xspd-100")].library == "female 100 spm"
    # experiment 19 through the 100 spm library's Type 3 centres at a 200 spm take's instants
    from scipy.interpolate import CubicSpline

    slow, quick = load_session(tiny["path"], (0,)), load_session(fast, (0,))
    take = quick.of_kind("vcv")[0]
    c = targets_for_sequence(
        take.sequence, slow.library, "coarticulated3", "none", 100, context="vcv"
    ).centre[:, 0]
    rest = slow.library.cell("type0", "NEUTRAL").centre[0]
    t0, t1 = take.times_s[0], take.times_s[-1]
    curve = CubicSpline(
        np.concatenate([[t0], take.instants_s, [t1]]),
        np.concatenate([[rest], c, [rest]]),
        bc_type="clamped",
    )(take.times_s)
    r = sets[(200, "vcv-xspd-100")].columns
    row = (r["take_id"] == take.take_id) & (r["experiment"] == 19)
    expect = np.sqrt(np.mean((curve - take.pcs[:, 0]) ** 2))
    assert r["rms"][row][0] == pytest.approx(expect, rel=1e-9)
    with pytest.raises(InputError, match="one speaker at two or more speeds"):
        evaluate([tiny["path"]], Options(words=False, workers=1, cross_speed=True))


@pytest.mark.parametrize(
    "settings",
    [
        EvaluationSettings(),  # Table 4 and the baselines, data gamma
        EvaluationSettings(experiments=TABLE4, gamma_rule=1e-3),  # every column gamma-raised
        EvaluationSettings(experiments=(4, 7, 10), gamma_rule="auto"),
        EvaluationSettings(experiments=(4, 7), target_accel="zero-velocity"),
        EvaluationSettings(experiments=(4, 7, 13), span="utterance", knots_per_gap=3),
    ],
    ids=["data", "raised", "auto", "zero-velocity", "utterance"],
)
def test_batched_jobs_equal_the_take_by_take_path(tiny, settings):
    """evaluate_job solves the takes of a job together (stacked by timing pattern); the
    previous take-by-take path gives the same rows: statuses and gammas identical, numbers
    within 1e-8 (the same optima; the curves differ only where the objective is flat)."""
    session = load_session(tiny["path"], (0,))
    takes = [select_pcs(t, (0,)) for t in session.takes if t.kind == "vcv"]
    broken = replace(takes[0], take_id="broken", instants_s=takes[0].instants_s[::-1])
    fitted = [
        e
        for e in map(experiment_by_number, settings.experiments)
        if isinstance(e, BaselineExperiment) and e.method != "interpolating-spline"
    ]
    fits = fit_baselines(
        session.of_kind("vcv"), session.library, session.speed_spm, (0,), fitted, settings.span
    )
    job = Job(
        takes + [broken], session.library, session.speed_spm, session.gamma, settings, fits=fits
    )
    new, old = evaluate_job(job), evaluate_job(job, batched=False)
    assert new.errors == old.errors and "broken" in new.errors
    assert new.n_rows == old.n_rows > 0
    for name, a in old.columns.items():
        b = new.columns[name]
        if a.dtype == object or a.dtype.kind == "i":
            assert list(a) == list(b), name
        else:
            assert np.array_equal(np.isfinite(a), np.isfinite(b)), name
            ok = np.isfinite(a)
            assert np.allclose(b[ok], a[ok], rtol=1e-8, atol=1e-12), name
    if settings.gamma_rule == 1e-3:
        assert "gamma-raised" in set(new.columns["status"])
