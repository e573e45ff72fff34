"""Inverted (white-on-black) ChArUco boards, and two videos paired by a timestamps file.

The capture: the board holds one pose per 0.1 s slot. The left camera films slots 0-23 at
10 fps from t = 0; the right camera started 0.32 s later (slots 3-26, 20 ms after each slot's
left frame) and dropped slot 13. So frame numbers disagree from the first frame on and the
counts differ; by time there are exactly 20 pairs, 4 left frames (slots 0-2, 13) and 3 right
frames (slots 24-26) without a partner.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from visemecap.calibration.boards import load_board
from visemecap.calibration.detect import BoardDetector
from visemecap.calibration.inputs import pair_by_time, read_times
from visemecap.calibration.model import load_camera_model
from visemecap.calibration.render import rasterize
from visemecap.errors import InputError
from visemecap.simulators.boards import BoardRenderer, RenderSettings, default_rig, random_poses
from visemecap.toolkit.cli import main

LEFT_SLOTS = list(range(24))
RIGHT_SLOTS = [s for s in range(3, 27) if s != 13]
PERIOD_S, RIGHT_DELAY_S = 0.1, 0.02


def _board_file(tmp_path, inverted: bool):
    text = Path(load_board("charuco_9x6_25mm").path).read_text()
    p = tmp_path / ("inverted.toml" if inverted else "plain.toml")
    p.write_text(text + ("inverted = true\n" if inverted else ""))
    return p


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """Two FFV1 videos of an inverted board, the timestamps CSV, the board files, the truth."""
    root = tmp_path_factory.mktemp("inverted")
    board_path = _board_file(root, True)
    _board_file(root, False)
    board = load_board(board_path)
    rig = default_rig()
    rng = np.random.default_rng(21)
    poses = random_poses(board, rig, 27, rng, partial_fraction=0.15)
    renderer = BoardRenderer(board, rig, RenderSettings(supersample=2, texture_px_per_mm=6.0))
    rows = ["camera,frame,time_s"]
    for k, (side, slots, delay) in enumerate(
        (("left", LEFT_SLOTS, 0.0), ("right", RIGHT_SLOTS, RIGHT_DELAY_S))
    ):
        w = cv2.VideoWriter(
            str(root / f"{side}.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 10, (512, 384), False
        )
        for frame, slot in enumerate(slots):
            w.write(renderer.render(poses[slot], k, rng))
            rows.append(f"{side},{frame},{slot * PERIOD_S + delay + 5.0:.4f}")
        w.release()
    (root / "times.csv").write_text("\n".join(rows) + "\n")
    return root, board, rig, renderer, poses


def test_inverted_board_renders_white_markers_on_black(capture):
    root, board, _, _, _ = capture
    inv, m = rasterize(board, 4.0)
    plain, _ = rasterize(load_board(root / "plain.toml"), 4.0)
    k = int(round(m * 4.0))
    pattern = np.s_[k:-k, k:-k]
    np.testing.assert_allclose(inv[pattern] + plain[pattern], 1.0, atol=1e-6)  # colours swapped
    inv[pattern] = plain[pattern] = 0.0
    np.testing.assert_array_equal(inv, plain)  # the margin stays white paper
    assert inv.max() == 1.0


def test_pairing_by_time_counts_pairs_and_frames_without_partner(capture):
    root = capture[0]
    p = pair_by_time(read_times(root / "times.csv"))
    assert len(p.frames) == 20 and p.unpaired == (4, 3)
    slots_left = np.array(LEFT_SLOTS)[p.frames[:, 0]]
    slots_right = np.array(RIGHT_SLOTS)[p.frames[:, 1]]
    np.testing.assert_array_equal(slots_left, slots_right)  # every pair shows the same moment
    np.testing.assert_allclose(p.dt_s, RIGHT_DELAY_S, atol=1e-6)
    assert p.tolerance_s == pytest.approx(0.05)


def test_inverted_charuco_videos_calibrate_when_paired_by_time(capture, tmp_path, capsys):
    root, _, truth, _, _ = capture
    out = tmp_path / "calib.toml"
    args = ["calibrate", "--board", str(root / "inverted.toml"), "--left", str(root / "left.mkv")]
    args += ["--right", str(root / "right.mkv"), "--out", str(out), "--min-views", "8"]
    code = main(args + ["--times", str(root / "times.csv")])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    # the pairing is part of the command's summary, on standard output
    assert "20 pairs made by capture time" in printed.out
    assert "frames with no partner: 4 of left, 3 of right" in printed.out
    rig = load_camera_model(out)
    assert "20 pairs" in rig.metadata["input"]
    assert abs(rig.baseline_mm() - truth.baseline_mm()) < 1.0
    for est, true in zip(rig.cameras, truth.cameras):
        np.testing.assert_allclose(np.diag(est.matrix)[:2], np.diag(true.matrix)[:2], rtol=0.01)
    # Without the timestamps the frame counts differ (24 and 23): refused, pointing at --times.
    assert main(args) == 3
    assert "--times" in capsys.readouterr().err


def test_board_found_only_after_inverting_gives_the_hint(capture, tmp_path, capsys):
    root, board, _, renderer, poses = capture
    img = renderer.render(poses[5], 0, np.random.default_rng(0))
    plain = load_board(root / "plain.toml")
    det = BoardDetector(plain).detect(img)
    assert not det.ok and "set inverted = true in" in det.reason
    assert str(plain.path) in det.reason
    assert BoardDetector(board).detect(img).ok
    # The other way round: a normal print with inverted = true in the file.
    normal = BoardRenderer(plain, default_rig(), RenderSettings(supersample=1)).render(poses[5], 0)
    det = BoardDetector(board).detect(normal)
    assert not det.ok and "remove inverted = true" in det.reason
    # Through the CLI: exit 3 and the hint in the message.
    out = tmp_path / "c.toml"
    code = main(
        ["calibrate", "--board", str(root / "plain.toml"), "--left", str(root / "left.mkv")]
        + ["--right", str(root / "right.mkv"), "--times", str(root / "times.csv")]
        + ["--out", str(out), "--min-views", "8"]
    )
    assert code == 3 and "set inverted = true" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, message",
    [
        ("cam,frame,time_s\n", "header"),
        ("camera,frame,time_s\nmiddle,0,0.0\n", "neither left nor right"),
        ("camera,frame,time_s\nleft,zero,0.0\n", "integer"),
        ("camera,frame,time_s\nleft,0,0.0\nleft,0,0.1\n", "listed twice"),
        ("camera,frame,time_s\nleft,0,0.0\nleft,1,0.1\nright,0,0.0\n", "need at least 2"),
    ],
)
def test_bad_timestamps_file_is_refused_with_the_line(tmp_path, text, message):
    p = tmp_path / "t.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=message):
        read_times(p)
