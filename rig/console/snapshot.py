"""The console's state: one JSON-able dict built from the :class:`~.feed.ConsoleFeed` and the
daemon's status board, shared by every connected page (built once per update, not per page).

Frames travel as binary WebSocket messages (:func:`frame_message`), each with its own markers,
so a page never draws one frame's markers on another frame. The frames of one update and the
state that goes with them travel in one message (:func:`update_message`), so a page paints once
for all of them.
"""

from __future__ import annotations

import json
import math
import struct
import time

import cv2
import numpy as np

from visemecap.rig.console.feed import CameraFeed, ConsoleFeed, FramePreview

LED_MIN_CONTRAST = 8.0  # grey levels between the LED's dark and lit brightness to call it


def _num(x, digits: int = 3):
    """A float for JSON (None for NaN/inf/None)."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def led_lit(cam: CameraFeed, p: FramePreview) -> bool | None:
    """Whether the LED flashed since the previous preview (None: not tracked or no contrast
    seen yet)."""
    if not math.isfinite(p.led_peak) or cam.led_high - cam.led_low < LED_MIN_CONTRAST:
        return None
    return bool(p.led_peak > 0.5 * (cam.led_low + cam.led_high))


def cue_dict(feed: ConsoleFeed, now_ns: int) -> dict | None:
    c = feed.cue
    if c is None:
        return None
    out = {
        "phase": c.phase,
        "prompt": c.prompt,
        "number": c.number,
        "total": c.total,
        "take_id": c.take_id,
        "kind": c.kind,
        "item": c.item,
        "repetition": c.repetition,
        "supersedes": c.supersedes,
        "count": c.count,
        "beats": c.beats,
        "reason": c.reason,
        "elapsed_s": None,
        "remaining_s": None,
    }
    tempo = feed.tempo_spm
    if c.phase == "recording" and c.start_ns:
        elapsed = max(0.0, (now_ns - c.start_ns) / 1e9)
        out["elapsed_s"] = round(elapsed, 2)
        if tempo:
            out["remaining_s"] = round(max(0.0, c.beats * 60.0 / tempo - elapsed), 2)
    return out


def build_snapshot(feed: ConsoleFeed, free_mb: float | None = None) -> dict:
    """The state every page shows (see docs/console.md). ``free_mb``: free disk, measured by
    the caller at its own (slow) pace."""
    now = time.monotonic_ns()
    b = feed.board
    cams = []
    for cam in list(feed.cameras.values()):
        p = cam.latest
        st = b.cameras.get(cam.name) if b is not None else None
        entry = {
            "name": cam.name,
            "width": cam.width // cam.step,
            "height": cam.height // cam.step,
            "markers_total": len(cam.marker_names),
            "frame_index": None if p is None else p.index,
            "missing": [],
            "led": None,
            "led_lit": None,
            "fps": None,
            "frames": None,
            "drops": None,
            "problem": "",
        }
        if p is not None:
            lost = ~np.isfinite(p.markers[:, 0])
            entry["missing"] = [n for n, m in zip(cam.marker_names, lost) if m]
            entry["led"] = _num(p.led, 1)
            entry["led_lit"] = led_lit(cam, p)
        if st is not None:
            entry.update(
                fps=_num(st.fps(now), 1), frames=st.frames, drops=st.drops, problem=st.problem
            )
        cams.append(entry)
    state = {
        "now_s": round((now - feed.started_ns) / 1e9, 2),
        "beats": feed.beats,
        "beat_age_s": _num((now - feed.last_beat_ns) / 1e9, 3) if feed.last_beat_ns else None,
        "cue": cue_dict(feed, now),
        "outcome": feed.outcome,
        "layout": feed.layout,
        "cameras": cams,
        "free_mb": _num(free_mb, 0),
    }
    if b is not None:
        state.update(
            state=b.state,
            current=b.current,
            plan_done=b.plan_done,
            plan_total=b.plan_total,
            queue_fill=_num(b.queue_fill, 3),
            metronome={
                "connected": b.metronome_connected,
                "locked": b.metronome_locked,
                "offset_ms": _num(b.clock_offset_ms, 3),
                "drift_ppm": _num(b.drift_ppm, 1),
                "band_us": _num(b.clock_spread_us, 0),
                "bad_lines": b.bad_lines,
            },
        )
    return state


def frame_message(cam: CameraFeed, p: FramePreview, quality: int = 80) -> bytes:
    """One binary WebSocket message: a 4-byte big-endian header length, the header (JSON:
    camera, frame index, markers with their names in preview pixels, LED) and the JPEG."""
    ok, jpeg = cv2.imencode(".jpg", p.image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"camera {cam.name}: JPEG encoding of a preview failed")
    markers = [
        [name, round(float(x), 1), round(float(y), 1)]
        for name, (x, y) in zip(cam.marker_names, p.markers)
        if math.isfinite(x) and math.isfinite(y)
    ]
    header = json.dumps(
        {
            "camera": cam.name,
            "index": p.index,
            "markers": markers,
            "led": _num(p.led, 1),
            "led_lit": led_lit(cam, p),
        }
    ).encode()
    return struct.pack(">I", len(header)) + header + jpeg.tobytes()


def update_message(state: str | None, frames: list[bytes]) -> bytes:
    """One binary WebSocket message for one update of a page: parts, each a 4-byte big-endian
    length and its bytes. The first part is the state JSON (empty when the state did not
    change), each further part one camera's :func:`frame_message`."""
    parts = [b"" if state is None else state.encode(), *frames]
    return b"".join(struct.pack(">I", len(p)) + p for p in parts)


def read_update(data: bytes) -> tuple[dict | None, list[bytes]]:
    """The state (None when absent) and the frame messages of an :func:`update_message`."""
    parts, at = [], 0
    while at < len(data):
        (n,) = struct.unpack_from(">I", data, at)
        parts.append(bytes(data[at + 4 : at + 4 + n]))
        at += 4 + n
    return (json.loads(parts[0]) if parts and parts[0] else None), parts[1:]
