"""`toolkit synth --targets` end to end: curve file checked independently, CSV, plot, exit codes."""

import json

import numpy as np
import pytest
from scipy.interpolate import BSpline

from visemecap.toolkit.cli import main

CSV = """time_s,centre,min,max,a,label
0.00,0.0,-0.1,0.1,0,D
0.20,1.5,1.2,1.8,0,a
0.35,-1.0,-1.2,-0.7,0.5,B
0.50,1.2,0.9,1.4,0,a
0.70,0.0,-0.1,0.1,0,D
"""


@pytest.fixture
def targets_csv(tmp_path):
    path = tmp_path / "targets.csv"
    path.write_text(CSV)
    return path


def test_synth_writes_a_curve_file_that_reevaluates_independently(targets_csv, tmp_path, capsys):
    out, csv_path, png = tmp_path / "curve.json", tmp_path / "curve.csv", tmp_path / "curve.png"
    code = main(
        [
            "synth",
            "--targets",
            str(targets_csv),
            "--out",
            str(out),
            "--csv",
            str(csv_path),
            "--plot",
            str(png),
            "--gamma",
            "auto",
            "--mu",
            "2e-6",
        ]
    )
    assert code == 0
    assert "status optimal" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["degree"] == 3 and doc["mu"] == 2e-6 and doc["status"] == "optimal"
    assert doc["constraints"] == {
        "boundary": True,
        "ranges": True,
        "local_accel": False,
        "global_accel": True,
        "zero_accel": True,
    }
    assert doc["gamma_setting"] == "auto" and doc["gamma"][0] > 0
    spline = BSpline(np.array(doc["knots"]), np.array(doc["control_points"][0]), doc["degree"])
    times = np.array(doc["targets"]["times_s"])
    s = spline(times)
    lower, upper = np.array(doc["targets"]["lower"])[:, 0], np.array(doc["targets"]["upper"])[:, 0]
    assert np.all(s >= lower - 1e-8) and np.all(s <= upper + 1e-8)
    t = np.linspace(*doc["domain_s"], 2001)
    assert np.abs(spline.derivative(2)(t)).max() <= doc["gamma"][0] * (1 + 1e-8)
    assert spline(0.0) == pytest.approx(0.0, abs=1e-10)  # at rest at the first centre
    assert spline.derivative(1)(0.7) == pytest.approx(0.0, abs=1e-8)
    table = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert csv_path.read_text().splitlines()[0] == "time_s,value,velocity,acceleration"
    assert table[:, 1] == pytest.approx(spline(table[:, 0]), abs=1e-8)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_synth_infeasible_request_exits_4_with_the_conflict(targets_csv, capsys):
    assert main(["synth", "--targets", str(targets_csv), "--gamma", "5"]) == 4
    err = capsys.readouterr().err
    assert "infeasible" in err and "gamma" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "content, fragment",
    [
        ("time_s,centre,max\n0,0,1\n", "missing column(s) min"),
        ("time_s,centre,min,max\n0,0,-1,1\n0.2,abc,0,1\n", "line 3: column 'centre'"),
        ("time_s,centre,min,max\n", "no targets"),
        ("time_s,centre,min,max\n0.2,0,-1,1\n0.1,0,-1,1\n", "strictly increasing"),
        ("time_s,centre,min,max\n0,0,1,-1\n0.2,0,-1,1\n", "above max"),
    ],
)
def test_synth_bad_csv_exits_3_and_says_what_is_wrong(tmp_path, capsys, content, fragment):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    assert main(["synth", "--targets", str(path)]) == 3
    assert fragment in capsys.readouterr().err


def test_synth_missing_file_and_bad_gamma_exit_3(tmp_path, targets_csv, capsys):
    assert main(["synth", "--targets", str(tmp_path / "nope.csv")]) == 3
    assert main(["synth", "--targets", str(targets_csv), "--gamma", "fast"]) == 3
    assert "--gamma must be" in capsys.readouterr().err


@pytest.fixture(scope="module")
def library_json(tmp_path_factory):
    """A small viseme library (aNa at 100 spm, 6 repetitions, plus held D, a, N, NEUTRAL) from
    the synthetic speaker, labelled at its true instants."""
    from visemecap.corpus import load_corpus
    from visemecap.simulators.speaker import SyntheticSpeaker
    from visemecap.toolkit.extraction.library import LabelledTake, extract_library

    corpus = load_corpus()
    speaker = SyntheticSpeaker("female", seed=1)
    item = corpus.item("aNa")
    plans = [speaker.vcv_plan(item, 100, r) for r in range(6)] + [
        speaker.static_plan(v) for v in ("D", "a", "N", "NEUTRAL")
    ]
    takes = [
        LabelledTake(
            u.plan.key,
            u.plan.kind,
            item.name if u.plan.kind == "vcv" else u.sequence[0],
            u.sequence,
            u.times_s,
            u.pcs,
            u.instants_s,
            "manual",
        )
        for u in speaker.speak_many(plans)
    ]
    lib = extract_library(takes, "female", 100, min_count=3, corpus=corpus)
    path = tmp_path_factory.mktemp("lib") / "library.json"
    path.write_text(json.dumps(lib.to_dict()))
    return path


def synth_word(library, experiment: int, *more: str) -> int:
    """``toolkit synth`` of DaNaD from ``library`` under ``experiment``; its exit code."""
    return main(
        [
            "synth",
            "--library",
            str(library),
            "--word",
            "DaNaD",
            "--experiment",
            str(experiment),
            *more,
        ]
    )


def test_synth_from_the_library_meets_the_experiment_ranges_on_all_pcs(library_json, tmp_path):
    out = tmp_path / "curve.json"
    assert synth_word(library_json, 9, "--speed", "100", "--out", str(out), "--gamma", "auto") == 0
    doc = json.loads(out.read_text())
    assert doc["pcs"] == [f"pc{k}" for k in range(1, 8)] and len(doc["control_points"]) == 7
    assert doc["request"]["experiment"] == 9 and doc["constraints"]["ranges"]
    tg = doc["targets"]
    for k in range(7):
        s = BSpline(np.array(doc["knots"]), np.array(doc["control_points"][k]), 3)(tg["times_s"])
        assert np.all(s >= np.array(tg["lower"])[:, k] - 1e-8)
        assert np.all(s <= np.array(tg["upper"])[:, k] + 1e-8)


def test_synth_from_the_library_spline_experiment_passes_through_the_centres(
    library_json, tmp_path
):
    out = tmp_path / "curve.json"
    assert synth_word(library_json, 4, "--speed", "100", "--out", str(out)) == 0
    doc = json.loads(out.read_text())
    assert doc["solver"] == "spline" and not doc["constraints"]["ranges"]
    tg = doc["targets"]
    s = BSpline(np.array(doc["knots"]), np.array(doc["control_points"]).T, 3)(tg["times_s"])
    assert s == pytest.approx(np.array(tg["centre"]), abs=1e-9)


def test_synth_library_errors_exit_3(library_json, tmp_path, capsys):
    assert synth_word(library_json, 9) == 2  # a usage error
    assert "--library needs --speed" in capsys.readouterr().err
    assert synth_word(library_json, 9, "--speed", "200") == 3
    assert "200 spm" in capsys.readouterr().err
    assert synth_word(tmp_path / "none.json", 9, "--speed", "100") == 3
