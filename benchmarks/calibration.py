"""Calibration accuracy against a simulated stereo rig with known truth.

Rig: two 512x384 cameras, baseline 120 mm, 4 deg toe-in, barrel distortion (simulators/boards.py).
For each shipped board type, 60 views at random poses (a quarter of them partial), then the full
solver with --refine (per-camera intrinsics, stereo with CALIB_FIX_INTRINSIC, bundle adjustment).

Two lines per board:
  corners+0.2px  exact corner projections plus N(0, 0.2 px) noise on each coordinate
  rendered       images rendered through the true lenses (3x3 supersampling, 0.7 px blur, 2 DN
                 noise), corners found by our detectors; "detector" is their RMS error vs truth
Each figure is the median over 3 seeds, with the worst seed in brackets.
Goals: focal within 0.5 %, baseline within 0.5 mm, relative rotation within 0.1 deg, RMS < 0.3 px.

First, real photographs (OpenCV's stereo sample pairs, Debian package opencv-doc), per camera:
our detector and solver against OpenCV's standard recipe (findChessboardCorners, cornerSubPix
11x11 half-window, calibrateCamera) in the same run, as ratios ours / recipe: RMS, focal
lengths, and detection time (median of 5 runs, load average beside it). Then the same for a
second camera and board type: ViSP's four photographs of its 6 x 6 dot grid (Debian package
visp-images-data) against OpenCV's findCirclesGrid + calibrateCamera.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402

from visemecap.calibration.boards import board_from_dict, load_board  # noqa: E402
from visemecap.calibration.detect import BoardDetector  # noqa: E402
from visemecap.calibration.model import rotation_angle_deg  # noqa: E402
from visemecap.calibration.recipe import (  # noqa: E402
    OPENCV_SAMPLES,
    VISP_CALIBRATION,
    circles_recipe,
    standard_recipe,
)
from visemecap.calibration.solve import (  # noqa: E402
    SolveOptions,
    calibrate_intrinsics,
    calibrate_rig,
)
from visemecap.simulators.boards import (
    BoardRenderer,
    corner_views,
    default_rig,
    random_poses,
    true_corners,
)  # noqa: E402

BOARDS = ("aprilgrid_6x5_30mm", "charuco_9x6_25mm", "chessboard_9x6_22mm")
N_VIEWS = 60
SEEDS = (0, 1, 2)
NOISE_PX = 0.2


def errors(est, truth) -> tuple[float, float, float]:
    """(worst focal error %, baseline error mm, relative rotation error deg)."""
    focal = max(
        abs(est[k].matrix[i, i] / truth[k].matrix[i, i] - 1) * 100
        for k in range(2)
        for i in range(2)
    )
    base = abs(est.baseline_mm() - truth.baseline_mm())
    Re, _ = est.relative_pose()
    Rt, _ = truth.relative_pose()
    return focal, base, rotation_angle_deg(Re @ Rt.T)


def detector_error(board, truth, poses, views) -> float:
    res = []
    for pose, pair in zip(poses, views):
        for cam, det in zip(truth.cameras, pair):
            ids, px = true_corners(board, cam, pose, margin_px=-50)
            lut = dict(zip(ids.tolist(), px))
            res += [
                det.image_points[j] - lut[i] for j, i in enumerate(det.ids.tolist()) if i in lut
            ]
    r = np.asarray(res)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def line(name: str, rows: list[tuple], extra: str = "") -> str:
    a = np.asarray(rows, dtype=float)
    med, worst = np.median(a, axis=0), a.max(axis=0)
    return (
        f"{name:<34} focal error {med[0]:.3f} % [{worst[0]:.3f}]  baseline error {med[1]:.3f} mm "
        f"[{worst[1]:.3f}]  relative rotation error {med[2]:.3f} deg [{worst[2]:.3f}]  "
        f"RMS reprojection {med[3]:.3f} px [{worst[3]:.3f}]  "
        f"views used {med[4]:.0f}/{N_VIEWS}{extra}"
    )


def chessboard_recipe(g: np.ndarray) -> None:
    """The standard recipe's detection step on one image (for timing)."""
    ok, c = cv2.findChessboardCorners(g, (9, 6))
    if ok:
        cv2.cornerSubPix(g, c, (11, 11), (-1, -1), (3, 30, 0.001))


def timed_detection(detector, images, recipe_detect, runs: int = 5):
    """Our detections of ``images`` and the times (s) of ``runs`` runs of ours and of the
    recipe's detection step (``recipe_detect(image)``), interleaved."""
    t_ours, t_recipe = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        dets = [detector.detect(g) for g in images]
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for g in images:
            recipe_detect(g)
        t_recipe.append(time.perf_counter() - t0)
    return dets, t_ours, t_recipe


def real_line(label: str, dets, ours, ref, t_ours: list, t_recipe: list) -> str:
    """One real-image figure line: our detections and solve against the recipe's."""
    n = len(dets)
    fx, fy = ours.K[0, 0] / ref.K[0, 0], ours.K[1, 1] / ref.K[1, 1]
    return (
        f"real {label:<5} views found {sum(d.ok for d in dets)}/{n} "
        f"(recipe {ref.n_found}/{n})  RMS {ours.rms_px:.3f} px vs recipe "
        f"{ref.rms_px:.3f} px (ratio {ours.rms_px / ref.rms_px:.3f})  fx {ours.K[0, 0]:.2f} vs "
        f"{ref.K[0, 0]:.2f} (ratio {fx:.4f})  fy {ours.K[1, 1]:.2f} vs {ref.K[1, 1]:.2f} "
        f"(ratio {fy:.4f})  detection time ratio "
        f"{np.median(t_ours) / np.median(t_recipe):.2f} (median of 5, load "
        f"{os.getloadavg()[0]:.2f})"
    )


def real_images() -> None:
    """One line per camera of the OpenCV sample pairs: ours / the standard recipe."""
    data = Path(OPENCV_SAMPLES)
    if not data.is_dir():
        print(f"# real images: {data} missing (install the Debian package opencv-doc)")
        return
    board = board_from_dict({"type": "chessboard", "inner_corners": [9, 6], "square_mm": 25.0})
    print("# real images: OpenCV stereo sample pairs (opencv-doc), 640x480, 9x6 chessboard")
    for camera in ("left", "right"):
        files = sorted(data.glob(f"{camera}[0-9][0-9].jpg"))
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
        dets, t_ours, t_recipe = timed_detection(BoardDetector(board), images, chessboard_recipe)
        ref = standard_recipe(images, (9, 6), 25.0)
        ours = calibrate_intrinsics(board, dets, (640, 480), camera, SolveOptions(min_views=10))
        print(real_line(camera, dets, ours, ref, t_ours, t_recipe), flush=True)


def real_dot_grid() -> None:
    """One line for ViSP's dot-grid photographs: ours / the standard circle-grid recipe."""
    data = Path(VISP_CALIBRATION)
    if not data.is_dir():
        print(f"# real images: {data} missing (install the Debian package visp-images-data)")
        return
    board = load_board("circlegrid_6x6_30mm")
    files = sorted(data.glob("grid36-0[0-9].pgm"))
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    print("# real images: ViSP dot-grid photographs (visp-images-data), 640x480, 6x6 dots 30 mm")
    dets, t_ours, t_recipe = timed_detection(
        BoardDetector(board),
        images,
        lambda g: cv2.findCirclesGrid(g, (6, 6), flags=cv2.CALIB_CB_SYMMETRIC_GRID),
    )
    ref = circles_recipe(images, (6, 6), 30.0)
    ours = calibrate_intrinsics(board, dets, (640, 480), "visp", SolveOptions(min_views=4))
    print(real_line("visp", dets, ours, ref, t_ours, t_recipe), flush=True)


def main() -> int:
    real_images()
    real_dot_grid()
    truth = default_rig(baseline_mm=120.0)
    names = [c.name for c in truth.cameras]
    sizes = [c.size for c in truth.cameras]
    opts = SolveOptions(refine=True)
    print(
        f"# simulated 512x384 stereo rig, baseline {truth.baseline_mm():.1f} mm, {N_VIEWS} views, "
        f"--refine, median [worst] of {len(SEEDS)} seeds"
    )
    for board_name in BOARDS:
        board = load_board(board_name)
        corner_rows, render_rows, det_err = [], [], []
        t0 = time.perf_counter()
        renderer = BoardRenderer(board, truth)
        detector = BoardDetector(board)
        for seed in SEEDS:
            rng = np.random.default_rng(seed)
            poses = random_poses(board, truth, N_VIEWS, rng)
            views = corner_views(board, truth, poses, NOISE_PX, rng)
            r = calibrate_rig(board, views, names, sizes, opts)
            corner_rows.append((*errors(r.rig, truth), r.rms_px, sum(all(v.used) for v in r.views)))
            images = renderer.render_pairs(poses, rng)
            dviews = [
                [detector.detect(img, f"sim#{i}") for img in pair] for i, pair in enumerate(images)
            ]
            r = calibrate_rig(board, dviews, names, sizes, opts)
            render_rows.append((*errors(r.rig, truth), r.rms_px, sum(all(v.used) for v in r.views)))
            det_err.append(detector_error(board, truth, poses, dviews))
        dt = time.perf_counter() - t0
        print(line(f"{board.type} corners+{NOISE_PX}px", corner_rows), flush=True)
        print(
            line(
                f"{board.type} rendered",
                render_rows,
                f"  detector {np.median(det_err):.3f} px  ({dt:.0f} s)",
            ),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
