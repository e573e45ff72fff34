"""The paper's Section 5 rules for words (Types 1-3 and acceleration), with numbers by hand.

The library below has every cell at 0 (range [-1, 1], acceleration [-1, 1]) except the cells
a test sets: each expected value is worked out in the test from the cells it names.
"""

import numpy as np
import pytest

from visemecap.corpus import load_corpus
from visemecap.errors import InputError
from visemecap.toolkit.extraction.library import POSITIONS, SEGMENTS, AccelCell, Cell, VisemeLibrary
from visemecap.toolkit.extraction.targets import targets_for_sequence

CORPUS = load_corpus()


def _cell(value, count=10, half=1.0):
    v = np.full(7, float(value))
    return Cell(v, v - half, v + half, count)


def _acc(lo, hi, count=10):
    return AccelCell(np.full(7, float(lo)), np.full(7, float(hi)), count)


def make_library(**overrides) -> VisemeLibrary:
    """A complete library with all cells at 0; ``overrides`` maps 'type:key' -> cell."""
    cells = {t: {} for t in ("type0", "type1", "type2", "type3", "type4")}
    for v in CORPUS.visemes:
        cells["type0"][v] = _cell(0)
        cells["type1"][v] = _cell(0)
    cells["type1"]["carrier"] = _cell(0)
    for v in CORPUS.vowels:
        cells["type2"][f"{v}:V1"] = _cell(0)
        cells["type2"][f"{v}:V2"] = _cell(0)
    for c in CORPUS.consonants:
        cells["type2"][c] = _cell(0)
    cells["type2"]["carrier:t1"] = _cell(0)
    cells["type2"]["carrier:t2"] = _cell(0)
    for item in CORPUS.vcv_items:
        for p in POSITIONS:
            cells["type3"][f"{item.name}:{p}"] = _cell(0)
        for s in SEGMENTS:
            cells["type4"][f"{item.name}:{s}"] = _acc(-1, 1)
    for name, cell in overrides.items():
        typ, key = name.split(":", 1)
        assert key in cells[typ], f"test sets an unknown cell {name}"
        cells[typ][key] = cell
    return VisemeLibrary("female", 100, cells, min_count=5)


def t(seq, lib, vt="coarticulated3", rt="type3", enhanced=False, **kw):
    return targets_for_sequence(seq, lib, vt, rt, 100, enhanced, **kw)


def test_type1_uses_the_visemes_single_cell():
    lib = make_library(**{"type1:i": _cell(5), "type1:B": _cell(-2)})
    r = t("JiBeKiRoNa", lib, "coarticulated1", "type1")
    assert r.centre[1, 0] == 5 and r.centre[7, 0] == 0  # i, o
    assert r.centre[2, 0] == -2 and r.lower[2, 0] == -3 and r.upper[2, 0] == -1  # B


def test_type2_vowel_between_consonants_averages_after_and_before_cells():
    # e of JiBeKiRoNa lies between B and K: mean of e:V2 (after a consonant) and e:V1 (before)
    lib = make_library(
        **{
            "type2:e:V2": Cell(np.full(7, 2.0), np.full(7, 1.0), np.full(7, 4.0), 10),
            "type2:e:V1": Cell(np.full(7, 6.0), np.full(7, 3.0), np.full(7, 8.0), 10),
        }
    )
    r = t("JiBeKiRoNa", lib, "coarticulated2", "type2")
    assert r.centre[3, 0] == pytest.approx((2 + 6) / 2)  # 4
    assert r.lower[3, 0] == pytest.approx((1 + 3) / 2)  # 2
    assert r.upper[3, 0] == pytest.approx((4 + 8) / 2)  # 6


def test_type2_word_initial_vowel_takes_the_first_vowel_cell_and_final_the_second():
    lib = make_library(**{"type2:o:V1": _cell(3), "type2:o:V2": _cell(7)})
    r = t("oCHiRo", lib, "coarticulated2", "type2")
    assert r.centre[0, 0] == 3  # o starts the word: the vowel before the consonant
    assert r.centre[4, 0] == 7  # o ends the word: the vowel after the consonant


def test_type2_consonants_use_their_pooled_cell():
    lib = make_library(**{"type2:CH": _cell(9)})
    assert t("oCHiRo", lib, "coarticulated2", "type2").centre[1, 0] == 9


def test_type3_vowel_between_consonants_inside_the_word():
    # JiBeKiRoNa, e (index 3): vowel before B is i, vowel after K is i
    # -> mean of (e given i before B) = iBe:V2 and (e given i after K) = eKi:V1
    lib = make_library(**{"type3:iBe:V2": _cell(10), "type3:eKi:V1": _cell(4)})
    r = t("JiBeKiRoNa", lib)
    assert r.centre[3, 0] == pytest.approx(7.0)
    assert r.lower[3, 0] == pytest.approx(6.0) and r.upper[3, 0] == pytest.approx(8.0)


def test_type3_vowel_after_the_words_first_consonant_averages_over_any_vowel_before():
    # JiBeKiRoNa, i (index 1): J is the first letter -> mean over v of vJi:V2 = (4+8+0+12)/4 = 6,
    # averaged with (i given e after B) = iBe:V1 = 10 -> (6 + 10) / 2 = 8
    lib = make_library(
        **{
            "type3:aJi:V2": _cell(4),
            "type3:eJi:V2": _cell(8),
            "type3:iJi:V2": _cell(0),
            "type3:oJi:V2": _cell(12),
            "type3:iBe:V1": _cell(10),
        }
    )
    assert t("JiBeKiRoNa", lib).centre[1, 0] == pytest.approx(8.0)


def test_type3_vowel_before_the_words_last_consonant_averages_over_any_vowel_after():
    # DiFaLeN, e (index 5): N is the last letter -> mean over v of eNv:V1 = (2+2+6+6)/4 = 4,
    # averaged with (e given a before L) = aLe:V2 = -4 -> (4 + -4) / 2 = 0
    lib = make_library(
        **{
            "type3:eNa:V1": _cell(2),
            "type3:eNe:V1": _cell(2),
            "type3:eNi:V1": _cell(6),
            "type3:eNo:V1": _cell(6),
            "type3:aLe:V2": _cell(-4),
        }
    )
    assert t("DiFaLeN", lib).centre[5, 0] == pytest.approx(0.0)
    # and with the other term moved, the mean moves by half of it
    lib2 = make_library(
        **{
            "type3:eNa:V1": _cell(2),
            "type3:eNe:V1": _cell(2),
            "type3:eNi:V1": _cell(6),
            "type3:eNo:V1": _cell(6),
            "type3:aLe:V2": _cell(4),
        }
    )
    assert t("DiFaLeN", lib2).centre[5, 0] == pytest.approx(4.0)


def test_type3_word_initial_and_final_vowels_use_the_vowel_on_the_other_side():
    # oCHiRo: first o = (o given i after CH) = oCHi:V1; last o = (o given i before R) = iRo:V2
    lib = make_library(
        **{
            "type3:oCHi:V1": _cell(3),
            "type3:iRo:V2": _cell(-5),
            "type3:oCHo:V1": _cell(100),
            "type3:oRo:V2": _cell(100),
        }
    )
    r = t("oCHiRo", lib)
    assert r.centre[0, 0] == 3 and r.centre[4, 0] == -5


def test_type3_consonants_depend_on_both_vowels_or_average_a_missing_side():
    lib = make_library(
        **{
            "type3:oCHi:C": _cell(6),
            "type3:aJi:C": _cell(1),
            "type3:eJi:C": _cell(2),
            "type3:iJi:C": _cell(3),
            "type3:oJi:C": _cell(6),
            "type3:eNa:C": _cell(-8),
        }
    )
    assert t("oCHiRo", lib).centre[1, 0] == 6
    assert t("JiBeKiRoNa", lib).centre[0, 0] == pytest.approx((1 + 2 + 3 + 6) / 4)  # 3
    assert t("DiFaLeN", lib).centre[6, 0] == pytest.approx(-8 / 4)  # eNa, others 0 -> -2


def test_acceleration_ranges_follow_the_same_rules():
    lib = make_library(
        **{
            "type4:oCHi:V1-C": _acc(-30, 10),
            "type4:oCHi:C-V2": _acc(-2, 4),
            "type4:aJi:C-V2": _acc(-4, 8),
            "type4:eJi:C-V2": _acc(-4, 8),
            "type4:iJi:C-V2": _acc(-8, 0),
            "type4:oJi:C-V2": _acc(-8, 0),
            "type4:eNa:V1-C": _acc(-9, 13),
        }
    )
    r = t("oCHiRo", lib, enhanced=True)
    assert r.accel_lower[0, 0] == -30 and r.accel_upper[0, 0] == 10 and r.accel_bound[0, 0] == 30
    assert r.accel_bound[1, 0] == 4
    # word-initial J -> i: mean over v of vJi:C-V2: lower (-4-4-8-8)/4 = -6, upper (8+8+0+0)/4 = 4
    j = t("JiBeKiRoNa", lib, enhanced=True)
    assert j.accel_lower[0, 0] == pytest.approx(-6) and j.accel_upper[0, 0] == pytest.approx(4)
    assert j.accel_bound[0, 0] == pytest.approx(6)
    # word-final e -> N: mean over v of eNv:V1-C: lower (-9-1-1-1)/4 = -3, upper (13+1+1+1)/4 = 4
    d = t("DiFaLeN", lib, enhanced=True)
    assert d.accel_lower[5, 0] == pytest.approx(-3) and d.accel_upper[5, 0] == pytest.approx(4)
    assert d.accel_bound.shape == (6, 7)
    assert t("oCHiRo", lib).accel_bound is None  # not enhanced: no local limits


def test_a_vcv_take_uses_its_items_own_cells_including_the_carriers():
    lib = make_library(
        **{
            "type3:aNo:t1": _cell(1),
            "type3:aNo:V1": _cell(2),
            "type3:aNo:C": _cell(3),
            "type3:aNo:V2": _cell(4),
            "type3:aNo:t2": _cell(5),
            "type2:carrier:t2": _cell(-1),
            "type4:aNo:V2-t2": _acc(-7, 2),
        }
    )
    r = t(("D", "a", "N", "o", "D"), lib, enhanced=True)
    assert r.context == "vcv"
    assert list(r.centre[:, 0]) == [1, 2, 3, 4, 5]
    assert r.accel_bound[3, 0] == 7
    assert t(("D", "a", "N", "o", "D"), lib, "coarticulated2", "type2").centre[4, 0] == -1
    # the same visemes read as a word follow the word rules instead
    w = t(("D", "a", "N", "o", "D"), lib, context="word")
    assert w.context == "word" and w.centre[2, 0] == 3  # N between a and o: aNo:C


def test_centres_and_ranges_can_come_from_different_types():
    lib = make_library(
        **{
            "type0:a": _cell(50),
            "type1:a": Cell(np.zeros(7), np.full(7, -3.0), np.full(7, 2.0), 10),
        }
    )
    r = t("aBa", lib, "static", "type1")
    assert r.centre[0, 0] == 50 and r.lower[0, 0] == -3 and r.upper[0, 0] == 2
    n = t("aBa", lib, "static", "none")
    assert np.array_equal(n.lower, n.centre) and np.array_equal(n.upper, n.centre)


def test_counts_take_the_weakest_cell_and_flag_low_counts():
    lib = make_library(**{"type3:iBe:V2": _cell(0, count=3)})
    r = t("JiBeKiRoNa", lib)
    assert r.count[3] == 3 and r.low_count[3] and not r.low_count[5]


def test_sequences_without_a_rule_and_wrong_speeds_are_clear_errors():
    lib = make_library()
    with pytest.raises(InputError, match="two vowels in a row"):
        t(("B", "a", "e", "B"), lib)
    with pytest.raises(InputError, match="no viseme library at 200 spm"):
        targets_for_sequence("oCHiRo", lib, "coarticulated3", "type3", 200)
    with pytest.raises(InputError, match="unknown viseme type"):
        targets_for_sequence("oCHiRo", lib, "type9", "type3", 100)
    del lib.cells["type3"]["iRo:V2"]
    with pytest.raises(InputError, match="no type3 cell 'iRo:V2'"):
        t("oCHiRo", lib)


def test_targets_feed_the_synthesis_model():
    lib = make_library(**{"type3:oCHi:V1": _cell(3)})
    r = t("oCHiRo", lib, enhanced=True)
    tg = r.to_targets(np.arange(5) * 0.2, pcs=[0])
    assert tg.n_pcs == 1 and tg.centre[0, 0] == 3 and tg.accel_bounds.shape == (4, 1)
