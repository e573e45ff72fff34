"""The rig's audio path: source blocks to the session writer, and the click check.

The source's callback thread only puts blocks on a bounded queue (never waits: a full queue
drops the block and counts it). The recorder's thread hands each block to the writer through
``put`` (the daemon's non-blocking queue op), keeps the last ``keep_s`` seconds in memory for
the click check, and keeps every block stamp of the stream for the sample clock.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from .clicks import ClickCheck, find_clicks
from .sample_clock import SampleClock, fit_sample_clock
from .source import AudioBlock

log = logging.getLogger("visemecap.rig.audio")


class AudioRecorder:
    """Runs one audio source for the session (see the module docstring).

    ``put(stream_sample, host_ns, pcm, flags) -> bool``: hand a block to the writer, False if
    it had to be dropped.
    """

    def __init__(self, source, put: Callable[..., bool], keep_s: float = 120.0):
        self.source = source
        self.samplerate = int(source.samplerate)
        self.put = put
        self.blocks: queue.Queue[AudioBlock] = queue.Queue(maxsize=1000)
        self.recent: deque[AudioBlock] = deque()
        self._keep = int(keep_s * self.samplerate)
        self._recent_samples = 0
        self._lock = threading.Lock()
        self.dropped_blocks = 0  # lost between the source and the writer
        self.overflows = 0  # the source said it lost samples
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="audio", daemon=True)

    def start(self) -> None:
        self._thread.start()
        self.source.start(self._on_block)

    def _on_block(self, block: AudioBlock) -> None:  # the source's thread: never waits
        try:
            self.blocks.put_nowait(block)
        except queue.Full:
            self.dropped_blocks += 1

    def _run(self) -> None:
        while not (self._stop.is_set() and self.blocks.empty()):
            try:
                b = self.blocks.get(timeout=0.1)
            except queue.Empty:
                continue
            self.overflows += bool(b.flags)
            if not self.put(b.stream_sample, b.host_ns, b.pcm, b.flags):
                self.dropped_blocks += 1
            with self._lock:
                self.recent.append(b)
                self._recent_samples += len(b.pcm)
                while self._recent_samples - len(self.recent[0].pcm) > self._keep:
                    self._recent_samples -= len(self.recent.popleft().pcm)

    def stop(self) -> None:
        """Stop the source, then hand the writer what is still queued."""
        try:
            self.source.stop()
        finally:
            self._stop.set()
            self._thread.join(timeout=10)

    def clock(self) -> SampleClock | None:
        """The sample clock fitted to the stamps of the sound kept in memory (the last
        ``keep_s``; the session file keeps every stamp for the offline fit)."""
        with self._lock:
            st = np.array([(b.stream_sample, b.host_ns) for b in self.recent], np.int64)
        st = st.reshape(-1, 2)
        return fit_sample_clock(st[:, 0], st[:, 1], self.samplerate)

    def wait_until(self, host_ns: int, timeout_s: float) -> bool:
        """Wait until the samples up to ``host_ns`` have arrived (a block arrives a buffer's
        length after its last sample)."""
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            clock = self.clock()
            with self._lock:
                last = self.recent[-1] if self.recent else None
            if clock is not None and last is not None:
                if clock.host_ns(last.stream_sample + len(last.pcm)) >= host_ns:
                    return True
            time.sleep(0.01)
        return False

    def check_clicks(self, beats_ns: np.ndarray, window_ms: float) -> ClickCheck | None:
        """Find the metronome's click at each beat (host ns) in the recent sound; None when
        there is no sound yet. Only the samples around the beats are filtered (a take's
        check must not hold up the next take's prompt)."""
        clock = self.clock()
        with self._lock:
            blocks = list(self.recent)
        if clock is None or not blocks or not len(beats_ns):
            return None
        # the beats' span, with each search window and the background before it
        pad = int(round(4 * window_ms * 1e-3 * self.samplerate))
        span = clock.stream_sample(np.array([np.min(beats_ns), np.max(beats_ns)]))
        lo, hi = int(span[0]) - pad, int(span[1]) + pad
        blocks = [b for b in blocks if b.stream_sample < hi and b.stream_sample + len(b.pcm) > lo]
        if not blocks:
            return find_clicks(np.zeros(0), self.samplerate, lo, clock, beats_ns, window_ms)
        first = blocks[0].stream_sample
        n = blocks[-1].stream_sample + len(blocks[-1].pcm) - first
        pcm = np.zeros(n, np.float64)  # samples lost on the way stay silent
        for b in blocks:
            i = b.stream_sample - first
            pcm[i : i + len(b.pcm)] = b.pcm.mean(axis=1)
        return find_clicks(pcm, self.samplerate, first, clock, beats_ns, window_ms)
