"""Automatic labels against the simulator's ground truth, flags on takes that do not fit their
prompt, and the whole label -> extract path through files.

Tolerances (female speaker, 100 spm, 9 items x 3 repetitions, 0.03 mm noise): over visible
visemes (where the curve turns or dwells) the median error is at most 0.5 frame and the 95th
percentile at most 2.5 frames (measured: 0.22 and 1.36); at the first vowel (a turning point)
the 95th percentile is at most 1 frame (measured 0.57). The whole corpora of both speakers at
both speeds are in benchmarks/labelling.py and docs/labelling-and-extraction.md.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from visemecap.corpus import load_corpus
from visemecap.errors import InputError
from visemecap.simulators.corpus import simulate_session
from visemecap.simulators.speaker import SyntheticSpeaker
from visemecap.toolkit.analysis_file import AnalysisFile
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.extraction.labelling import TakeInput, label_takes
from visemecap.toolkit.extraction.library import LabelledTake, extract_library

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from labelling import take_inputs  # noqa: E402  (the benchmark's view of a session)

ITEMS = "aBa,eNo,iDe,oKa,aLi,eRa,iJo,oFe,aCHo"


@pytest.fixture(scope="module")
def session():
    return simulate_session("female", 100, seed=3, reps=3, items=ITEMS, plan=("static", "vcv"))


@pytest.fixture(scope="module")
def labelled(session):
    inputs = take_inputs(session)
    return inputs, label_takes(inputs)


def test_auto_labels_are_within_the_stated_tolerances_of_the_true_instants(session, labelled):
    _, labels = labelled
    err, vis = [], []
    for t, lab in zip(session.takes, labels):
        if t.kind == "vcv":
            assert lab.ok, lab.flags
            err.append(np.abs(lab.instants_s - t.utterance.instants_s) * session.fps)
            vis.append(t.utterance.visible)
    e, v = np.array(err), np.array(vis)
    assert np.median(e[v]) <= 0.5
    assert np.percentile(e[v], 95) <= 2.5
    assert np.percentile(e[:, 1][v[:, 1]], 95) <= 1.0
    # the first vowel's turning point is always seen as such
    found = np.array([lab.visible for t, lab in zip(session.takes, labels) if t.kind == "vcv"])
    assert found[:, 1].all()


def test_library_from_auto_labels_recovers_static_and_in_context_values(session, labelled):
    inputs, labels = labelled
    takes = [
        LabelledTake(
            i.take_id, i.kind, i.item, i.sequence, i.times_s, i.pcs, lab.instants_s, "auto"
        )
        for i, lab in zip(inputs, labels)
    ]
    lib = extract_library(takes, "female", 100, min_count=5)
    corpus = load_corpus()
    sp = SyntheticSpeaker("female", seed=3, corpus=corpus)
    # Type 0: the held value (the noise-free curve at the middle of the hold), within 1% of
    # the spread of PC 1 over the static visemes
    held = {t.item: t.utterance.produced_pc[0] for t in session.takes if t.kind == "static"}
    spread = np.ptp([h[0] for h in held.values()])
    for v, h in held.items():
        assert abs(lib.cell("type0", v).centre[0] - h[0]) < 0.01 * spread, v
    # Type 3 vowel centres are nearer the true in-context values than Type 1 centres (each
    # consonant occurs in one item only here, so its Type 1 and Type 3 cells coincide)
    d1, d3 = [], []
    for name in ITEMS.split(","):
        item = corpus.item(name)
        truth = sp.nominal(sp.vcv_plan(item, 100, 1)).produced_pc
        for p, pos in ((1, "V1"), (3, "V2")):
            d3.append(np.linalg.norm(lib.cell("type3", f"{name}:{pos}").centre - truth[p]))
            d1.append(np.linalg.norm(lib.cell("type1", item.sequence[p]).centre - truth[p]))
            assert lib.cell("type3", f"{name}:{pos}").count == 3
    # with 3 repetitions a Type 3 cell carries the executions' spread (seed 3: 0.33 vs 0.38;
    # the benchmark's 10 repetitions give 0.2 vs 0.8)
    assert np.mean(d3) < np.mean(d1)
    assert np.array_equal(lib.cell("type1", "N").centre, lib.cell("type3", "eNo:C").centre)
    assert lib.to_dict()["types"]["type3"]["aBa:C"]["low_count"] is True  # 3 < 5


def test_takes_that_do_not_fit_their_prompt_are_flagged_not_labelled(session):
    inputs = take_inputs(session)
    by_id = {i.take_id: i for i in inputs}
    # the speaker said aBa where the prompt was eNo
    by_id["vcv-eNo-r02"].pcs = by_id["vcv-aBa-r02"].pcs.copy()
    # the metronome's second beat of one take was lost
    by_id["vcv-oKa-r01"].beats_s = np.delete(by_id["vcv-oKa-r01"].beats_s, 1)
    # a take in which nothing moved
    by_id["vcv-iDe-r03"].pcs = np.zeros_like(by_id["vcv-iDe-r03"].pcs)
    labels = {lab.take_id: lab for lab in label_takes(inputs)}
    assert any(f.startswith("fits-other-item") and "aBa" in f for f in labels["vcv-eNo-r02"].flags)
    assert any(f.startswith("missing-beats") for f in labels["vcv-oKa-r01"].flags)
    assert any(f.startswith("no-movement") for f in labels["vcv-iDe-r03"].flags)
    others = [
        lab
        for tid, lab in labels.items()
        if tid not in ("vcv-eNo-r02", "vcv-oKa-r01", "vcv-iDe-r03")
    ]
    assert all(lab.ok for lab in others), [lab.flags for lab in others if not lab.ok]


def test_a_take_whose_prompt_has_no_viseme_mapping_is_a_clear_error(session):
    i = take_inputs(session)[20]
    bad = TakeInput(i.take_id, "vcv", "a#a", (), i.speed_spm, i.times_s, i.pcs, i.beats_s)
    with pytest.raises(InputError, match=r"no viseme mapping.*cannot map '#'"):
        label_takes([bad])


def test_label_then_extract_through_files_and_manual_labels_win(tmp_path, capsys):
    from visemecap.toolkit.extraction.textgrid import SUFFIX, read_textgrid, write_textgrid
    from visemecap.toolkit.simulated_session import write_session

    small = simulate_session("male", 200, seed=1, reps=3, items="aNa,eNa", plan=("static", "vcv"))
    _, ana = write_session(small, tmp_path)
    assert toolkit_main(["labels", "auto", str(ana)]) == 0
    out = tmp_path / "lib.json"
    assert toolkit_main(["extract", str(ana), "--out", str(out), "--min-count", "2"]) == 0
    doc = json.loads(out.read_text())
    assert doc["label_sources"] == {"auto": 20} and doc["types"]["type3"]["aNa:C"]["count"] == 3
    with AnalysisFile.open(ana) as a:
        assert a.read_library()["types"]["type3"]["aNa:C"] == doc["types"]["type3"]["aNa:C"]
        auto = a.read_labels("vcv-aNa-r01")
        assert auto.source == "auto"
    # a person moves one instant; extraction then uses it (and never the truth labels)
    tg_dir = tmp_path / "tg"
    tg_dir.mkdir()
    times = auto.times_s.copy()
    times[2] += 0.03
    write_textgrid(
        tg_dir / f"vcv-aNa-r01{SUFFIX}",
        auto.visemes,
        times,
        auto.confidence,
        "auto",
        0.0,
        times[-1] + 0.5,
    )
    assert read_textgrid(tg_dir / f"vcv-aNa-r01{SUFFIX}").times_s[2] == pytest.approx(times[2])
    assert toolkit_main(["labels", "import", str(ana), "--textgrid", str(tg_dir)]) == 0
    out2 = tmp_path / "lib2.json"
    assert toolkit_main(["extract", str(ana), "--out", str(out2), "--min-count", "2"]) == 0
    doc2 = json.loads(out2.read_text())
    assert doc2["label_sources"] == {"auto": 19, "manual": 1}
    assert doc2["types"]["type3"]["aNa:C"]["centre"] != doc["types"]["type3"]["aNa:C"]["centre"]
    assert doc2["types"]["type3"]["eNa:C"] == doc["types"]["type3"]["eNa:C"]
