"""Session-file figures: raw 2D and image write rates, the cost of the writer's checksums
(with and without, interleaved in one run), take-metadata cost, analysis-file write and
update cost (one printed line per figure; medians of 3 runs where cheap, 5 for the checksum
ratio).

    .venv/bin/python benchmarks/session_files.py
"""

from __future__ import annotations

import contextlib
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from visemecap.rig.session_file import RawSession, RawSessionWriter, SessionMetadata, TakeStart  # noqa: E402
from visemecap.toolkit.analysis_file import (  # noqa: E402
    AnalysisFile,
    AnalysisMetadata,
    Labels,
    TakeCurves,
    TruthCurves,
)

META = SessionMetadata("bench", "female", 100.0, "", "bench", simulated=False)
AMETA = AnalysisMetadata("bench.h5", "bench", "female", 100.0, True, "default", "bench")
PERIOD_NS = 3_333_333


def raw_2d(folder: Path, n_frames: int = 30000, batch: int = 10, n_markers: int = 30) -> float:
    """2D frames/s (both cameras counted) appended in rig-sized batches, with the writer's
    own flushes (each take end and each second) and a take every 300 frames."""
    path = folder / f"raw2d-{time.monotonic_ns()}.h5"
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 512, (batch, n_markers, 2)).astype(np.float32)
    z32, zf = np.zeros(batch, np.uint32), np.zeros(batch, np.float32)
    t0 = time.perf_counter()
    with RawSessionWriter.create(path, META, fsync=False) as w:
        for cam in ("cam0", "cam1"):
            w.add_camera(cam, "sim:x", 512, 384, 300.0, [f"m{i}" for i in range(n_markers)], False)
        for i in range(0, n_frames, batch):
            if i % 300 == 0:
                if w.open_take:
                    w.end_take(w.open_take, "complete", i * PERIOD_NS)
                w.begin_take(
                    TakeStart(f"T{i}", "taNat", "aNa", 1, 100.0, "vcv", ("a",), i * PERIOD_NS)
                )
            idx = np.arange(i, i + batch)
            for cam in ("cam0", "cam1"):
                w.append_frames(cam, idx, idx * PERIOD_NS, idx, z32, xy, zf)
    rate = 2 * n_frames / (time.perf_counter() - t0)
    path.unlink()
    return rate


def raw_images(folder: Path, n_frames: int = 1500, batch: int = 10) -> float:
    """512x384 uint8 frames/s stored with 2D data (one camera), uncompressed."""
    path = folder / f"rawimg-{time.monotonic_ns()}.h5"
    img = np.random.default_rng(0).integers(0, 255, (batch, 384, 512), dtype=np.uint8)
    t0 = time.perf_counter()
    with RawSessionWriter.create(path, META, fsync=False) as w:
        w.add_camera("cam0", "sim:x", 512, 384, 300.0, ["m0"], True)
        for i in range(0, n_frames, batch):
            idx = np.arange(i, i + batch)
            w.append_frames(
                "cam0",
                idx,
                idx * PERIOD_NS,
                idx,
                np.zeros(batch, np.uint32),
                np.zeros((batch, 1, 2), np.float32),
                np.zeros(batch, np.float32),
                img,
            )
    rate = n_frames / (time.perf_counter() - t0)
    path.unlink()
    return rate


@contextlib.contextmanager
def without_checksums():
    """The writer with its CRC-32 of every written column replaced by a no-op (the digest
    rows are still written, with meaningless values): the baseline of the checksums' cost."""
    from visemecap.rig.session_file import tables

    real = tables.column_crc
    tables.column_crc = lambda data, text, crc=0: 0
    try:
        yield
    finally:
        tables.column_crc = real


def checksum_cost(folder: Path, runs: int = 5) -> dict:
    """Median frames/s of raw_images and raw_2d with and without checksums, runs interleaved
    (with, without, with, ...) so both see the same load, and their ratio."""
    out = {}
    for name, fn in (("images", raw_images), ("2d", raw_2d)):
        with_, without = [], []
        for _ in range(runs):
            with_.append(fn(folder))
            with without_checksums():
                without.append(fn(folder))
        a, b = statistics.median(with_), statistics.median(without)
        out[name] = (a, b, a / b)
    return out


def h5py_images_baseline(folder: Path, n_frames: int = 1500, batch: int = 50) -> float:
    """The reference: plain h5py, 50-frame resize + write (+ flush), the same frames."""
    import h5py

    path = folder / f"base-{time.monotonic_ns()}.h5"
    img = np.random.default_rng(0).integers(0, 255, (batch, 384, 512), dtype=np.uint8)
    t0 = time.perf_counter()
    with h5py.File(path, "w") as f:
        ds = f.create_dataset(
            "img", (0, 384, 512), maxshape=(None, 384, 512), dtype=np.uint8, chunks=(1, 384, 512)
        )
        for i in range(0, n_frames, batch):
            ds.resize(i + batch, axis=0)
            ds[i : i + batch] = img
            f.flush()
    rate = n_frames / (time.perf_counter() - t0)
    path.unlink()
    return rate


def raw_takes(folder: Path, n_takes: int = 1504, fsync: bool = False) -> tuple[float, float]:
    """Seconds to write n takes (begin, 2 beats, end: 2-3 flushes each), and to open the file."""
    path = folder / f"rawtakes-{time.monotonic_ns()}.h5"
    t0 = time.perf_counter()
    with RawSessionWriter.create(path, META, fsync=fsync) as w:
        for k in range(n_takes):
            w.begin_take(
                TakeStart(
                    f"T{k:04d}",
                    "taNat",
                    "aNa",
                    k % 10,
                    100.0,
                    "vcv",
                    ("D", "a", "N", "a", "D"),
                    k * 10**9,
                )
            )
            w.append_beats(
                [2 * k, 2 * k + 1], [k, k + 1], [k, k + 1], [k * 10**9, k * 10**9 + 6 * 10**8]
            )
            w.end_take(f"T{k:04d}", "complete", k * 10**9 + 9 * 10**8)
    t1 = time.perf_counter()
    with RawSession.open(path) as s:
        assert len(s.takes) == n_takes
    t2 = time.perf_counter()
    path.unlink()
    return t1 - t0, t2 - t1


def corpus_curves(n_takes: int = 1440):
    rng = np.random.default_rng(0)
    out = []
    for k in range(n_takes):
        n = 600 + (k * 37) % 301  # 600-900 frames
        out.append(
            (
                f"T{k:04d}",
                np.arange(n) / 300.0,
                rng.normal(size=(n, 7)),
                rng.normal(size=(n, 7)),
                rng.normal(size=(5, 7)),
            )
        )
    return out


def analysis_write(path: Path, data) -> float:
    """Seconds to write the corpus: curves, truth curves and truth labels per take."""
    t0 = time.perf_counter()
    with AnalysisFile.create(path, AMETA, overwrite=True) as a:
        for tid, t, pcs, truth, targets in data:
            a.write_take(TakeCurves(tid, "aNa", "vcv", 1, 100.0, ("D", "a", "N", "a", "D"), t, pcs))
            a.write_truth(tid, TruthCurves(t, truth, targets))
            a.write_labels(
                tid, Labels(list("DaNaD"), np.linspace(0.1, 1.5, 5), "truth", np.ones(5))
            )
    return time.perf_counter() - t0


def analysis_update(path: Path) -> float:
    """Seconds for a stage that changes one take's labels (the commit rewrites the file)."""
    t0 = time.perf_counter()
    with AnalysisFile.open(path, "r+", stage="label") as a:
        a.write_labels("T0001", Labels(["a"], np.zeros(1), "auto", np.ones(1)))
    return time.perf_counter() - t0


def analysis_label_all(path: Path) -> float:
    """Seconds for a stage that writes auto labels for every take."""
    t0 = time.perf_counter()
    with AnalysisFile.open(path, "r+", stage="label") as a:
        for tid in a.takes():
            a.write_labels(
                tid, Labels(list("DaNaD"), np.linspace(0.1, 1.5, 5), "auto", np.full(5, 0.9))
            )
    return time.perf_counter() - t0


def file_copy(path: Path) -> float:
    t0 = time.perf_counter()
    shutil.copyfile(path, path.with_suffix(".copy"))
    with open(path.with_suffix(".copy"), "rb+") as fh:
        os.fsync(fh.fileno())
    dt = time.perf_counter() - t0
    path.with_suffix(".copy").unlink()
    return dt


def main() -> None:
    with tempfile.TemporaryDirectory(
        prefix="visemecap-bench-", dir=os.environ.get("BENCH_DIR")
    ) as d:
        folder = Path(d)
        med = statistics.median
        # the figures scale with the machine's load: read them beside it
        print(
            "load average (1, 5, 15 min) at start: "
            + ", ".join(f"{x:.2f}" for x in os.getloadavg())
        )
        print(
            f"raw 2D write (2 cams x 30 markers, 10-frame appends): "
            f"{med(raw_2d(folder) for _ in range(3)):,.0f} frames/s (goal >= 5,000; rig needs ~600)"
        )
        print(
            f"raw image write (512x384 uint8, uncompressed): "
            f"{med(raw_images(folder) for _ in range(3)):,.0f} frames/s (rig stores up to 600/s); "
            f"plain h5py 50-frame batches in the same run: "
            f"{med(h5py_images_baseline(folder) for _ in range(3)):,.0f} frames/s"
        )
        cost = checksum_cost(folder)
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
        for name, what in (("images", "raw image write"), ("2d", "raw 2D write")):
            a, b, ratio = cost[name]
            print(
                f"{what} with checksums (CRC-32 of every written column): {a:,.0f} frames/s; "
                f"without (no-op CRC), interleaved: {b:,.0f} frames/s; ratio {ratio:.2f}, "
                f"{1e6 / a - 1e6 / b:+.1f} us per frame (median of 5 each; load average {load})"
            )
        w, r = zip(*(raw_takes(folder) for _ in range(3)))
        print(
            f"raw 1504 takes + beats written (flush per take start/end, no fsync): "
            f"{med(w):.2f} s; opened and read back: {med(r):.3f} s"
        )
        w_fs, _ = raw_takes(folder, fsync=True)
        print(
            f"raw 1504 takes with fsync at each take end (recorded-session default): {w_fs:.2f} s"
        )
        data = corpus_curves()
        path = folder / "analysis.h5"
        times = [analysis_write(path, data) for _ in range(3)]
        size_mb = path.stat().st_size / 1e6
        print(
            f"analysis write 1440 takes x 600-900 frames x 7 PCs + truth + truth labels: "
            f"{med(times):.2f} s (goal well under 5 s), file {size_mb:.0f} MB"
        )
        t0 = time.perf_counter()
        with AnalysisFile.open(path) as a:
            n = sum(len(c.times_s) for c in a.iter_takes())
        print(
            f"analysis read all curves (iter_takes, {n:,} frames): {time.perf_counter() - t0:.2f} s"
        )
        print(
            f"analysis update of one take's labels on the {size_mb:.0f} MB file (new file + "
            f"fsync + rename): {med(analysis_update(path) for _ in range(3)):.2f} s"
        )
        print(
            f"analysis label stage writing auto labels for all 1440 takes: "
            f"{med(analysis_label_all(path) for _ in range(3)):.2f} s"
        )
        print(
            f"plain copy + fsync of the same {size_mb:.0f} MB file, for comparison: "
            f"{med(file_copy(path) for _ in range(3)):.2f} s"
        )
        print(
            "load average (1, 5, 15 min) at end: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
        )


if __name__ == "__main__":
    main()
