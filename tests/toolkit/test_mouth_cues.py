"""Rhubarb mouth cues: the viseme -> shape table and cues from instants."""

import csv
import io
import json

import numpy as np
import pytest

from visemecap.corpus import load_corpus
from visemecap.errors import InputError
from visemecap.toolkit.mouth_cues import (
    RHUBARB_SHAPES,
    SHAPES,
    cues_from_instants,
    rhubarb_json,
    rhubarb_tsv,
    shape_of,
)


def test_every_viseme_of_the_corpus_has_a_rhubarb_shape_and_only_those():
    names = set(load_corpus().visemes)
    assert set(SHAPES) == names
    assert set(SHAPES.values()) <= set(RHUBARB_SHAPES)
    # where the lips are is what a shape shows: closed, labiodental, rounded, wide open, rest
    assert (shape_of("B"), shape_of("F"), shape_of("o"), shape_of("a")) == ("A", "G", "E", "D")
    assert shape_of("NEUTRAL") == "X" and shape_of("L") == "H"
    with pytest.raises(InputError, match="no mouth shape"):
        shape_of("Q")


def test_cues_cover_the_take_and_hold_each_viseme_around_its_instant():
    visemes = ["D", "a", "B", "o", "D"]
    times = np.array([0.50, 0.80, 1.10, 1.40, 1.70])
    cues = cues_from_instants(visemes, times, 2.5)
    assert cues[0].start_s == 0 and cues[-1].end_s == 2.5
    assert [c.shape for c in cues] == ["X", "B", "D", "A", "E", "B", "X"]
    for a, b in zip(cues, cues[1:]):
        assert a.end_s == pytest.approx(b.start_s)  # contiguous
    for c, t in zip(cues[1:-1], times):
        assert c.start_s < t < c.end_s
    # boundaries half-way between instants; 0.1 s lead-in and hold at the ends
    assert [round(c.start_s, 6) for c in cues[1:]] == [0.4, 0.65, 0.95, 1.25, 1.55, 1.8]


def test_one_shape_in_a_row_is_one_cue_and_an_unsorted_input_is_sorted():
    cues = cues_from_instants(["D", "K", "a"], [0.9, 0.5, 0.7], 1.2)
    assert [(c.shape, c.viseme) for c in cues] == [
        ("X", ""),
        ("B", "K"),
        ("D", "a"),
        ("B", "D"),
        ("X", ""),
    ]
    merged = cues_from_instants(["D", "K"], [0.5, 0.7], 1.0)
    assert [(c.shape, c.viseme) for c in merged] == [("X", ""), ("B", "D K"), ("X", "")]


def test_tsv_and_json_are_rhubarbs_formats():
    cues = cues_from_instants(["D", "a", "D"], [0.5, 0.8, 1.1], 1.5)
    rows = list(csv.reader(io.StringIO(rhubarb_tsv(cues, 1.5)), delimiter="\t"))
    assert rows == [["0.00", "X"], ["0.40", "B"], ["0.65", "D"], ["0.95", "B"], ["1.20", "X"]]
    doc = json.loads(rhubarb_json(cues, 1.5))
    assert doc["metadata"]["duration"] == 1.5
    assert [(c["start"], c["end"], c["value"]) for c in doc["mouthCues"]] == [
        (0.0, 0.4, "X"),
        (0.4, 0.65, "B"),
        (0.65, 0.95, "D"),
        (0.95, 1.2, "B"),
        (1.2, 1.5, "X"),
    ]
