"""Protocol v1 framing, checksums, the never-crashing parser and counter unwrapping."""

from hypothesis import given, settings
from hypothesis import strategies as st

from visemecap.rig.metronome.protocol import (
    COUNTER_MOD,
    MAX_LINE,
    LineParser,
    Message,
    Unwrapper,
    checksum,
    decode_line,
    encode,
    unwrap_step,
)


def test_checksum_is_xor_of_body_bytes_in_upper_hex():
    # T^I^M^E = 0x54^0x49^0x4D^0x45 = 0x15, worked by hand
    assert checksum(b"TIME") == 0x15
    assert encode("TIME") == b"TIME*15\n"
    assert encode("BEAT 0 4294967295").endswith(b"*%02X\n" % checksum(b"BEAT 0 4294967295"))


def test_decode_accepts_good_line_and_crlf():
    assert decode_line(b"TIME 123*%02X" % checksum(b"TIME 123")) == Message("TIME", ("123",))
    assert decode_line(b"TIME*15\r") == Message("TIME", ())


def test_decode_rejects_bad_missing_and_lowercase_checksums():
    assert decode_line(b"TIME*16") == "bad_checksum"
    assert decode_line(b"TIMF*15") == "bad_checksum"
    body = b"OK TEMPO 120"
    lower = b"%s*%02x" % (body, checksum(body))
    if lower != b"%s*%02X" % (body, checksum(body)):
        assert decode_line(lower) == "bad_checksum"
    assert decode_line(b"TIME") == "missing_checksum"
    assert decode_line(b"TIME*1") == "missing_checksum"
    assert decode_line(b"TI\xffME*15") == "not_ascii"


def test_encode_refuses_what_the_protocol_forbids():
    import pytest

    for body in ("A" * 61, "HAS*STAR", "tab\there"):
        with pytest.raises(ValueError):
            encode(body)
    assert len(encode("A" * 60)) == MAX_LINE


def test_parser_joins_partial_lines_and_counts_overlong_ones():
    p = LineParser()
    line = encode("BEAT 7 1000")
    assert p.feed(line[:4]) == []
    assert p.feed(line[4:]) == [Message("BEAT", ("7", "1000"))]
    out = p.feed(b"X" * 100 + b"\n" + encode("TIME 5") + b"junk\n")
    assert out == [Message("TIME", ("5",))]
    assert p.stats.too_long == 1 and p.stats.missing_checksum == 1 and p.stats.good == 2


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=20))
def test_fuzz_random_bytes_never_crash_and_every_line_is_counted(chunks):
    p = LineParser()
    for c in chunks:
        p.feed(c)
    data = b"".join(chunks)
    s = p.stats
    assert s.good + s.bad + s.empty == data.count(b"\n")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=80), st.integers(0, COUNTER_MOD - 1)), max_size=15))
def test_fuzz_good_lines_survive_garbage_between_them(pairs):
    p = LineParser()
    stream = b"".join(g + b"\n" + encode(f"BEAT {i} {t}") for i, (g, t) in enumerate(pairs))
    got = [m for m in p.feed(stream) if m.word == "BEAT" and len(m.args) == 2]
    expected = [Message("BEAT", (str(i), str(t))) for i, (_, t) in enumerate(pairs)]
    # garbage can itself contain a valid-looking BEAT line; ours must all be there in order
    it = iter(got)
    assert all(any(m == e for m in it) for e in expected)


def test_unwrap_across_the_wrap_and_backwards():
    u = Unwrapper()
    start = COUNTER_MOD - 1000
    assert u(start) == start
    assert u(500) == COUNTER_MOD + 500  # wrapped forward
    assert u(COUNTER_MOD - 10) == COUNTER_MOD - 10  # slightly earlier reading
    assert u(900) == COUNTER_MOD + 900
    assert unwrap_step(COUNTER_MOD - 1, 5 * COUNTER_MOD - 1, 3) == 5 * COUNTER_MOD + 3
    u.restart()  # device rebooted
    assert u(10) == 2 * COUNTER_MOD + 10
