"""What noise gets through the line check: protocol v1's 8-bit XOR against the CRC16 extension.

Noise model: every bit of a line's body flips on its own with probability ``p`` (the check
digits arrive intact, so the question is only whether the check still matches). XOR8 misses
an error when every one of its 8 bit columns has an even number of flips, so over an N-byte
body::

    P(missed, line changed) = ((1 + (1 - 2p)^N) / 2)^8 - (1 - p)^(8N)

CRC-16/CCITT-FALSE misses only error patterns its polynomial divides: none of up to 3 bits
or bursts up to 16 bits at these lengths, about 2^-16 of the rest.
"""

from __future__ import annotations

import binascii

import numpy as np
from scipy.stats import poisson

from visemecap.rig.metronome.protocol import CRC16, XOR8, LineParser, crc16, decode_line

BODY = b"BEAT 12345 4294901234"  # a beat line's body, 21 bytes
TRIALS = 300_000


def flipped_bodies(p: float, trials: int, seed: int) -> np.ndarray:
    """``trials`` copies of BODY with every bit flipped with probability ``p``, (trials, N)."""
    rng = np.random.default_rng(seed)
    flips = rng.random((trials, len(BODY), 8)) < p
    masks = np.packbits(flips, axis=2, bitorder="little")[:, :, 0]
    return np.frombuffer(BODY, np.uint8)[None, :] ^ masks


def xor_theory(p: float, n_bytes: int) -> float:
    return ((1 + (1 - 2 * p) ** n_bytes) / 2) ** 8 - (1 - p) ** (8 * n_bytes)


def test_crc16_is_the_catalogue_crc_ccitt_false():
    assert crc16(b"123456789") == 0x29B1  # the catalogue's check value for CCITT-FALSE
    assert binascii.crc_hqx(b"123456789", 0) == 0x31C3  # XMODEM: same polynomial, init 0


def test_a_two_bit_error_xor8_passes_forges_a_beat_number_and_crc16_catches_it():
    # '1' (0x31) -> '0' (0x30) and '2' (0x32) -> '3' (0x33): bit 0 flipped in two bytes
    good, forged = b"BEAT 12 3456789", b"BEAT 03 3456789"
    xor_line = good + b"*%02X" % XOR8.of(good)
    crc_line = good + b"*%04X" % CRC16.of(good)
    hit = forged + xor_line[len(good) :]
    assert decode_line(hit).args == ("03", "3456789")  # XOR8 lets beat 3 through
    assert decode_line(forged + crc_line[len(good) :]) == "bad_checksum"
    # every flip of one bit in two body bytes (same column) passes XOR8, none passes CRC16
    n_xor = n_crc = total = 0
    for i in range(len(good)):
        for j in range(i + 1, len(good)):
            for bit in range(7):
                b = bytearray(good)
                b[i] ^= 1 << bit
                b[j] ^= 1 << bit
                total += 1
                n_xor += XOR8.of(bytes(b)) == XOR8.of(good)
                n_crc += CRC16.of(bytes(b)) == CRC16.of(good)
    assert n_xor == total and n_crc == 0
    # and a parser switched to CRC16 refuses the XOR8-framed line outright
    p = LineParser(accept=(CRC16,))
    assert p.feed(xor_line + b"\n") == [] and p.stats.weak_checksum == 1


def test_measured_miss_rates_over_random_bit_noise_match_the_theory():
    for p, seed in ((0.01, 1), (0.05, 2)):
        bodies = flipped_bodies(p, TRIALS, seed)
        changed = (bodies != np.frombuffer(BODY, np.uint8)).any(axis=1)
        xor_ok = np.bitwise_xor.reduce(bodies, axis=1) == XOR8.of(BODY)
        want = CRC16.of(BODY)
        crc_ok = np.array([binascii.crc_hqx(b.tobytes(), 0xFFFF) == want for b in bodies])
        xor_missed = int((xor_ok & changed).sum())
        crc_missed = int((crc_ok & changed).sum())
        # XOR8: the binomial count within 5 standard deviations of the formula
        expect = xor_theory(p, len(BODY)) * TRIALS
        sd = np.sqrt(expect * (1 - expect / TRIALS))
        assert abs(xor_missed - expect) < 5 * sd, (p, xor_missed, expect)
        # CRC16: at most what 2^-16 of every changed line would give, by a Poisson bound
        # exceeded with probability 1e-6
        bound = poisson.ppf(1 - 1e-6, changed.sum() / 2**16)
        assert crc_missed <= bound, (p, crc_missed, bound)
        # XOR8 lets through far more than the "1 in 256" a random check would
        assert xor_missed / changed.sum() > 1 / 256
