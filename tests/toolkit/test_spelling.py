"""Plain Mexican-Spanish spelling to visemes (Table 2), and clear errors for what cannot map."""

import pytest

from visemecap.errors import InputError
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.extraction.spelling import spelling_to_visemes, text_to_visemes


def v(text):
    return " ".join(spelling_to_visemes(text))


def test_dramaticamente_maps_letter_by_letter():
    assert v("dramáticamente") == "D R a B a D i K a B e N D e"


@pytest.mark.parametrize(
    "word, visemes",
    [
        ("chorro", "CH o R o"),  # ch one viseme; rr one R
        ("lluvia", "CH o B i a"),  # ll like ch (Table 2); v is B
        ("niño", "N i N o"),  # ñ -> N
        ("hola", "o L a"),  # silent h
        ("queso", "K e D o"),  # qu before e: u silent; s -> D
        ("quito", "K i D o"),
        ("guerra", "J e R a"),  # gu before e: u silent; g -> J
        ("guante", "J o a N D e"),  # gu before a keeps the u (o viseme)
        ("pingüino", "B i N J o i N o"),  # gü keeps it
        ("cena", "D e N a"),
        ("cine", "D i N e"),
        ("casa", "K a D a"),  # c before e/i is /s/
        ("gente", "J e N D e"),
        ("gato", "J a D o"),  # g before e/i /x/, else /g/: both J
        ("vaca", "B a K a"),
        ("zapato", "D a B a D o"),
        ("sol", "D o L"),
        ("cuna", "K o N a"),  # /u/ -> o viseme
        ("yo", "CH o"),
        ("hoy", "o i"),  # consonantal y like ll; final y a vowel
        ("fe", "F e"),
        ("taxi", "D a K D i"),
    ],
)
def test_spelling_rules(word, visemes):
    assert v(word) == visemes


def test_upper_case_and_spaces():
    assert v("Hola Mamá") == "o L a B a B a"


def test_unmappable_characters_are_named_with_their_position():
    with pytest.raises(InputError, match=r"cannot map '3' at position 5 of 'año 3'"):
        spelling_to_visemes("año 3")
    with pytest.raises(InputError, match=r"'ç'"):
        spelling_to_visemes("façade")
    with pytest.raises(InputError, match="no pronounced letters"):
        spelling_to_visemes("h")


def test_notation_is_recognised_and_parsed():
    assert text_to_visemes("oCHiRo") == ("o", "CH", "i", "R", "o")
    assert text_to_visemes("Hola") == ("o", "L", "a")  # capitalised spelling, not notation


def test_cli_prints_the_sequence_and_fails_clearly(capsys):
    assert toolkit_main(["visemes", "dramáticamente"]) == 0
    assert capsys.readouterr().out.strip() == "D R a B a D i K a B e N D e"
    assert toolkit_main(["visemes", "x@y"]) == 3
    assert "cannot map '@'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, visemes",
    [
        ("¿Qué tal, señor?", "K e D a L D e N o R"),  # punctuation skipped
        ("¡Hola! (sí)", "o L a D i"),
        ("«casa»; “mesa”…", "K a D a B e D a"),
        ("México", "B e J i K o"),  # the old spelling of /x/
        ("mexicanos", "B e J i K a N o D"),
        ("Oaxaca", "o a J a K a"),
        ("Texas", "D e J a D"),
        ("taxi", "D a K D i"),  # /ks/ elsewhere
        ("examen", "e K D a B e N"),
        ("xilófono", "D i L o F o N o"),  # /s/ at the start of other words
        ("un beso", "o B B e D o"),  # n before b, v, p, m is /m/: B
        ("envío", "e B B i o"),
        ("un paso", "o B B a D o"),
        ("inmóvil", "i B B o B i L"),
        ("un, beso", "o N B e D o"),  # not across a pause
        ("una", "o N a"),
        ("con dos", "K o N D o D"),
    ],
)
def test_punctuation_x_as_j_and_n_before_labials(text, visemes):
    assert v(text) == visemes


def test_the_cli_reads_a_punctuated_phrase(capsys):
    assert toolkit_main(["visemes", "¿Qué tal, señor?"]) == 0
    assert capsys.readouterr().out.strip() == "K e D a L D e N o R"
