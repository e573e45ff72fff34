"""The operator console in a real browser (Debian's headless Chromium driven by Playwright)
against `rig record --config sim-prompted` in a subprocess.

Without chromium or Playwright these tests skip, saying so, unless the CI environment
variable is set, where they fail. Screenshots of the console and the prompter are written to
the test's tmp_path; with VISEMECAP_DOCS_SCREENSHOTS=1 the console's also to docs/console.png.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np

from tests.rig_process import RIG, rig_record, spawn_collected
from visemecap.corpus import load_corpus
from visemecap.rig.plan import build_plan
from visemecap.rig.session_file import RawSession
from visemecap.rig.tracking.marker_layout import load_layout

SPEED = 300
DOCS = Path(__file__).resolve().parents[2] / "docs"
WAIT_MS = 60_000


class RigProcess:
    """`rig record` in a subprocess with its stdin kept open (an operator's terminal that
    types nothing: the browser is the operator); stdout and stderr collected."""

    def __init__(self, out: Path, *args: str, cmd: list[str] | None = None):
        cmd = cmd or rig_record("sim-prompted", out, "--speed", str(SPEED), *args)
        self.proc, self.out, self.err = spawn_collected(cmd)

    def wait_for(self, lines: list[str], pattern: str, timeout_s: float = 60.0) -> re.Match:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for ln in list(lines):
                if m := rx.search(ln):
                    return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} from the rig:\n{self.log}")

    def current_prompt(self) -> str:
        """The prompt the rig showed last on its prompt stream (stdout)."""
        said = [m.group(1) for ln in list(self.out) if (m := re.search(r"say '([^']+)'", ln))]
        return said[-1] if said else ""

    @property
    def log(self) -> str:
        return "\n".join(["-- stdout", *self.out[-30:], "-- stderr", *self.err[-30:]])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def wait_take(page, take_id: str, phases: tuple[str, ...], state: str | None = None) -> None:
    """Wait until the page has shown take ``take_id`` in one of ``phases`` (it may have gone
    on since: a phase lasts a fraction of a second at this speed, and a loaded machine may
    hand the page several updates at once) and shows ``state``."""
    page.wait_for_function(
        """([id, phases, state]) => {
            return window.cueHistory.some((c) => c.take_id === id && phases.includes(c.phase))
                && (state === null || document.body.dataset.state === state);
        }""",
        arg=[take_id, list(phases), state],
        timeout=WAIT_MS,
    )


def canvas_png(page, camera: str) -> tuple[np.ndarray, dict]:
    """The camera canvas as drawn (BGR image) and what the page says it drew there (frame
    index, markers in preview pixels, ``scale`` canvas pixels per preview pixel)."""
    data = page.evaluate(
        """(name) => {
            const c = document.querySelector(`#camera-${name} canvas`);
            return {url: c.toDataURL("image/png"), index: c.frameIndex, scale: c.scale,
                    markers: c.markers};
        }""",
        camera,
    )
    raw = base64.b64decode(data["url"].split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR), data


def marker_pixels(img: np.ndarray) -> np.ndarray:
    """Where the overlay's marker colour (#00ff66) is: the camera images are grey, so a
    strongly green pixel can only come from the drawn markers."""
    b, g, r = (img[..., k].astype(int) for k in range(3))
    return (g > 180) & (g - r > 120) & (g - b > 60)


def assert_rings_at_markers(img: np.ndarray, drawn: dict, what: str) -> None:
    """A green ring (radius 5 canvas px) drawn around each marker the page says it drew."""
    green = marker_pixels(img)
    k = drawn["scale"]
    for name, x, y in drawn["markers"]:
        x0, y0 = int(round(k * x)), int(round(k * y))
        ring = green[max(0, y0 - 7) : y0 + 8, max(0, x0 - 7) : x0 + 8]
        assert ring.sum() >= 8, f"{what}: no marker drawn at {name} ({x}, {y})"


def test_console_shows_the_take_and_its_controls_drive_the_rig(browser, tmp_path):
    plan = build_plan(load_corpus(), "vcv", SPEED, reps=1, items=5)
    out = tmp_path / "session.h5"
    rig = RigProcess(
        out, "--plan", "vcv", "--items", "5", "--reps", "1", "--console", "127.0.0.1:0"
    )
    try:
        url = rig.wait_for(rig.err, r"console: (http://\S+\?token=\S+)").group(1)
        base = url.split("/?", 1)[0]
        page = browser.new_page(viewport={"width": 1240, "height": 860})
        page.goto(url)
        prompter = browser.new_page(viewport={"width": 1024, "height": 600})
        prompter.goto(base + "/prompter")
        page.wait_for_function(
            "() => document.getElementById('mode').textContent === 'operator'", timeout=WAIT_MS
        )

        # both camera images update and show the markers, where the rig tracked them
        seen = {}
        for cam in ("left", "right"):
            page.wait_for_function(
                """(name) => {
                    const c = document.querySelector(`#camera-${name} canvas`);
                    return c && c.frameIndex >= 0 && c.markers.length > 0;
                }""",
                arg=cam,
                timeout=WAIT_MS,
            )
            _, first = canvas_png(page, cam)
            page.wait_for_function(
                """([name, i]) => document.querySelector(`#camera-${name} canvas`)
                                  .frameIndex > i""",
                arg=[cam, first["index"]],
                timeout=WAIT_MS,
            )
            img, drawn = canvas_png(page, cam)
            assert drawn["index"] > first["index"]
            assert len(drawn["markers"]) >= 10, drawn["markers"]
            assert_rings_at_markers(img, drawn, cam)
            seen[cam] = drawn

        # the prompt on both pages is the rig's current prompt; a screenshot while recording
        first_id = plan[0].take_id(1)
        wait_take(page, first_id, ("prompt", "count-in", "recording"))
        assert page.inner_text("#prompt-text") == rig.current_prompt() == plan[0].prompt
        # (from the cues the page showed: the count-in lasts 0.6 s, the take 0.8 s)
        shown = prompter.wait_for_function(
            """(id) => { const c = window.cueHistory.find(
                             (c) => c.take_id === id && c.phase === 'count-in');
                         return c && [c.prompt, c.countin]; }""",
            arg=first_id,
            timeout=WAIT_MS,
        ).json_value()
        assert shown[0] == plan[0].prompt and re.fullmatch(r"[1-3]", shown[1]), shown
        prompter.screenshot(path=str(tmp_path / "prompter.png"))
        times = page.wait_for_function(
            """(id) => { const p = document.getElementById('prompt');
                         const t = document.getElementById('times').textContent;
                         return p.dataset.takeId === id && p.dataset.phase === 'recording'
                                && t.includes('remaining') && t; }""",
            arg=first_id,
            timeout=WAIT_MS,
        ).json_value()
        assert re.fullmatch(r"elapsed \d+\.\d s · remaining \d+\.\d s", times), times
        page.screenshot(path=str(tmp_path / "console.png"))
        if os.environ.get("VISEMECAP_DOCS_SCREENSHOTS") == "1":
            shutil.copy(tmp_path / "console.png", DOCS / "console.png")
        wait_take(page, first_id, ("done",), "between takes")

        # redo: the same item again, superseding the first take
        page.click("button[data-action=redo]")
        redo_id = plan[0].take_id(2)
        wait_take(page, redo_id, ("prompt", "count-in", "recording", "done"))
        assert f"redo of {first_id}" in page.inner_text("#take-detail")
        wait_take(page, redo_id, ("done",), "between takes")

        # next: the prompt changes with the take
        page.click("button[data-action=next]")
        wait_take(page, plan[1].take_id(1), ("prompt", "count-in", "recording", "done"))
        assert page.inner_text("#prompt-text") == rig.current_prompt() == plan[1].prompt
        wait_take(page, plan[1].take_id(1), ("done",), "between takes")

        # skip: the item after the next one comes instead
        page.click("button[data-action=skip]")
        wait_take(page, plan[3].take_id(1), ("prompt", "count-in", "recording", "done"))
        assert page.inner_text("#prompt-text") == rig.current_prompt() == plan[3].prompt
        rig.wait_for(rig.out, rf"skipped vcv {plan[2].item} repetition 1")
        wait_take(page, plan[3].take_id(1), ("done",), "between takes")

        # pause; a read-only page (no token) can not go on, and its control changes nothing
        page.click("button[data-action=pause]")
        page.wait_for_function("() => document.body.dataset.state === 'paused'", timeout=WAIT_MS)
        viewer = browser.new_page()
        viewer.goto(base + "/")
        viewer.wait_for_function(
            "() => document.getElementById('mode').textContent.startsWith('read-only')",
            timeout=WAIT_MS,
        )
        assert viewer.is_disabled("button[data-action=next]")
        status = viewer.evaluate(
            """async () => (await fetch("/api/control", {method: "POST",
                headers: {"Content-Type": "application/json"},
                body: JSON.stringify({action: "next"})})).status"""
        )
        assert status == 403
        time.sleep(1.0)  # room for a wrongly accepted control to act (none may)
        state = json.loads(viewer.evaluate("async () => await (await fetch('/api/state')).text()"))
        assert state["state"] == "paused" and state["cue"]["take_id"] == plan[3].take_id(1)
        assert rig.current_prompt() == plan[3].prompt

        # go on from the pause, then quit after the last take
        page.click("button[data-action=next]")
        wait_take(page, plan[4].take_id(1), ("done",), "between takes")
        page.click("button[data-action=quit]")
        assert rig.proc.wait(timeout=60) == 0, rig.log
    finally:
        rig.close()

    with RawSession.open(out) as s:
        takes = {t.take_id: t for t in s.takes}
        assert sorted(takes) == sorted(
            [plan[0].take_id(1), plan[0].take_id(2)] + [plan[i].take_id(1) for i in (1, 3, 4)]
        )
        assert takes[first_id].status == "superseded"
        assert takes[redo_id].supersedes == first_id and takes[redo_id].status == "complete"
        # the markers the page drew are the ones the rig tracked and wrote for that frame
        for cam, drawn in seen.items():
            ft = s.frames(cam)
            row = int(np.flatnonzero(ft.index == drawn["index"])[0])
            names = list(s.cameras[cam].marker_names)
            for name, x, y in drawn["markers"]:
                written = ft.markers2d[row, names.index(name)]
                np.testing.assert_allclose([x, y], written / 2, atol=0.06, err_msg=name)
    assert (tmp_path / "console.png").stat().st_size > 10_000
    assert (tmp_path / "prompter.png").stat().st_size > 2_000


def test_rig_layout_shows_the_labelled_reference_frames_on_the_console_and_prompter(
    browser, tmp_path
):
    out = tmp_path / "layouts"
    cmd = [*RIG, "layout", "--config", "sim-prompted", "--seconds", "0.3", "--out", str(out)]
    rig = RigProcess(out, cmd=[*cmd, "--console", "127.0.0.1:0"])
    try:
        url = rig.wait_for(rig.err, r"console: (http://\S+\?token=\S+)").group(1)
        page = browser.new_page(viewport={"width": 1240, "height": 860})
        page.goto(url)
        prompter = browser.new_page(viewport={"width": 1240, "height": 800})
        prompter.goto(url.split("/?", 1)[0] + "/prompter")
        labelled = """(seen) => {
            if (document.getElementById('layout').dataset.phase !== 'labelled') return false;
            return ['left', 'right'].every((name) => {
                const c = document.querySelector(`#camera-${name} canvas`);
                return c && c.markers.length > 0 && c.frameIndex > (seen[name] ?? -1);
            });
        }"""
        page.wait_for_function(labelled, arg={}, timeout=WAIT_MS)
        prompter.wait_for_function(labelled, arg={}, timeout=WAIT_MS)
        assert page.text_content("#state") == "layout: labelled"
        assert "next writes the layout files" in prompter.inner_text("#layout")
        assert prompter.is_hidden("#prompt") and prompter.is_visible("#layout")
        # every marker of both reference frames with its name, on the speaker's screen too
        first = {}
        for cam in ("left", "right"):
            img, drawn = canvas_png(prompter, cam)
            assert_rings_at_markers(img, drawn, f"prompter {cam}")
            _, on_console = canvas_png(page, cam)
            assert on_console["markers"] == drawn["markers"]
            first[cam] = drawn["index"]
        prompter.screenshot(path=str(tmp_path / "prompter-layout.png"))
        if os.environ.get("VISEMECAP_DOCS_SCREENSHOTS") == "1":
            shutil.copy(tmp_path / "prompter-layout.png", DOCS / "console-layout.png")

        # redo grabs new reference frames and labels them again; next writes the files
        page.click("button[data-action=redo]")
        prompter.wait_for_function(labelled, arg=first, timeout=WAIT_MS)
        drawn = {cam: canvas_png(prompter, cam)[1] for cam in ("left", "right")}
        assert not out.exists()  # nothing written before the operator accepts
        page.click("button[data-action=next]")
        assert rig.proc.wait(timeout=60) == 0, rig.log
        # the pages' last state before the console closed: the files are written
        prompter.wait_for_function(
            "() => document.getElementById('layout').dataset.phase === 'written'",
            timeout=WAIT_MS,
        )
    finally:
        rig.close()
    # what the pages showed last is what was written: names and positions
    for cam, shown in drawn.items():
        lay = load_layout(out / f"{cam}.layout.toml")
        assert [m[0] for m in shown["markers"]] == lay.names
        xy = np.array([m[1:] for m in shown["markers"]])
        np.testing.assert_allclose(xy, lay.xy / 2, atol=0.06)
