"""Labels out to Praat TextGrids and back (praatio), and the bad-input errors around them."""

import numpy as np
import pytest
from praatio import textgrid as ptg

from visemecap.toolkit.analysis_file import AnalysisFile, AnalysisMetadata, Labels, TakeCurves
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.extraction.textgrid import read_textgrid

SEQ = ("D", "a", "N", "a", "D")
AUTO = np.array([0.40, 0.62, 1.18, 1.45, 1.59])


def make_analysis(path, with_takes=True):
    meta = AnalysisMetadata("none.h5", "test-session", "female", 100.0, True, "default", "test")
    with AnalysisFile.create(path, meta) as a:
        if with_takes:
            t = np.arange(0, 2.4 + 1e-9, 1 / 300)
            for r in (1, 2):
                a.write_take(
                    TakeCurves(
                        f"vcv-aNa-r0{r}", "aNa", "vcv", r, 100.0, SEQ, t, np.zeros((len(t), 7))
                    )
                )
                a.write_labels(
                    f"vcv-aNa-r0{r}", Labels(list(SEQ), AUTO + 0.01 * r, "auto", np.full(5, 0.8))
                )
    return path


def test_export_edit_one_point_import_and_the_change_is_there(tmp_path, capsys):
    ana = make_analysis(tmp_path / "s.analysis.h5")
    tg_dir = tmp_path / "tg"
    assert toolkit_main(["labels", "export", str(ana), "--textgrid", str(tg_dir)]) == 0
    f = tg_dir / "vcv-aNa-r01.TextGrid"
    assert read_textgrid(f).visemes == list(SEQ)
    assert np.allclose(read_textgrid(f).times_s, AUTO + 0.01)

    # a person moves the consonant's point by 12 ms in Praat (edited here through praatio)
    tg = ptg.openTextgrid(str(f), includeEmptyIntervals=False)
    tier = tg.getTier("visemes")
    entries = [(p.time + (0.012 if p.label == "N" else 0.0), p.label) for p in tier.entries]
    tg.replaceTier(
        "visemes", ptg.PointTier("visemes", entries, tier.minTimestamp, tier.maxTimestamp)
    )
    tg.save(str(f), format="short_textgrid", includeBlankSpaces=False)

    assert (
        toolkit_main(["labels", "import", str(ana), "--textgrid", str(tg_dir), "--changed-only"])
        == 0
    )
    assert "manual labels for 1 takes" in capsys.readouterr().out
    with AnalysisFile.open(ana) as a:
        lab = a.read_labels("vcv-aNa-r01")
        assert lab.source == "manual"
        assert lab.times_s[2] == pytest.approx(AUTO[2] + 0.01 + 0.012, abs=1e-9)
        assert np.allclose(np.delete(lab.times_s, 2), np.delete(AUTO + 0.01, 2))
        assert a.read_labels("vcv-aNa-r02").source == "auto"  # unchanged file not imported
        assert a.read_labels("vcv-aNa-r01", prefer=("auto",)).times_s[2] == pytest.approx(
            AUTO[2] + 0.01
        )


def test_a_textgrid_for_a_take_that_does_not_exist_is_refused_and_nothing_is_imported(
    tmp_path, capsys
):
    ana = make_analysis(tmp_path / "s.analysis.h5")
    tg_dir = tmp_path / "tg"
    toolkit_main(["labels", "export", str(ana), "--textgrid", str(tg_dir)])
    (tg_dir / "vcv-aNa-r01.TextGrid").rename(tg_dir / "vcv-eBo-r07.TextGrid")
    assert toolkit_main(["labels", "import", str(ana), "--textgrid", str(tg_dir)]) == 3
    err = capsys.readouterr().err
    assert "no take 'vcv-eBo-r07'" in err and "nothing imported" in err
    with AnalysisFile.open(ana) as a:
        assert a.read_labels("vcv-aNa-r02").source == "auto"


def test_renamed_missing_or_reordered_points_are_refused(tmp_path, capsys):
    ana = make_analysis(tmp_path / "s.analysis.h5")
    tg_dir = tmp_path / "tg"
    toolkit_main(["labels", "export", str(ana), "--textgrid", str(tg_dir)])
    f = tg_dir / "vcv-aNa-r01.TextGrid"
    tg = ptg.openTextgrid(str(f), includeEmptyIntervals=False)
    tier = tg.getTier("visemes")
    moved = [(p.time + (0.7 if p.label == "N" else 0.0), p.label) for p in tier.entries]
    tg.replaceTier("visemes", ptg.PointTier("visemes", moved, tier.minTimestamp, tier.maxTimestamp))
    tg.save(str(f), format="long_textgrid", includeBlankSpaces=False)
    assert toolkit_main(["labels", "import", str(ana), "--textgrid", str(tg_dir)]) == 3
    assert "out of order" in capsys.readouterr().err
    dropped = [(p.time, p.label) for p in tier.entries][:4]
    tg.replaceTier(
        "visemes", ptg.PointTier("visemes", dropped, tier.minTimestamp, tier.maxTimestamp)
    )
    tg.save(str(f), format="long_textgrid", includeBlankSpaces=False)
    assert toolkit_main(["labels", "import", str(ana), "--textgrid", str(tg_dir)]) == 3
    assert "has 4 points" in capsys.readouterr().err


def test_labelling_an_analysis_file_without_pc_curves_is_a_clear_error(tmp_path, capsys):
    ana = make_analysis(tmp_path / "empty.analysis.h5", with_takes=False)
    assert toolkit_main(["labels", "auto", str(ana)]) == 3
    assert "no takes with PC curves" in capsys.readouterr().err
    assert toolkit_main(["extract", str(ana), "--out", str(tmp_path / "lib.json")]) == 3
    assert "no labelled VCV takes" in capsys.readouterr().err
