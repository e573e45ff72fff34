"""The tables of a raw session file on disk: each one's columns as ``name -> (dtype, shape
of one row)``, shared by the writer and the reader (``docs/raw-session-format.md`` documents
each column's meaning and unit)."""

from __future__ import annotations

import numpy as np

from .tables import STR


def frame_columns(n_markers: int) -> dict:
    cols = {
        "index": (np.int64, ()),
        "host_ns": (np.int64, ()),
        "sequence": (np.int64, ()),
        "flags": (np.uint32, ()),
        "markers2d": (np.float32, (n_markers, 2)),
        "led": (np.float32, ()),
        "segment": (np.uint16, ()),
    }
    if n_markers == 0:
        # A camera that does not track (track = false) has no 2D column: HDF5 cannot chunk a
        # zero-length dimension. Readers give it an empty (n, 0, 2) array.
        del cols["markers2d"]
    return cols


def image_columns(height: int, width: int) -> dict:
    return {
        "index": (np.int64, ()),
        "host_ns": (np.int64, ()),
        "image": (np.uint8, (height, width)),
        "segment": (np.uint16, ()),
    }


DROP_COLUMNS = {
    "after_index": (np.int64, ()),
    "host_ns": (np.int64, ()),
    "count": (np.int64, ()),
    "reason": (STR, ()),
    "segment": (np.uint16, ()),
}
SYNC_CHECK_COLUMNS = {
    "host_ns": (np.int64, ()),
    "latency_ns": (np.float64, ()),
    "spread_ns": (np.float64, ()),
    "segment": (np.uint16, ()),
}
#: a camera's video files (docs/raw-session-format.md): one row when a file is started
VIDEO_FILE_COLUMNS = {
    "path": (STR, ()),
    "file_number": (np.int64, ()),
    "codec": (STR, ()),
    "tracker_restart": (np.uint8, ()),
    "opened_host_ns": (np.int64, ()),
    "segment": (np.uint16, ()),
}
#: which frame of which video file each frame handed to the encoder is
VIDEO_FRAME_COLUMNS = {
    "file_number": (np.int64, ()),
    "position": (np.int64, ()),
    "index": (np.int64, ()),
    "host_ns": (np.int64, ()),
    "segment": (np.uint16, ()),
}
#: the tracking settings a camera's 2D rows were made with, one row per writer segment
TRACKING_COLUMNS = {
    "host_ns": (np.int64, ()),
    "config_json": (STR, ()),
    "segment": (np.uint16, ()),
}
BEAT_COLUMNS = {
    "index": (np.int64, ()),
    "device_us": (np.uint32, ()),
    "device_us_unwrapped": (np.int64, ()),
    "host_ns": (np.int64, ()),
    "segment": (np.uint16, ()),
}
SYNC_COLUMNS = {
    "host_send_ns": (np.int64, ()),
    "host_recv_ns": (np.int64, ()),
    "device_us_unwrapped": (np.int64, ()),
    "segment": (np.uint16, ()),
}
EVENT_COLUMNS = {
    "host_ns": (np.int64, ()),
    "kind": (STR, ()),
    "message": (STR, ()),
    "segment": (np.uint16, ()),
}
TAKE_START_COLUMNS = {
    "take_id": (STR, ()),
    "order": (np.int64, ()),
    "segment": (np.uint16, ()),
    "prompt": (STR, ()),
    "item": (STR, ()),
    "repetition": (np.int64, ()),
    "speed_spm": (np.float64, ()),
    "kind": (STR, ()),
    "sequence": (STR, ()),
    "start_ns": (np.int64, ()),
    "supersedes": (STR, ()),
    "begun_utc": (STR, ()),
}
TAKE_END_COLUMNS = {
    "take_id": (STR, ()),
    "end_ns": (np.int64, ()),
    "status": (STR, ()),
    "reason": (STR, ()),
    "ended_utc": (STR, ()),
    "segment": (np.uint16, ()),
}
#: optional: the beat clock's worst-case error over each take (absent in older files)
TAKE_CLOCK_BOUND_COLUMNS = {
    "take_id": (STR, ()),
    "clock_bound_ns": (np.float64, ()),
    "segment": (np.uint16, ()),
}
#: optional: each take's beats by the device's numbers (absent in older files)
TAKE_BEAT_NUMBER_COLUMNS = {
    "take_id": (STR, ()),
    "first_n": (np.int64, ()),
    "last_n": (np.int64, ()),
    "missing": (np.int64, ()),
    "missing_n": (STR, ()),
    "rejected": (np.int64, ()),
    "segment": (np.uint16, ()),
}
#: optional: the rig config each writer segment ran with (absent in older files). The text
#: is the key the row validation looks at (first): segment 0 reads like a fill value, and
#: files whose rows start with ``segment`` lost segment 0's row at their first resume.
SEGMENT_CONFIG_COLUMNS = {
    "rig_config_toml": (STR, ()),
    "segment": (np.uint16, ()),
}
SEGMENT_COLUMNS = {
    "mode": (STR, ()),
    "segment": (np.uint16, ()),
    "opened_utc": (STR, ()),
    "opened_host_ns": (np.int64, ()),
    "boot_id": (STR, ()),
    "software_version": (STR, ()),
}


def audio_sample_columns(channels: int) -> dict:
    """``/audio/samples``: the microphone's samples, one row per sample (int16 full scale)."""
    return {"pcm": (np.int16, (channels,))}


#: ``/audio/blocks``: where each block of samples sits in the stream and when it was sampled
AUDIO_BLOCK_COLUMNS = {
    "row": (np.int64, ()),
    "n": (np.int64, ()),
    "stream_sample": (np.int64, ()),
    "host_ns": (np.int64, ()),
    "flags": (np.uint32, ()),
    "segment": (np.uint16, ()),
}
#: ``/audio/click_checks``: the metronome clicks found in a take's sound
CLICK_CHECK_COLUMNS = {
    "take_id": (STR, ()),
    "host_ns": (np.int64, ()),
    "n_beats": (np.int64, ()),
    "n_clicks": (np.int64, ()),
    "median_offset_ns": (np.float64, ()),
    "max_abs_offset_ns": (np.float64, ()),
    "segment": (np.uint16, ()),
}
#: optional: checksums of stored rows, attributes and video files (rig.session_file.digests;
#: absent in older files). ``dataset`` first: the key the row validation looks at.
DIGEST_COLUMNS = {
    "dataset": (STR, ()),
    "take_id": (STR, ()),
    "start_row": (np.int64, ()),
    "stop_row": (np.int64, ()),
    "algorithm": (STR, ()),
    "digest": (STR, ()),
    "segment": (np.uint16, ()),
}
