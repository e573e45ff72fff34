"""Leave-contexts-out: a left-out item's cells come from coarser data, by hand."""

import numpy as np

from visemecap.toolkit.evaluation.crossval import with_coarser_cells
from visemecap.toolkit.extraction.library import AccelCell, Cell, VisemeLibrary


def _cell(v, n=3):
    return Cell(np.full(7, v), np.full(7, v - 1.0), np.full(7, v + 1.0), n)


def _acc(lo, hi, n=3):
    return AccelCell(np.full(7, lo), np.full(7, hi), n)


def _library():
    """Trained on aNo and iBa only (carrier D): what a fold that leaves out aBa would have."""
    return VisemeLibrary(
        "female",
        100.0,
        {
            "type0": {"a": _cell(10.0), "B": _cell(20.0), "D": _cell(30.0), "NEUTRAL": _cell(0)},
            "type1": {"a": _cell(11.0), "B": _cell(21.0), "carrier": _cell(31.0)},
            "type2": {
                "a:V1": _cell(12.0),
                "a:V2": _cell(13.0),
                "B": _cell(22.0),
                "carrier:t1": _cell(32.0),
                "carrier:t2": _cell(33.0),
            },
            "type3": {"aNo:V1": _cell(99.0), "iBa:C": _cell(98.0)},
            "type4": {
                "aNo:t1-V1": _acc(-4.0, 2.0),  # D a: the same two visemes as aBa's t1-V1
                "iBa:t1-V1": _acc(-8.0, 8.0),
                "aNo:V1-C": _acc(-1.0, 1.0),  # a N: not aBa's a B
                "iBa:V1-C": _acc(-3.0, 5.0),  # i B: not a B either
                "iBa:C-V2": _acc(-6.0, 6.0),  # B a: the same as aBa's
                "aNo:C-V2": _acc(-2.0, 2.0),
            },
        },
    )


def test_left_out_item_gets_type2_centres_and_mean_type4_of_matching_segments():
    lib = _library()
    out = with_coarser_cells(lib, {"aBa": ("D", "a", "B", "a", "D")})
    t3 = out.cells["type3"]
    # Type 3 -> Type 2 of each position: carriers, the vowel at V1 and at V2, the consonant
    assert t3["aBa:t1"] is lib.cells["type2"]["carrier:t1"]
    assert t3["aBa:V1"] is lib.cells["type2"]["a:V1"]
    assert t3["aBa:C"] is lib.cells["type2"]["B"]
    assert t3["aBa:V2"] is lib.cells["type2"]["a:V2"]
    assert t3["aBa:t2"] is lib.cells["type2"]["carrier:t2"]
    t4 = out.cells["type4"]
    # t1-V1 (D a): only aNo has it -> its cell; C-V2 (B a): only iBa -> its cell
    np.testing.assert_array_equal(t4["aBa:t1-V1"].bound, np.full(7, 4.0))
    np.testing.assert_array_equal(t4["aBa:C-V2"].bound, np.full(7, 6.0))
    # V1-C (a B): no training item has it -> the mean of every item's V1-C: (-1-3)/2, (1+5)/2
    np.testing.assert_array_equal(t4["aBa:V1-C"].lower, np.full(7, -2.0))
    np.testing.assert_array_equal(t4["aBa:V1-C"].upper, np.full(7, 3.0))
    # V2-t2: no training item has any -> left without a cell (the segment stays free)
    assert "aBa:V2-t2" not in t4
    # the training items' own cells and the input library are untouched
    assert t3["aNo:V1"].centre[0] == 99.0
    assert "aBa:V1" not in lib.cells["type3"]


def test_a_viseme_in_no_training_item_falls_back_to_type1_then_static():
    lib = _library()
    del lib.cells["type2"]["B"]
    out = with_coarser_cells(lib, {"aBa": ("D", "a", "B", "a", "D")})
    assert out.cells["type3"]["aBa:C"] is lib.cells["type1"]["B"]
    assert out.cells["type2"]["B"] is lib.cells["type1"]["B"]  # for experiments 5, 8 too
    del lib.cells["type1"]["B"]
    out = with_coarser_cells(lib, {"aBa": ("D", "a", "B", "a", "D")})
    assert out.cells["type3"]["aBa:C"] is lib.cells["type0"]["B"]
    assert out.cells["type1"]["B"] is out.cells["type2"]["B"] is lib.cells["type0"]["B"]
