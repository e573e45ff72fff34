"""The paper's tables, loaded from configs/, match the paper; malformed configs fail clearly."""

import shutil

import pytest

from visemecap.corpus import load_corpus, parse_viseme_notation
from visemecap.errors import ConfigError, InputError
from visemecap.paths import CONFIGS


@pytest.fixture(scope="module")
def corpus():
    return load_corpus()


def test_table2_has_14_visemes_with_their_phonemes(corpus):
    assert len(corpus.visemes) == 14
    assert [v for v in corpus.visemes if corpus.visemes[v].kind == "vowel"] == ["a", "e", "i", "o"]
    ipa = {name: {p.ipa for p in v.phonemes} for name, v in corpus.visemes.items()}
    assert ipa["B"] == {"b", "m", "p"}
    assert ipa["D"] == {"d", "s", "t"}
    assert ipa["CH"] == {"tʃ", "ʎ"}
    assert ipa["o"] == {"o", "u"}
    assert ipa["N"] == {"n", "ɲ"}
    assert corpus.visemes["J"].representative == "x"


def test_table3_gives_144_items_and_2880_segments_per_speaker(corpus):
    assert len(corpus.consonants) == 9
    items = corpus.vcv_items
    assert len(items) == 144 and len({i.name for i in items}) == 144
    assert corpus.repetitions == 10 and corpus.speeds_spm == (100, 200)
    assert corpus.segments_per_speaker() == 2880
    ana = corpus.item("aNa")
    assert ana.prompt == "taNat" and ana.sequence == ("D", "a", "N", "a", "D")


def test_table4_experiments(corpus):
    ex = corpus.experiments
    assert len(ex) == 16
    assert [e.interpolation for e in ex].count("spline") == 4  # experiments 0, 4, 5, 6
    assert (ex[0].viseme_type, ex[0].range_type, ex[0].interpolation) == (
        "static",
        "none",
        "spline",
    )
    assert (ex[9].viseme_type, ex[9].range_type, ex[9].enhanced) == (
        "coarticulated3",
        "type3",
        False,
    )
    assert (ex[13].viseme_type, ex[13].range_type, ex[13].enhanced) == (
        "coarticulated1",
        "type1",
        True,
    )
    assert all(e.enhanced == (e.number >= 10) for e in ex)


def test_table6_words(corpus):
    assert [w.text for w in corpus.words] == ["JiBeKiRoNa", "DiFaLeN", "oCHiRo", "CHeLa", "aKeBoF"]
    assert corpus.words[2].sequence == ("o", "CH", "i", "R", "o")


def test_notation_error_names_the_character(corpus):
    with pytest.raises(InputError, match=r"'x' at position 2"):
        parse_viseme_notation("axa", corpus)


def _broken_copy(tmp_path, name, old, new):
    dst = tmp_path / "configs"
    shutil.copytree(CONFIGS, dst)
    path = dst / name
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return dst, path


@pytest.mark.parametrize(
    "name,old,new,key",
    [
        ("corpus.toml", "repetitions = 10", "repetitions = \"ten\"", "repetitions"),
        ("corpus.toml", "speeds_spm = [100, 200]", "speeds_spm = [100, 2000]", "speeds_spm[1]"),
        (
            "experiments.toml",
            'range_type = "type3", enhanced = false',
            'range_type = "type9", enhanced = false',
            "experiment[3].range_type",
        ),
        ("visemes.toml", 'kind = "consonant"', 'kind = "plosive"', "viseme[2].kind"),
        ("words.toml", 'text = "oCHiRo"', 'text = "oXiRo"', "word[2].text"),
        ("corpus.toml", "repetitions = 10", "repetition = 10", "repetition"),
        ("corpus.toml", "repetitions = 10", "repetitions = 0", "repetitions"),
        ("corpus.toml", 'vowels = ["a",', 'vowels = ["B",', "vowels[0]"),
        ("corpus.toml", 'carrier = "D"', 'carrier = "T"', "carrier"),
        ("corpus.toml", 'schema = "visemecap.corpus/1"', 'schema = "x/2"', "schema"),
        ("experiments.toml", "{ number = 1,", "{ number = 7,", "experiment[].number"),
        ("experiments.toml", "enhanced = false", 'enhanced = "no"', "experiment[0].enhanced"),
        ("visemes.toml", 'name = "B"', 'name = "b"', "viseme[2].name"),
        ("visemes.toml", 'name = "B"', 'name = "a"', "viseme[2].name"),
        ("visemes.toml", 'example = "casa"', 'exmple = "casa"', "viseme[1].phonemes[0].exmple"),
        ("words.toml", "{ number = 1,", "{ numbr = 1,", "word[0].numbr"),
    ],
)
def test_malformed_config_names_file_key_and_expectation(tmp_path, name, old, new, key):
    folder, path = _broken_copy(tmp_path, name, old, new)
    with pytest.raises(ConfigError) as info:
        load_corpus(folder)
    msg = str(info.value)
    assert str(path) in msg and f"'{key}'" in msg and "expected" in msg


def test_missing_key_and_invalid_toml(tmp_path):
    folder, path = _broken_copy(tmp_path, "corpus.toml", 'carrier = "D"', "")
    with pytest.raises(ConfigError, match="carrier.*missing"):
        load_corpus(folder)
    path.write_text("vowels = [")
    with pytest.raises(InputError, match="not valid TOML"):
        load_corpus(folder)


def test_non_utf8_table_is_a_config_error(tmp_path):
    folder, path = _broken_copy(tmp_path, "words.toml", "Paper Table 6", "Paper Table 6")
    path.write_bytes(path.read_bytes().replace(b"Paper", b"P\xe1per", 1))
    with pytest.raises(ConfigError, match="not UTF-8") as info:
        load_corpus(folder)
    assert str(path) in str(info.value)
