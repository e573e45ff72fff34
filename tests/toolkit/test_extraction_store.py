"""Beats for labelling come from each take's own writer segment of the raw session."""

import numpy as np

from visemecap.rig.session_file import RawSessionWriter, SessionMetadata, TakeStart
from visemecap.toolkit.analysis_file import AnalysisFile, AnalysisMetadata, TakeCurves
from visemecap.toolkit.extraction.store import label_inputs, read_beats

SEQ = ("D", "a", "N", "a", "D")
S = 1_000_000_000  # ns per second


def _take(tid, start_ns, supersedes=None):
    return TakeStart(tid, "taNat", "aNa", 1, 100.0, "vcv", SEQ, start_ns, supersedes)


def _curves(tid):
    times = np.arange(600) / 300  # 2 s at 300 fps
    return TakeCurves(tid, "aNa", "vcv", 1, 100.0, SEQ, times, np.zeros((600, 7)))


def test_a_session_resumed_after_a_reboot_gives_each_take_only_its_own_beats(tmp_path):
    """Segment 1 was recorded after a reboot: its host clock restarted, so its take and beats
    lie at the same host times as segment 0's. Beats pooled across segments by host time
    would give each take both segments' beats."""
    raw = tmp_path / "raw.h5"
    beats0 = np.arange(4) * S // 2 + S // 10  # 0.1, 0.6, 1.1, 1.6 s
    beats1 = np.arange(4) * S // 2 + S // 4  # 0.25, 0.75, 1.25, 1.75 s
    with RawSessionWriter.create(raw, SessionMetadata("s", "f", 100.0, "", "1", True)) as w:
        w.begin_take(_take("A", 0))
        w.append_beats(np.arange(4), beats0 // 1000, beats0 // 1000, beats0)
        w.end_take("A", "complete", 2 * S)
    with RawSessionWriter.resume(raw) as w:
        w.begin_take(_take("B", 0))
        w.append_beats(np.arange(4), beats1 // 1000, beats1 // 1000, beats1)
        w.end_take("B", "complete", 2 * S)
    ana = tmp_path / "a.h5"
    meta = AnalysisMetadata(str(raw), "s", "f", 100.0, True, "visemecap-default-1", "1")
    with AnalysisFile.create(ana, meta) as a:
        a.write_take(_curves("A"))
        a.write_take(_curves("B"))
    with AnalysisFile.open(ana) as a:
        inputs = {t.take_id: t for t in label_inputs(a, *read_beats(raw))}
    np.testing.assert_allclose(inputs["A"].beats_s, beats0 * 1e-9)
    np.testing.assert_allclose(inputs["B"].beats_s, beats1 * 1e-9)
