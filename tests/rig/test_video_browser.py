"""``rig view``'s videos play in a web browser: Debian's headless Chromium (driven by
Playwright, as in the console tests) loads each browser format, reports the duration the
frames and frame rate give, and advances ``currentTime`` while playing.

Without chromium or Playwright these tests skip, saying so, unless the CI environment
variable is set, where they fail.
"""

from __future__ import annotations

import pytest

from tests.rig.test_tracking_view import N, make_session
from visemecap.rig.cli import main

SPEED = 0.05  # 300 fps * 0.05 = 15 fps: 12 frames last 0.8 s
PAGE = """<!doctype html><html><body>
<video id="v" src="{src}" muted playsinline preload="auto"></video>
</body></html>"""


@pytest.mark.parametrize("suffix", [".webm", ".mp4"])
def test_rig_view_video_plays_in_chromium(tmp_path, browser, suffix):
    session = tmp_path / "s.h5"
    make_session(session, store_frames=True)
    video = tmp_path / f"take{suffix}"
    assert (
        main(["view", str(session), "--take", "t1", "--out", str(video), "--speed", str(SPEED)])
        == 0
    )
    html = tmp_path / "play.html"
    html.write_text(PAGE.format(src=video.name))
    page = browser.new_page()
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    try:
        page.goto(html.as_uri())
        page.wait_for_function(
            "() => { const v = document.getElementById('v');"
            " return v.error !== null || v.readyState >= 1; }",
            timeout=30_000,
        )
        media_error = page.evaluate(
            "() => { const e = document.getElementById('v').error;"
            " return e && [e.code, e.message]; }"
        )
        assert media_error is None, f"Chromium refused {video.name}: {media_error} {errors}"
        meta = page.evaluate(
            "() => { const v = document.getElementById('v');"
            " return [v.duration, v.videoWidth, v.videoHeight]; }"
        )
        duration = N / (300.0 * SPEED)
        # WebM/MP4 durations end at the last frame's end (or its start: one frame less)
        assert duration - 1 / (300.0 * SPEED) - 1e-3 <= meta[0] <= duration + 1e-3
        assert meta[1:] == [160, 120]
        page.evaluate("() => document.getElementById('v').play()")
        page.wait_for_function(
            "() => document.getElementById('v').currentTime > 0.2", timeout=30_000
        )
        assert page.evaluate("() => document.getElementById('v').error") is None
    finally:
        page.close()


@pytest.mark.parametrize("suffix", [".webm", ".mp4", ".mkv"])
def test_every_format_decodes_to_every_frame_with_opencv(tmp_path, suffix):
    import cv2

    session = tmp_path / "s.h5"
    make_session(session, store_frames=True)
    video = tmp_path / f"take{suffix}"
    assert main(["view", str(session), "--take", "t1", "--out", str(video)]) == 0
    cap = cv2.VideoCapture(str(video))
    frames = 0
    while cap.read()[0]:
        frames += 1
    assert frames == N
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_an_unknown_video_suffix_is_refused_before_any_work(tmp_path, capsys):
    session = tmp_path / "s.h5"
    make_session(session, store_frames=False)
    assert main(["view", str(session), "--take", "t1", "--out", str(tmp_path / "t.avi")]) == 3
    assert ".webm" in capsys.readouterr().err
    assert not (tmp_path / "t.avi").exists()
