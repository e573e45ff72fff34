"""Beats judged by their numbers (rig/metronome/beat_sequence.py): gaps kept, forged numbers
rejected, the tempo rule around TEMPO while running and the lead of beat 0."""

from visemecap.rig.metronome.beat_sequence import START_LEAD_US, TOLERANCE_US, BeatSequence

P = 100_000  # 600 spm, µs


def started(start_us=1_000_000, spm=600, frame_period_us=0.0) -> BeatSequence:
    s = BeatSequence()
    s.tempo(spm)
    s.started(start_us, frame_period_us)
    return s


def test_in_order_beats_are_accepted_and_a_skipped_number_is_a_gap():
    s = started()
    got = [s.check(n, 1_000_000 + n * P) for n in (0, 1, 2, 5, 6)]
    assert all(v.accepted for v in got)
    assert [v.missing for v in got] == [0, 0, 0, 2, 0]
    assert s.missing == 2 and s.rejected_total == 0


def test_repeated_backwards_and_off_tempo_numbers_are_rejected_and_counted():
    s = started()
    assert s.check(0, 1_000_000).accepted and s.check(1, 1_000_000 + P).accepted
    assert s.check(1, 1_000_000 + P).reason == "repeated"
    assert s.check(0, 1_000_000 + 2 * P).reason == "backwards"
    # a noisy line made beat 2 read as 7: its time says 2 periods, its number 6
    assert s.check(7, 1_000_000 + 2 * P).reason == "off_tempo"
    # the real next beats are still accepted: a rejected line never moves the sequence
    assert s.check(2, 1_000_000 + 2 * P).accepted
    assert s.check(3, 1_000_000 + 3 * P + TOLERANCE_US).accepted  # at the tolerance
    # judged from the last accepted beat (3, itself at the tolerance)
    assert s.check(4, 1_000_000 + 4 * P + 2 * TOLERANCE_US + 1).reason == "off_tempo"
    assert s.rejected == {"repeated": 1, "backwards": 1, "off_tempo": 2, "unstarted": 0}


def test_the_first_beat_after_start_must_fit_its_number_and_the_lead():
    s = started(start_us=5_000_000)
    assert s.check(3, 5_000_000).reason == "off_tempo"  # beat 0's time called beat 3
    assert s.check(0, 5_000_000 + START_LEAD_US + TOLERANCE_US + 1).reason == "off_tempo"
    v = s.check(1, 5_000_000 + 20_000 + P)  # beat 0 lost; beat 1, 20 ms lead (a model's)
    assert v.accepted and v.missing == 1
    # with a frame train beat 0 may wait one frame period more
    f = started(start_us=5_000_000, frame_period_us=1e6 / 7)
    assert f.check(0, 5_000_000 + START_LEAD_US + 100_000).accepted


def test_beats_before_start_and_after_stop_are_unstarted_and_start_numbers_anew():
    s = BeatSequence()
    s.tempo(600)
    assert s.check(12, 0).reason == "unstarted"  # left running by an earlier program
    s.started(0)
    assert s.check(0, 0).accepted and s.run == 1
    s.stopped()
    assert s.check(1, P).reason == "unstarted"
    s.started(10 * P)
    assert s.check(0, 10 * P).accepted and s.run == 2  # 0 again: a new run, not backwards


def test_tempo_while_running_allows_either_period_for_the_next_beat_then_only_the_new():
    s = started(start_us=0, spm=600)
    assert s.check(0, 0).accepted and s.check(1, P).accepted
    s.tempo(300)  # 200 ms from the next beat (or the one after: devices differ)
    assert s.check(2, 2 * P).accepted  # still the old spacing
    assert s.check(3, 2 * P + 200_000).accepted  # the new one
    assert s.check(4, 2 * P + 300_000).reason == "off_tempo"  # the old one no longer


def test_without_a_known_tempo_only_the_order_is_checked():
    s = BeatSequence()
    s.started(0)
    assert s.check(0, 10).accepted and s.check(4, 20).accepted
    assert s.check(5, 15).reason == "off_tempo"  # time going backwards
