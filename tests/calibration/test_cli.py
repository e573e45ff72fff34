"""`toolkit calibration solve` / `report` on files: inputs, outputs, bad-input errors."""

import shutil

import cv2
import numpy as np
import pytest

from visemecap.calibration.model import load_camera_model
from visemecap.toolkit.cli import main

BOARD = "aprilgrid_6x5_30mm"


@pytest.fixture(scope="module")
def image_dirs(tmp_path_factory, rendered_aprilgrid):
    root = tmp_path_factory.mktemp("capture")
    _, images = rendered_aprilgrid
    for side in ("left", "right"):
        (root / side).mkdir()
    for i, (a, b) in enumerate(images):
        cv2.imwrite(str(root / "left" / f"{i:03d}.png"), a)
        cv2.imwrite(str(root / "right" / f"{i:03d}.png"), b)
    return root


def _copy(image_dirs, tmp_path):
    dst = tmp_path / "cap"
    shutil.copytree(image_dirs, dst)
    return dst


def _solve_from_8_views(out, *inputs: str) -> int:
    """Exit code of ``calibration solve --board BOARD INPUTS... --out OUT --min-views 8``."""
    return main(
        ["calibration", "solve", "--board", BOARD, *inputs, "--out", str(out), "--min-views", "8"]
    )


def test_calibrate_from_globs_writes_model_and_report(image_dirs, tmp_path, capsys, truth_rig):
    out = tmp_path / "calib.toml"
    code = _solve_from_8_views(
        out, "--left", str(image_dirs / "left" / "*.png"), "--right", str(image_dirs / "right")
    )
    assert code == 0, capsys.readouterr().err
    rig = load_camera_model(out)
    assert rig.names == ["left", "right"]
    assert abs(rig.baseline_mm() - truth_rig.baseline_mm()) < 1.0
    m = rig.metadata
    assert (
        m["units"] == "mm"
        and 0 < m["rms_reprojection_error_px"] < 0.3
        and m["board"].endswith(f"{BOARD}.toml")
    )
    assert len(m["views"]) == 16 and "date" in m and m["board_definition"]["tag_size_mm"] == 30.0
    capsys.readouterr()
    assert main(["calibration", "report", str(out), "--png", str(tmp_path / "cov.png")]) == 0
    text = capsys.readouterr().out
    assert "RMS reprojection error" in text and "baseline" in text and "left px" in text
    png = cv2.imread(str(tmp_path / "cov.png"))
    assert png is not None and png.shape[0] > 100


def test_calibrate_from_two_videos(image_dirs, tmp_path, capsys):
    paths = []
    for side in ("left", "right"):
        p = tmp_path / f"{side}.mkv"
        w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"FFV1"), 30, (512, 384), False)
        for f in sorted((image_dirs / side).glob("*.png")):
            w.write(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE))
        w.release()
        paths.append(p)
    out = tmp_path / "calib.toml"
    assert _solve_from_8_views(out, "--left", str(paths[0]), "--right", str(paths[1])) == 0, (
        capsys.readouterr().err
    )
    rig = load_camera_model(out)
    assert rig.metadata["views"][3]["source"][0].endswith("left.mkv#3")


def test_calibrate_from_a_raw_session(image_dirs, tmp_path, capsys):
    from visemecap.rig.session_file import RawSessionWriter, SessionMetadata

    path = tmp_path / "calib_session.h5"
    w = RawSessionWriter.create(path, SessionMetadata("s1", "nobody", None, "", "test", True))
    for k, side in enumerate(("left", "right")):
        w.add_camera(side, f"sim:{side}", 512, 384, 30.0, ["m0"], True)
        imgs = np.stack(
            [
                cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                for f in sorted((image_dirs / side).glob("*.png"))
            ]
        )
        n = len(imgs)
        host = np.arange(n, dtype=np.int64) * 33_333_333 + 1_000_000 * (k + 1)  # right 1 ms later
        w.append_frames(
            side,
            np.arange(n),
            host,
            np.full(n, -1),
            np.zeros(n, np.uint32),
            np.full((n, 1, 2), np.nan),
            np.zeros(n, np.float32),
            images=imgs,
        )
    w.close()
    out = tmp_path / "calib.toml"
    assert _solve_from_8_views(out, "--session", str(path)) == 0, capsys.readouterr().err
    assert load_camera_model(out).metadata["views"][0]["source"] == [
        "calib_session.h5:left#0",
        "calib_session.h5:right#0",
    ]


def _calibrate(tmp_path, left, right, *extra):
    return main(
        [
            "calibration",
            "solve",
            "--board",
            BOARD,
            "--left",
            str(left),
            "--right",
            str(right),
            "--out",
            str(tmp_path / "out.toml"),
            *extra,
        ]
    )


def test_no_board_in_any_view_names_the_board_file(tmp_path, capsys):
    for side in ("l", "r"):
        (tmp_path / side).mkdir()
        for i in range(3):
            cv2.imwrite(str(tmp_path / side / f"{i}.png"), np.full((384, 512), 90, np.uint8))
    assert _calibrate(tmp_path, tmp_path / "l", tmp_path / "r") == 3
    err = capsys.readouterr().err
    assert "no board found in any view with board file" in err and f"{BOARD}.toml" in err
    assert "check its definition" in err and "no tag36h11 tags found" in err
    assert not (tmp_path / "out.toml").exists()


def test_too_few_good_views_is_an_error(image_dirs, tmp_path, capsys):
    assert _calibrate(tmp_path, image_dirs / "left", image_dirs / "right", "--min-views", "40") == 3
    assert "good views of the board, need at least 40 (--min-views)" in capsys.readouterr().err


def test_mismatched_image_sizes_is_an_error(image_dirs, tmp_path, capsys):
    cap = _copy(image_dirs, tmp_path)
    cv2.imwrite(str(cap / "left" / "005.png"), np.zeros((240, 320), np.uint8))
    assert _calibrate(tmp_path, cap / "left", cap / "right") == 3
    err = capsys.readouterr().err
    assert "image sizes differ in camera left" in err and "005.png is 320x240" in err


def test_mismatched_image_counts_is_an_error(image_dirs, tmp_path, capsys):
    cap = _copy(image_dirs, tmp_path)
    (cap / "right" / "015.png").unlink()
    assert _calibrate(tmp_path, cap / "left", cap / "right") == 3
    assert "image counts differ" in capsys.readouterr().err


def test_unreadable_image_is_an_error(image_dirs, tmp_path, capsys):
    cap = _copy(image_dirs, tmp_path)
    (cap / "right" / "007.png").write_bytes(b"\x89PNG this is not really a png")
    assert _calibrate(tmp_path, cap / "left", cap / "right") == 3
    assert "unreadable image" in capsys.readouterr().err


def test_missing_input_and_bad_report_file_are_errors(tmp_path, capsys):
    assert main(["calibration", "solve", "--board", BOARD, "--out", str(tmp_path / "o.toml")]) == 3
    assert "no input" in capsys.readouterr().err
    assert (
        main(
            [
                "calibration",
                "solve",
                "--board",
                str(tmp_path / "missing.toml"),
                "--left",
                "a",
                "--right",
                "b",
                "--out",
                str(tmp_path / "o.toml"),
            ]
        )
        == 3
    )
    assert "board file" in capsys.readouterr().err
    assert main(["calibration", "report", str(tmp_path / "none.toml")]) == 3


def test_videos_with_different_frame_counts_is_an_error(tmp_path, capsys):
    paths = []
    for side, n in (("left", 5), ("right", 4)):
        p = tmp_path / f"{side}.mkv"
        w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"FFV1"), 30, (64, 48), False)
        for _ in range(n):
            w.write(np.zeros((48, 64), np.uint8))
        w.release()
        paths.append(p)
    assert _calibrate(tmp_path, paths[0], paths[1]) == 3
    assert "frame counts differ" in capsys.readouterr().err
