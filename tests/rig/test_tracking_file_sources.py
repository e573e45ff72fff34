"""Tracking `file:` cameras end to end: `rig layout` -> `rig record --layout` -> `rig export`.

Two lossless videos of moving Gaussian dots (centres known to the sub-pixel) are replayed as
two cameras; the 2D rows exported for both must carry the video's frame numbers and lie
within 0.1 px of the drawn centres.
"""

from __future__ import annotations

import csv
import io
import subprocess

import numpy as np
import pytest

from tests.rig.dots_video import grid_motion, render_dots, write_video
from tests.rig_process import SIM_METRONOME_TOML, one_take_each, rig_record
from visemecap.rig.cli import main as rig_main
from visemecap.rig.tracking.marker_layout import load_layout, reading_order

W, H, FPS = 320, 240, 60.0


def dots_config(tmp_path, uris) -> str:
    cams = "".join(f'[[cameras]]\nname = "{n}"\nuri = "{u}"\n' for n, u in uris.items())
    text = f"""
[rig]
name = "dots"
simulated = true
{SIM_METRONOME_TOML}{cams}
[takes]
count_in_beats = 1
vcv_beats = 2
[recording]
min_free_mb = 1
status_interval_s = 0.5
flush_interval_s = 0.5
"""
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return str(p)


@pytest.fixture(scope="module")
def dot_videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("dots")
    truth = {}
    for k, (name, rows, cols) in enumerate((("left", 3, 4), ("right", 2, 5))):
        # long enough for the metronome to lock and a take to run on a busy machine
        xy = grid_motion(int(20 * FPS), FPS, rows, cols, seed=k)
        write_video(d / f"{name}.mkv", (render_dots(p, W, H) for p in xy), FPS)
        truth[name] = xy
    return d, truth


def test_generic_layout_names_in_reading_order_and_fixes(dot_videos, tmp_path, capsys):
    d, truth = dot_videos
    cfg = dots_config(tmp_path, {"left": f"file:{d}/left.mkv?pace=fast"})
    out = tmp_path / "layouts"
    code = rig_main(
        ["layout", "--config", cfg, "--template", "generic", "--seconds", "0.2", "--out", str(out)]
    )
    assert code == 0
    lay = load_layout(out / "left.layout.toml")
    assert lay.names == [f"m{i:02d}" for i in range(1, 13)] and lay.led_roi is None
    # the grid is row-major: m01..m04 the top row, left to right
    np.testing.assert_allclose(lay.xy, truth["left"][0], atol=0.05)
    assert (out / "left.layout.png").is_file() and (out / "left.reference.png").is_file()
    # the names do not depend on the order the detector found the blobs in
    perm = np.random.default_rng(1).permutation(12)
    assert np.array_equal(perm[reading_order(truth["left"][0][perm])], np.arange(12))

    # a wrong label is fixed without touching numbers
    code = rig_main(
        ["layout", "--edit", "--out", str(out), "--rename", "m03=chin", "--swap", "left:m01,m02"]
    )
    assert code == 0
    fixed = load_layout(out / "left.layout.toml")
    assert fixed.names[2] == "chin"
    np.testing.assert_allclose(fixed.xy[[0, 1]], lay.xy[[1, 0]])
    assert rig_main(["layout", "--edit", "--out", str(out), "--rename", "nope=x"]) == 3
    assert "nope" in capsys.readouterr().err

    # missing markers: a clear error, exit 3, nothing written
    code = rig_main(
        [
            "layout",
            "--config",
            cfg,
            "--template",
            "generic",
            "--expect",
            "13",
            "--seconds",
            "0.1",
            "--out",
            str(tmp_path / "none"),
        ]
    )
    assert code == 3 and "12 markers found, --expect 13" in capsys.readouterr().err
    assert not (tmp_path / "none" / "left.layout.toml").exists()


def test_record_two_file_cameras_exports_2d_markers_for_both(dot_videos, tmp_path):
    d, truth = dot_videos
    layout_cfg = dots_config(
        tmp_path, {n: f"file:{d}/{n}.mkv?pace=fast" for n in ("left", "right")}
    )
    layouts = tmp_path / "layouts"
    assert (
        rig_main(
            [
                "layout",
                "--config",
                layout_cfg,
                "--template",
                "generic",
                "--seconds",
                "0.1",
                "--out",
                str(layouts),
            ]
        )
        == 0
    )
    rec_cfg = dots_config(tmp_path, {n: f"file:{d}/{n}.mkv" for n in ("left", "right")})
    session = tmp_path / "s.h5"
    run = subprocess.run(
        rig_record(
            rec_cfg,
            session,
            "--layout",
            str(layouts),
            *one_take_each(300),
            "--duration",
            "18",
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    buf = io.StringIO()
    from contextlib import redirect_stdout

    with redirect_stdout(buf):
        assert rig_main(["export", str(session), "--what", "markers2d"]) == 0
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    for cam, n_dots in (("left", 12), ("right", 10)):
        mine = [r for r in rows if r["camera"] == cam]
        frames = np.array([int(r["frame"]) for r in mine])
        assert len(set(frames)) >= 20, f"{cam}: too few frames in the take"
        names = [f"m{i:02d}" for i in range(1, n_dots + 1)]
        idx = np.array([names.index(r["marker"]) for r in mine])
        xy = np.array([[float(r["x"]), float(r["y"])] for r in mine])
        # every dot of every frame of the take, at the drawn centre of that video frame
        assert len(mine) == n_dots * len(set(frames))
        err = np.linalg.norm(xy - truth[cam][frames, idx], axis=1)
        assert err.max() <= 0.1, f"{cam}: centroid error {err.max():.3f} px"


@pytest.mark.parametrize("calibrated", [False, True])
def test_face_layout_names_every_marker_as_the_simulator_drew_it(tmp_path, calibrated):
    """`--template face` on virtual cameras looking at the face from either side: the names
    must be those of the markers the simulator drew at those positions (its own truth)."""
    from visemecap.calibration.model import save_camera_model
    from visemecap.rig.frames import open_source
    from visemecap.simulators.virtual_camera import default_sim_rig

    uris = {n: f"sim:speaker?camera={n}&fps=100&pace=fast&seed=3" for n in ("left", "right")}
    cfg = dots_config(tmp_path, uris)
    args = ["layout", "--config", cfg, "--seconds", "0.8", "--out", str(tmp_path / "lay")]
    if calibrated:
        save_camera_model(default_sim_rig(), tmp_path / "rig.toml.cam")
        args += ["--calibration", str(tmp_path / "rig.toml.cam")]
    assert rig_main(args) == 0
    for name, uri in uris.items():
        lay = load_layout(tmp_path / "lay" / f"{name}.layout.toml")
        src = open_source(uri, name)
        src.open()
        src.read()  # the same first frame rig layout used as its reference
        drawn = src.truth.arrays()["xy"][0]  # where the simulator drew each marker, px
        src.close()
        assert lay.names == src.truth.marker_names
        # each name sits on the dot drawn for that marker: centroid error only (the next
        # marker is ~14 px away, so a wrong name would be off by that much)
        err = np.linalg.norm(lay.xy - drawn, axis=1)
        assert err.max() < 0.5, (name, lay.names[int(err.argmax())], err.max())
        assert lay.led_roi is not None  # the sim's LED flashes on the scene's beats


def test_face_layout_names_the_markers_it_cannot_find(tmp_path, capsys):
    """Two lip markers hidden in the reference frame: exit 3, both named, nothing written."""
    from visemecap.rig.frames import open_source

    uri = "sim:speaker?camera=left&fps=100&pace=fast&seed=3&occlude=3+4@0:2"
    names = open_source(uri, "left").tracking_config().marker_names
    cfg = dots_config(tmp_path, {"left": uri})
    out = tmp_path / "lay"
    assert rig_main(["layout", "--config", cfg, "--seconds", "0.3", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert f"marker(s) {names[3]}, {names[4]} not found" in err, err
    assert not (out / "left.layout.toml").exists()
