"""The take protocol against a scripted session: skip, pause, redo, quit, device failure."""

import io
import itertools
import socket

from visemecap.corpus import load_corpus
from visemecap.rig.config import TakeConfig
from visemecap.rig.daemon import sd_notify
from visemecap.rig.metronome.link import Beat
from visemecap.rig.plan import build_plan
from visemecap.rig.takes import Operator, Problem, TakeProtocol, required_beats


class FakeSession:
    """Beats every 10 ms of a fake clock; records what the protocol writes."""

    tempo_spm = 600

    def __init__(self, fail_at_beat=None):
        self.n = itertools.count()
        self.begun, self.ended, self.said, self.numbers = [], [], [], []
        self.fail_at_beat, self.failing = fail_at_beat, False

    def next_beat(self, timeout_s):
        i = next(self.n)
        if i == self.fail_at_beat:
            self.failing = True
        return Beat(i, i * 100_000, i * 100_000, 1_000_000_000 + i * 100_000_000, i)

    def drain_beats(self):
        pass

    def problem(self):
        if self.failing:
            self.failing = False  # the camera is back right after reporting
            return Problem("camera left: lost: unplugged")
        return None

    def devices_ready(self):
        return True

    def begin_take(self, take):
        self.begun.append(take)

    def end_take(self, take_id, status, end_ns, reason="", beats=None):
        self.ended.append((take_id, status, end_ns, reason))
        self.numbers.append(beats)

    def frames_through(self, host_ns, timeout_s):
        pass

    def progress(self, done, total, current, state):
        pass

    def say(self, text):
        self.said.append(text)


def plan(n=3):
    return build_plan(load_corpus(), "vcv", 600, reps=1, items=n)


def run(session, answers, entries, no_prompt=False, existing=(), vcv_beats=3):
    op = Operator(io.StringIO(answers))
    cfg = TakeConfig(count_in_beats=2, vcv_beats=vcv_beats)
    return TakeProtocol(session, cfg, op, no_prompt=no_prompt).run(entries, list(existing))


def test_takes_run_from_a_beat_to_a_beat_after_the_count_in():
    s = FakeSession()
    assert run(s, "\n\n\n", plan(3)) == "finished"
    assert [t.take_id for t in s.begun] == ["vcv-aBa-r01-a1", "vcv-aBe-r01-a1", "vcv-aBi-r01-a1"]
    # count-in beats 0, 1; start on beat 2; 3 beats later (beat 5) it ends
    assert s.begun[0].start_ns == 1_000_000_000 + 2 * 100_000_000
    assert s.ended[0] == ("vcv-aBa-r01-a1", "complete", 1_000_000_000 + 5 * 100_000_000, "")
    assert "  2..." in s.said and "  1..." in s.said


def test_skip_pause_redo_quit():
    s = FakeSession()
    # aBa: skip the next (aBe); aBi: pause, Enter to go on; aBo: redo it; the redo: quit
    assert run(s, "s\np\n\nr\nq\n", plan(4)) == "quit"
    ids = [t.take_id for t in s.begun]
    assert ids == ["vcv-aBa-r01-a1", "vcv-aBi-r01-a1", "vcv-aBo-r01-a1", "vcv-aBo-r01-a2"]
    assert s.begun[3].supersedes == "vcv-aBo-r01-a1" and s.begun[2].supersedes is None
    assert any("skipped vcv aBe" in x for x in s.said)
    assert any("paused" in x for x in s.said)


def test_end_of_operator_input_quits_and_no_prompt_does_not_wait():
    s = FakeSession()
    assert run(s, "", plan(3)) == "quit"
    assert len(s.begun) == 1
    s = FakeSession()
    assert run(s, "", plan(3), no_prompt=True) == "finished"
    assert len(s.ended) == 3


def test_device_failure_aborts_the_take_and_the_item_is_recorded_again():
    s = FakeSession(fail_at_beat=3)  # inside the first take (beats 2..5)
    assert run(s, "", plan(2), no_prompt=True) == "finished"
    assert [(e[0], e[1]) for e in s.ended] == [
        ("vcv-aBa-r01-a1", "aborted"),
        ("vcv-aBa-r01-a2", "complete"),
        ("vcv-aBe-r01-a1", "complete"),
    ]
    assert s.ended[0][3] == "camera left: lost: unplugged"


def test_sd_notify_sends_to_the_notify_socket(tmp_path, monkeypatch):
    path = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        srv.settimeout(2)
        monkeypatch.setenv("NOTIFY_SOCKET", path)
        sd_notify("READY=1")
        assert srv.recv(100) == b"READY=1"
    monkeypatch.delenv("NOTIFY_SOCKET")
    sd_notify("READY=1")  # no socket: silently nothing


class NumberedSession(FakeSession):
    """Beats with the numbers given (device numbers; a number left out was lost), 100 ms
    apart on the device's own schedule; then in order from where the list ends."""

    def __init__(self, numbers, runs=None):
        super().__init__()
        self.numbers_in = list(numbers)
        self.runs = list(runs) if runs is not None else [1] * len(self.numbers_in)

    def next_beat(self, timeout_s):
        if self.numbers_in:
            n, run = self.numbers_in.pop(0), self.runs.pop(0)
        else:
            n, run = self.last + 1, self.last_run
        self.last, self.last_run = n, run
        return Beat(n, n * 100_000, n * 100_000, 1_000_000_000 + n * 100_000_000, run=run)


def test_a_take_runs_on_beat_numbers_and_a_lost_unprompted_beat_is_a_flagged_gap():
    # count-in 2 from beat 10: start on 12, end on 17 (5 beats); beat 15 (the take's 3rd:
    # a VCV's visemes are on its beats 1 and 2) lost on the line
    s = NumberedSession([10, 11, 12, 13, 14, 16, 17])
    run(s, "q\n", plan(1), vcv_beats=5)
    assert s.begun[0].start_ns == 1_000_000_000 + 12 * 100_000_000
    assert s.ended[0] == ("vcv-aBa-r01-a1", "complete", 1_000_000_000 + 17 * 100_000_000, "")
    b = s.numbers[0]
    assert (b.first_n, b.last_n, b.missing) == (12, 17, (15,))
    assert any("1 beat(s) missing" in line for line in s.said)


def test_a_lost_prompted_beat_makes_the_take_incomplete_and_the_item_is_recorded_again():
    s = NumberedSession([10, 11, 12, 14, 15, 16, 17])  # beat 13: the take's beat 1
    run(s, "\n", plan(1), vcv_beats=5)
    aborted, redone = s.ended[:2]
    assert aborted[1] == "aborted" and "13 (beat 1 of the take (prompted))" in aborted[3]
    assert aborted[2] == 1_000_000_000 + 17 * 100_000_000  # its window is still measured
    assert redone[1] == "complete" and len(s.begun) == 2


def test_required_beats_are_the_end_and_the_prompted_ones():
    vowel = {"a": True, "e": True}.get
    assert required_beats("vcv", ("a", "B", "a"), 4, vowel) == {1, 2, 4}
    assert required_beats("static", ("B",), 6, vowel) == {6}
    # a word of three syllables (three vowels) on beats 1-3 of an 8-beat take
    word = ("D", "a", "B", "e", "N", "a", "D")
    assert required_beats("word", word, 8, lambda v: bool(vowel(v))) == {1, 2, 3, 8}


def test_lost_lines_can_not_make_a_take_long_and_a_lost_end_beat_redoes_it():
    # the old loop counted arrivals: with 13 and 14 lost it would have ended on beat 17
    s = NumberedSession([10, 11, 12, 15, 16, 17, 18, 19, 20, 21, 22])
    run(s, "\n\n", plan(2), vcv_beats=5)
    first, second = s.ended[:2]
    # beats 13 and 14 lost: the take's beats 1 and 2, prompted, so it is redone; but it ended
    # on beat 17 (12 + 5), not 5 arrivals later (beat 19)
    assert first[1] == "aborted" and first[2] == 1_000_000_000 + 17 * 100_000_000
    assert s.numbers[0].missing == (13, 14)
    assert second[1] == "complete"  # the item again, from 18: in order
    s = NumberedSession([10, 11, 12, 13, 14, 16, 17, 18, 19, 20, 21])
    run(s, "\n", plan(1))
    aborted, redone = s.ended[:2]
    assert aborted[1] == "aborted" and "15 (the last) lost on the serial line" in aborted[3]
    assert aborted[2] == 1_000_000_000 + 15 * 100_000_000  # interpolated to beat 15's time
    assert s.numbers[0].missing == (15,)
    assert redone[1] == "complete" and len(s.begun) == 2  # the item recorded again


def test_a_lost_start_beat_starts_the_take_on_the_next_one_and_a_new_start_aborts():
    s = NumberedSession([10, 11, 13, 14, 15, 16])
    run(s, "q\n", plan(1))
    assert s.begun[0].start_ns == 1_000_000_000 + 13 * 100_000_000  # count-in one beat longer
    assert s.numbers[0].missing == ()
    # the device numbered from 0 again mid-take (a repeated START): the take is aborted
    s = NumberedSession([10, 11, 12, 13, 0], runs=[1, 1, 1, 1, 2])
    run(s, "q\n", plan(1))
    assert s.ended[0][1] == "aborted" and "restarted its beat numbers" in s.ended[0][3]
