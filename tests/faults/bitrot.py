"""Damaging the stored bytes of a recorded session (in a copy), and an independent check of the
rig's checksums: shared by tests/faults/test_bitrot.py and benchmarks/faults.py."""

from __future__ import annotations

import shutil
import zlib
from pathlib import Path

import h5py
import numpy as np

from tests.faults.rig_runs import write_config

#: a session with raw images and video: every take's 2D rows, images and video file
VIDEO_LINE = 'video = "ffvhuff"'


def video_config(folder: Path) -> Path:
    """The faults config with every 2nd image stored and lossless video kept."""
    cfg = write_config(folder, None, 2)
    cfg.write_text(cfg.read_text().replace("store_every = 2", f"store_every = 2\n{VIDEO_LINE}"))
    return cfg


def copy_session(src: Path, folder: Path) -> Path:
    """A copy of a session file and its video folder in ``folder`` (damage goes there)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / src.name
    shutil.copyfile(src, out)
    video = src.with_name(src.name + ".video")
    if video.is_dir():
        shutil.copytree(video, folder / video.name)
    return out


def row_byte_offset(path: Path, dataset: str, row: int) -> int:
    """Absolute file offset of the middle byte of row ``row`` of a chunked, unfiltered
    dataset, found from the chunk's address (h5py's low-level chunk info)."""
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        assert ds.compression is None and not ds.fletcher32
        chunk_rows = ds.chunks[0]
        first = (row // chunk_rows) * chunk_rows
        info = ds.id.get_chunk_info_by_coord((first,) + (0,) * (ds.ndim - 1))
        row_bytes = ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64))
        return int(info.byte_offset) + (row - first) * row_bytes + row_bytes // 2


def flip_byte(path: Path, offset: int) -> None:
    """Invert every bit of one byte of a file (a COPY: never a recording)."""
    with open(path, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 0xFF]))


def take_rows(path: Path, table: str, take_id: str) -> np.ndarray:
    """Rows of a time-keyed table (``/cameras/left/frames``, ``.../images``) inside a take's
    window and segment, read with h5py here (not through the rig's reader)."""
    with h5py.File(path, "r") as f:
        started = f["takes/started"][:]
        ended = f["takes/ended"][:]
        i = [k for k, t in enumerate(started["take_id"]) if t.decode() == take_id][0]
        j = [k for k, t in enumerate(ended["take_id"]) if t.decode() == take_id][0]
        start, end, seg = started["start_ns"][i], ended["end_ns"][j], started["segment"][i]
        host, segment = f[f"{table}/host_ns"][:], f[f"{table}/segment"][:]
    return np.flatnonzero((segment == seg) & (host >= start) & (host <= end))


def take_video_file(path: Path, take_id: str, camera: str = "left") -> Path:
    """The video file holding the frames of a take (read with h5py here)."""
    rows = take_rows(path, f"cameras/{camera}/frames", take_id)
    with h5py.File(path, "r") as f:
        frames = f[f"cameras/{camera}/video_frames"]
        host = frames["host_ns"][:]
        number = frames["file_number"][:]
        lo, hi = f[f"cameras/{camera}/frames/host_ns"][rows[[0, -1]]]
        numbers = set(np.unique(number[(host >= lo) & (host <= hi)]).tolist())
        files = f[f"cameras/{camera}/video_files"][:]
    assert len(numbers) == 1, numbers
    k = next(k for k, n in enumerate(files["file_number"]) if int(n) in numbers)
    return path.parent / files["path"][k].decode()


def _canonical_crc(data, text: bool) -> int:
    """CRC-32 of a column as docs/raw-session-format.md defines its bytes, computed here
    independently of the rig's code."""
    if text:
        blob = b"".join(len(v).to_bytes(4, "little") + v for v in data)
        return zlib.crc32(blob)
    return zlib.crc32(np.ascontiguousarray(data, data.dtype.newbyteorder("<")).tobytes())


def independent_digest(path: Path, dataset: str, start: int, stop: int, algorithm: str) -> str:
    """The digest of a /digests row recomputed from the file with h5py and zlib alone."""
    if algorithm == "crc32-file":
        return f"{zlib.crc32((path.parent / dataset).read_bytes()):08x}"
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        if algorithm == "crc32-attrs":
            return None  # attribute sets: JSON of the values, checked through the rig only
        if ds.shape == ():
            return f"{_canonical_crc([ds[()]], True):08x}"
        data = ds[start:stop]
        if ds.dtype.names is None:
            text = h5py.check_string_dtype(ds.dtype) is not None
            return f"{_canonical_crc(data, text):08x}"
        crcs = [
            _canonical_crc(data[n], h5py.check_string_dtype(ds.dtype.fields[n][0]) is not None)
            for n in ds.dtype.names
        ]
        return f"{zlib.crc32(b''.join(c.to_bytes(4, 'little') for c in crcs)):08x}"


def digest_rows(path: Path) -> list[tuple]:
    """(dataset, take_id, start, stop, algorithm, digest) of every /digests row (h5py)."""
    with h5py.File(path, "r") as f:
        d = f["digests"][:]
    return [
        (
            r["dataset"].decode(),
            r["take_id"].decode(),
            int(r["start_row"]),
            int(r["stop_row"]),
            r["algorithm"].decode(),
            r["digest"].decode(),
        )
        for r in d
    ]


def _beat_field_offset(path: Path, row: int) -> int:
    """Offset of the ``device_us_unwrapped`` field of row ``row`` of ``/beats`` (a record
    table: the chunk's address plus the row's and the field's offsets)."""
    with h5py.File(path, "r") as f:
        ds = f["beats"]
        chunk_rows = ds.chunks[0]
        first = (row // chunk_rows) * chunk_rows
        info = ds.id.get_chunk_info_by_coord((first,))
        at = ds.dtype.fields["device_us_unwrapped"][1]
        return int(info.byte_offset) + (row - first) * ds.dtype.itemsize + at


def damage(path: Path, what: str, take_id: str) -> str:
    """Flip one byte of take ``take_id``'s ``what`` ("2d": a 2D row, "images": a stored
    image, "beats": a beat, "video": its video file) in the copy ``path``; the dataset (or
    the video file's path relative to the session's folder) damaged."""
    if what == "video":
        video = take_video_file(path, take_id)
        flip_byte(video, video.stat().st_size // 2)
        return str(video.relative_to(path.parent))
    if what == "beats":
        with h5py.File(path, "r") as f:
            started, ended, beats = f["takes/started"][:], f["takes/ended"][:], f["beats"][:]
        start = started["start_ns"][[t.decode() == take_id for t in started["take_id"]]][0]
        end = ended["end_ns"][[t.decode() == take_id for t in ended["take_id"]]][0]
        inside = np.flatnonzero((beats["host_ns"] >= start) & (beats["host_ns"] <= end))
        flip_byte(path, _beat_field_offset(path, int(inside[1])))
        return "/beats"
    table = "cameras/left/frames" if what == "2d" else "cameras/left/images"
    dataset = f"/{table}/{'markers2d' if what == '2d' else 'image'}"
    mine = take_rows(path, table, take_id)
    flip_byte(path, row_byte_offset(path, dataset, int(mine[len(mine) // 2])))
    return dataset
