"""Types 0-4 from takes whose curves are known polynomials, so every cell is known by hand.

Each VCV take's 7 PCs follow S(t) = base + C (t - 1)², labelled at t = 0.5, 1.0, 1.5, 2.0,
2.5 s (t V C V t), so S = base + C·[0.25, 0, 0.25, 1, 2.25] there and S'' = 2C everywhere.
Items aBa (C = 1) and aBe (C = 3), three repetitions each with base 0, 1, 2.
"""

import json

import numpy as np
import pytest

from visemecap.errors import InputError
from visemecap.toolkit.extraction.library import LabelledTake, VisemeLibrary, extract_library

FPS = 300.0
TIMES = np.arange(0, 3.0 + 1e-9, 1 / FPS)
INSTANTS = np.array([0.5, 1.0, 1.5, 2.0, 2.5])


def vcv(item, seq, base, c, rep):
    pcs = np.repeat((base + c * (TIMES - 1.0) ** 2)[:, None], 7, axis=1)
    return LabelledTake(f"vcv-{item}-r{rep}", "vcv", item, seq, TIMES, pcs, INSTANTS, "auto")


def static(v, value):
    return LabelledTake(
        f"static-{v}",
        "static",
        v,
        (v,),
        TIMES,
        np.full((len(TIMES), 7), value),
        np.array([1.5]),
        "auto",
    )


@pytest.fixture(scope="module")
def lib():
    takes = [vcv("aBa", ("D", "a", "B", "a", "D"), b, 1.0, b) for b in (0, 1, 2)]
    takes += [vcv("aBe", ("D", "a", "B", "e", "D"), b, 3.0, b) for b in (0, 1, 2)]
    takes += [static("a", 7.0), static("B", -2.0)]
    return extract_library(takes, "female", 100, min_count=5)


def c0(lib, typ, key):
    cell = lib.cell(typ, key)
    return cell.centre[0], cell.lower[0], cell.upper[0], cell.count


def test_type0_is_the_held_value(lib):
    assert c0(lib, "type0", "a") == pytest.approx((7, 7, 7, 1))
    assert c0(lib, "type0", "B")[0] == pytest.approx(-2)


def test_type1_pools_vowels_over_both_positions_and_consonants_over_contexts(lib):
    # a: V1 of aBa (0,1,2), V2 of aBa (1,2,3), V1 of aBe (0,1,2) -> 12/9, min 0, max 3
    assert c0(lib, "type1", "a") == pytest.approx((12 / 9, 0, 3, 9), abs=1e-4)
    # B: aBa (0.25, 1.25, 2.25), aBe (0.75, 1.75, 2.75) -> 9/6
    assert c0(lib, "type1", "B") == pytest.approx((1.5, 0.25, 2.75, 6), abs=1e-4)
    # e: only V2 of aBe: base + 3
    assert c0(lib, "type1", "e") == pytest.approx((4, 3, 5, 3), abs=1e-4)
    # the carrier /t/ is its own cell, not mixed into D: t1 base+0.25C, t2 base+2.25C
    assert lib.cell("type1", "carrier").count == 12
    assert "D" not in lib.cells["type1"]


def test_type2_separates_vowel_positions(lib):
    assert c0(lib, "type2", "a:V1") == pytest.approx((1, 0, 2, 6), abs=1e-4)
    assert c0(lib, "type2", "a:V2") == pytest.approx((2, 1, 3, 3), abs=1e-4)
    assert c0(lib, "type2", "B") == c0(lib, "type1", "B")


def test_type3_depends_on_item_and_position(lib):
    assert c0(lib, "type3", "aBa:C") == pytest.approx((1.25, 0.25, 2.25, 3), abs=1e-4)
    assert c0(lib, "type3", "aBe:C") == pytest.approx((1.75, 0.75, 2.75, 3), abs=1e-4)
    assert c0(lib, "type3", "aBe:V2") == pytest.approx((4, 3, 5, 3), abs=1e-4)
    assert c0(lib, "type3", "aBe:t2") == pytest.approx((1 + 6.75, 6.75, 2 + 6.75, 3), abs=1e-4)


def test_type4_is_the_acceleration_envelope_between_instants(lib):
    for seg in ("t1-V1", "V1-C", "C-V2", "V2-t2"):
        a = lib.cell("type4", f"aBa:{seg}")
        b = lib.cell("type4", f"aBe:{seg}")
        assert a.lower[0] == pytest.approx(2.0, abs=1e-6) and a.upper[0] == pytest.approx(
            2.0, abs=1e-6
        )
        assert b.bound[0] == pytest.approx(6.0, abs=1e-6) and b.count == 3


def test_cells_below_min_count_are_flagged(lib):
    doc = lib.to_dict()
    assert doc["types"]["type2"]["a:V2"]["low_count"] is True  # 3 < 5
    assert doc["types"]["type2"]["a:V1"]["low_count"] is False  # 6
    assert doc["types"]["type0"]["a"]["count"] == 1


def test_json_round_trip_and_schema_checks(lib):
    doc = json.loads(json.dumps(lib.to_dict()))
    assert doc["schema"] == "visemecap.viseme-library" and doc["schema_version"] == 1
    back = VisemeLibrary.from_dict(doc)
    for typ in ("type0", "type1", "type2", "type3", "type4"):
        assert set(back.cells[typ]) == set(lib.cells[typ])
    assert np.allclose(back.cell("type3", "aBe:C").centre, lib.cell("type3", "aBe:C").centre)
    with pytest.raises(InputError, match="not a viseme library"):
        VisemeLibrary.from_dict({"schema": "something-else"})
    with pytest.raises(InputError, match="schema version 99"):
        VisemeLibrary.from_dict({**doc, "schema_version": 99})


def test_extraction_needs_labelled_vcv_takes_with_matching_labels():
    with pytest.raises(InputError, match="no labelled VCV takes"):
        extract_library([static("a", 1.0)], "female", 100)
    bad = vcv("aBa", ("D", "a", "B", "a", "D"), 0, 1.0, 1)
    bad.instants_s = INSTANTS[:4]
    with pytest.raises(InputError, match="4 labels for 5 visemes"):
        extract_library([bad], "female", 100)
