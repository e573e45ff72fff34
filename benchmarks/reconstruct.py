"""Reconstruction on a simulated tracked session: triangulation error against the simulator's
3D truth (goal: median < 0.2 mm), PC curve error against its PC truth, and triangulation
throughput with undistortion (goal: >= 2 M points/s) against the bare ``cv2.triangulatePoints``
on already undistorted points, interleaved in the same run. One line per figure; throughput is
the median of runs, with the load average beside it."""

from __future__ import annotations

import sys
from pathlib import Path

# Run from anywhere; the repo root first, so benchmarks/calibration.py cannot shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from visemecap.calibration.model import save_camera_model  # noqa: E402
from visemecap.rig.session_file import RawSession  # noqa: E402
from visemecap.simulators.tracked_session import interp_markers, write_tracked_session  # noqa: E402
from visemecap.simulators.virtual_camera import default_sim_rig  # noqa: E402
from visemecap.toolkit.analysis_file import AnalysisFile  # noqa: E402
from visemecap.toolkit.cli import main as toolkit  # noqa: E402
from visemecap.toolkit.reconstruction.temporal import resample_tracks  # noqa: E402
from visemecap.toolkit.reconstruction.triangulation import triangulate_pair  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--noise-px",
        type=float,
        default=0.1,
        help="2D detection noise, px (the tracker's measured RMSE is below 0.1)",
    )
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    rig = default_sim_rig()

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tracked = write_tracked_session(
            tmp / "s.h5",
            rig,
            "female",
            100,
            reps=2,
            items="aNa,oBe,iFa,eCHo,aLi",
            noise_px=args.noise_px,
        )
        calib = save_camera_model(rig, tmp / "c.toml")
        t0 = time.perf_counter()
        assert (
            toolkit(
                [
                    "reconstruct",
                    str(tracked.path),
                    "--calibration",
                    str(calib),
                    "--out",
                    str(tmp / "a.h5"),
                ]
            )
            == 0
        )
        wall = time.perf_counter() - t0
        errs3d, pc_err = [], []
        by_id = {t.take_id: t for t in tracked.session.takes}
        with AnalysisFile.open(tmp / "a.h5") as a, RawSession.open(tracked.path) as raw:
            for take_id in a.takes():
                c = a.read_take(take_id)
                utt = by_id[take_id].utterance
                truth = np.stack(
                    [np.interp(c.times_s, utt.times_s, utt.pcs[:, j]) for j in range(7)], 1
                )
                ok = np.isfinite(c.pcs).all(1)
                pc_err.append(c.pcs[ok] - truth[ok])
                # 3D: triangulate the raw 2D at camera 0's instants against the world truth
                f0 = raw.take_frames(take_id, rig[0].name)
                f1 = raw.take_frames(take_id, rig[1].name)
                lat0 = raw.cameras[rig[0].name].latency_ns
                lat1 = raw.cameras[rig[1].name].latency_ns
                t0n = f0.host_ns - int(lat0)
                px1 = resample_tracks(
                    f1.host_ns - int(lat1), f1.markers2d.astype(float), t0n, 1.5 / 300
                )
                tri = triangulate_pair(rig, f0.markers2d.astype(float), px1)
                ts = (t0n - raw.take(take_id).start_ns) * 1e-9
                tw, world = tracked.truth_world[take_id]
                wt = interp_markers(tw, world, ts)
                errs3d.append(np.linalg.norm(tri.points - wt, axis=2).ravel())
    e3 = np.concatenate(errs3d)
    e3 = e3[np.isfinite(e3)]
    pe = np.concatenate(pc_err)
    rms_pc = np.sqrt(np.mean(pe**2, axis=0))
    print(
        f"reconstruct: triangulation error vs 3D truth: median {np.median(e3):.3f} mm, "
        f"p95 {np.percentile(e3, 95):.3f} mm (goal median < 0.2 mm; {args.noise_px} px 2D noise)"
    )
    print(
        "reconstruct: PC curve RMS error vs PC truth (mm): "
        + " ".join(f"pc{j + 1}={v:.3f}" for j, v in enumerate(rms_pc))
    )
    print(f"reconstruct: whole session ({len(by_id)} takes) reconstructed in {wall:.2f} s")

    rng = np.random.default_rng(0)
    pts = rng.uniform([-60, -90, -40], [60, 0, 40], (1_000_000, 3))
    px0, px1 = rig[0].project(pts), rig[1].project(pts)
    n0 = rig[0].undistort_points(px0).T.copy()
    n1 = rig[1].undistort_points(px1).T.copy()
    rates, base = [], []
    for _ in range(args.runs):
        t = time.perf_counter()
        triangulate_pair(rig, px0, px1)
        rates.append(len(pts) / (time.perf_counter() - t))
        t = time.perf_counter()  # baseline in the same run: OpenCV's bare linear triangulation
        cv2.triangulatePoints(rig[0].extrinsic[:3], rig[1].extrinsic[:3], n0, n1)
        base.append(len(pts) / (time.perf_counter() - t))
    r, b = statistics.median(rates), statistics.median(base)
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    print(
        f"reconstruct: triangulation throughput {r / 1e6:.2f} M points/s (median of {args.runs}; "
        f"with undistortion and reprojection errors; goal >= 2 M/s; load average {load})"
    )
    print(
        f"reconstruct: bare cv2.triangulatePoints in the same run {b / 1e6:.2f} M points/s "
        f"(ours = {r / b:.2f} x the bare call)"
    )


if __name__ == "__main__":
    main()
