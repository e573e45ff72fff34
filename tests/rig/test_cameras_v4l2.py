"""``v4l2:`` sources without a camera: URI settings, clear errors, drops from timestamp gaps."""

import numpy as np
import pytest

from visemecap.errors import DeviceError, InputError
from visemecap.rig.cameras.v4l2 import GapDetector
from visemecap.rig.frames import open_source, parse_uri


def test_missing_device_gives_a_clear_error():
    src = open_source("v4l2:/dev/video99", "left")
    with pytest.raises(DeviceError) as exc:
        src.open()
    msg = str(exc.value)
    assert "/dev/video99 does not exist" in msg and "left" in msg and "by-id" in msg


def test_uri_sets_format_size_rate_exposure_and_gain():
    src = open_source(
        "v4l2:/dev/v4l/by-id/usb-cam-video-index0?width=640&height=480&fps=120"
        "&fourcc=Y800&exposure=30&gain=4&buffers=10",
        "right",
    )
    assert src.device == "/dev/v4l/by-id/usb-cam-video-index0"
    assert (src.width, src.height, src.nominal_fps, src.fourcc) == (640, 480, 120.0, "Y800")
    assert (src.exposure, src.gain, src.buffers) == (30.0, 4.0, 10)
    assert open_source("v4l2:/dev/video0", "x", fps=250.0).nominal_fps == 250.0  # options win
    # the most OpenCV's V4L2 backend takes, unless asked; the virtual driver models the same
    assert open_source("v4l2:/dev/video0", "x").buffers == 10
    assert open_source("sim:speaker?camera=left", "left").buffers == 10


@pytest.mark.parametrize(
    "uri, message",
    [
        ("v4l2:/dev/video0?fps=fast", "not a number"),
        ("v4l2:/dev/video0?fourcc=GRAY8", "4 characters"),
        ("v4l2:/dev/video0?shutter=3", "unknown v4l2: parameter"),
        ("v4l2:/dev/video0?buffers=11", "takes 1 to 10 driver buffers"),
        ("v4l2:/dev/video0?buffers=0", "takes 1 to 10 driver buffers"),
        ("v4l2:", "needs a device"),
        ("usb:/dev/video0", "unknown or missing scheme"),
        ("/dev/video0", "unknown or missing scheme"),
    ],
)
def test_bad_uris_are_input_errors(uri, message):
    with pytest.raises(InputError, match=message):
        open_source(uri, "c")


def test_parse_uri_keeps_path_and_query():
    u = parse_uri("file:/data/a b.mkv?pace=fast")
    assert (u.scheme, u.target, u.params) == ("file", "/data/a b.mkv", {"pace": "fast"})


def test_gap_detector_counts_lost_frames_and_learns_the_real_rate():
    real_period = 1e9 / 296.0  # a "300 fps" camera that really runs at 296 fps
    t = np.arange(2000) * real_period
    keep = np.ones(2000, bool)
    keep[[500, 501, 502, 1500]] = False  # 3 lost, then 1 lost
    det = GapDetector(300.0)
    lost = [det.step(int(x)) for x in t[keep]]
    assert sum(lost) == 4
    assert sorted(x for x in lost if x) == [1, 3]
    assert abs(1e9 / det.period_ns - 296.0) < 0.5


def test_serial_picks_the_camera_by_its_udev_id(tmp_path):
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    for n in (
        "usb-Acme_Cam_AAA111-video-index0",
        "usb-Acme_Cam_AAA111-video-index1",
        "usb-Acme_Cam_BBB222-video-index0",
    ):
        (by_id / n).write_text("")
    src = open_source("v4l2:?serial=BBB222&fps=300", "right", by_id=str(by_id))
    # resolved at open (the node is a plain file here, so OpenCV then refuses it)
    with pytest.raises(DeviceError, match="could not open .*BBB222-video-index0"):
        src.open()
    missing = open_source("v4l2:?serial=CCC333", "left", by_id=str(by_id))
    with pytest.raises(DeviceError, match="no single camera with serial 'CCC333'"):
        missing.open()
