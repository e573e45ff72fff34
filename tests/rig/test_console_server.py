"""The console's server without a browser: the token, bad requests, floods, binding, the
frame hand-over and the live messages."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import threading
import urllib.error
import urllib.request

import aiohttp
import cv2
import numpy as np
import pytest

from visemecap.rig.console.binding import ConsoleAddress, ConsoleAddressError
from visemecap.rig.console.feed import ConsoleFeed
from visemecap.rig.console.server import ConsoleServer
from visemecap.rig.console.snapshot import read_update
from visemecap.rig.takes import Cue, Operator

NAMES = ["chin", "lip_upper", "lip_lower"]


def request(url, method="GET", body=None, headers=None):
    """(status, parsed JSON or text) of one HTTP request."""
    data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            status, raw, ctype = r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        status, raw, ctype = exc.code, exc.read(), exc.headers.get("Content-Type", "")
    return status, json.loads(raw) if "json" in ctype else raw.decode(errors="replace")


@pytest.fixture
def console():
    received: list[str] = []
    feed = ConsoleFeed(on_control=received.append)
    feed.add_camera("left", 512, 384, NAMES)
    with ConsoleServer(feed, ConsoleAddress("127.0.0.1", 0), control_burst=20) as server:
        yield server, feed, received


def control(server, action="next", token=True, **kw):
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {server.token}"
    return request(
        f"{server.base_url}/api/control", "POST", kw.get("body", {"action": action}), headers
    )


def test_controls_need_the_token_and_bad_requests_change_nothing(console):
    server, _, received = console
    assert control(server, "redo", token=False)[0] == 403
    wrong = {"Authorization": "Bearer not-the-token", "Content-Type": "application/json"}
    assert request(f"{server.base_url}/api/control", "POST", {"action": "quit"}, wrong)[0] == 403
    assert (
        request(f"{server.base_url}/api/control?token=nope", "POST", {"action": "quit"})[0] == 403
    )
    for body in (b"{not json", b"[]", {"action": "explode"}, {"action": "next", "extra": 1}, {}):
        status, reply = control(server, body=body)
        assert status == 400, (body, reply)
    assert control(server, body=b"x" * 5000)[0] == 413
    assert request(f"{server.base_url}/api/control", "GET")[0] == 405
    assert request(f"{server.base_url}/nowhere")[0] == 404
    assert request(f"{server.base_url}/static/../server.py")[0] == 404
    assert received == []  # nothing above reached the operator
    assert control(server, "redo")[0] == 202
    status, _ = request(f"{server.url.replace('/?', '/api/control?')}", "POST", {"action": "skip"})
    assert status == 202
    assert received == ["redo", "skip"]
    assert request(f"{server.base_url}/api/session")[1]["control"] is False
    assert request(f"{server.url.replace('/?', '/api/session?')}")[1]["control"] is True


def test_a_flood_of_controls_is_cut_off():
    received: list[str] = []
    feed = ConsoleFeed(on_control=received.append)
    # a refill too slow to matter within the test: exactly the burst gets through
    with ConsoleServer(
        feed, ConsoleAddress("127.0.0.1", 0), control_burst=5, control_rate_hz=1e-6
    ) as server:
        statuses = [control(server, "pause")[0] for _ in range(30)]
    assert statuses == [202] * 5 + [429] * 25
    assert received == ["pause"] * 5


def test_a_foreign_host_header_is_refused(console):
    server, _, _ = console
    status, _ = request(f"{server.base_url}/api/state", headers={"Host": "evil.example:80"})
    assert status == 421
    assert request(f"{server.base_url}/api/state")[0] == 200


def test_an_ended_session_takes_no_controls(console):
    server, feed, received = console
    feed.end("finished")
    assert control(server, "next")[0] == 409
    assert received == []


def test_binding_rules_and_a_taken_port():
    assert ConsoleAddress.parse("127.0.0.1:8765") == ConsoleAddress("127.0.0.1", 8765)
    assert ConsoleAddress.parse("[::1]:9000") == ConsoleAddress("::1", 9000)
    assert ConsoleAddress.parse("localhost:0").port == 0
    for bad in ("8765", "127.0.0.1:http", "127.0.0.1:70000", ":80"):
        with pytest.raises(ConsoleAddressError):
            ConsoleAddress.parse(bad)
    with pytest.raises(ConsoleAddressError, match="--console-bind"):
        ConsoleAddress.parse("0.0.0.0:8765")
    assert ConsoleAddress.parse("0.0.0.0:8765", allow_remote=True).host == "0.0.0.0"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        feed = ConsoleFeed()
        with ConsoleServer(feed, ConsoleAddress("127.0.0.1", port)) as server:
            assert server.port not in (None, port)
            assert request(f"{server.base_url}/api/state")[0] == 200
            assert f":{server.port}/?token={server.token}" in server.url


def test_offer_frame_keeps_only_the_latest_downscaled_preview():
    feed = ConsoleFeed(rate_hz=1e6)  # every frame is due
    feed.add_camera("left", 512, 384, NAMES)
    img = np.arange(384 * 512, dtype=np.uint32).reshape(384, 512).astype(np.uint8)
    markers = np.array([[100.0, 50.0], [np.nan, np.nan], [300.0, 200.0]], np.float32)
    for i in range(3):
        feed.offer_frame("left", i, 1000 + i, img, markers, 10.0 + i)
    p = feed.cameras["left"].latest
    assert p.index == 2 and p.image.shape == (192, 256)
    np.testing.assert_array_equal(p.image, img[::2, ::2])
    img[:] = 0  # the ring slot is reused: the preview was a copy
    assert p.image.any()
    np.testing.assert_allclose(p.markers[0], [50.0, 25.0])
    slow = ConsoleFeed(rate_hz=0.001)
    slow.add_camera("left", 512, 384, NAMES)
    for i in range(5):
        slow.offer_frame("left", i, i, img, markers, 1.0)
    assert slow.cameras["left"].latest.index == 0  # not due again: later frames dropped


def test_live_messages_carry_state_and_frames_with_their_markers(console):
    server, feed, _ = console
    feed.show(Cue("count-in", "taNat", 3, 10, "vcv-aNa-r01-a1", "vcv", "aNa", 1, count=2))
    img = np.full((384, 512), 90, np.uint8)
    cv2.circle(img, (100, 50), 6, 250, -1)
    markers = np.array([[100.0, 50.0], [np.nan, np.nan], [300.0, 200.0]], np.float32)
    feed.offer_frame("left", 7, 123, img, markers, 40.0)

    async def listen():
        async with aiohttp.ClientSession() as s:
            async with s.ws_connect(f"{server.base_url}/ws") as ws:
                state = frame = None
                while state is None or frame is None:
                    msg = await asyncio.wait_for(ws.receive(), 10)
                    if msg.type == aiohttp.WSMsgType.TEXT:
                        state = json.loads(msg.data)
                    elif msg.type == aiohttp.WSMsgType.BINARY:  # the state and the frame together
                        state, (frame,) = read_update(msg.data)
                return state, frame

    state, frame = asyncio.run(listen())
    assert state["cue"]["prompt"] == "taNat" and state["cue"]["count"] == 2
    assert state["cameras"][0]["missing"] == ["lip_upper"]
    n = struct.unpack(">I", frame[:4])[0]
    header = json.loads(frame[4 : 4 + n])
    assert header["camera"] == "left" and header["index"] == 7
    assert [m[0] for m in header["markers"]] == ["chin", "lip_lower"]
    assert header["markers"][0][1:] == [50.0, 25.0]
    jpeg = cv2.imdecode(np.frombuffer(frame[4 + n :], np.uint8), cv2.IMREAD_GRAYSCALE)
    assert jpeg.shape == (192, 256)
    assert jpeg[25, 50] > 200 and abs(int(jpeg[150, 200]) - 90) < 8


def test_operator_push_has_the_meaning_of_the_keys():
    op = Operator(None)
    for action in ("redo", "skip", "pause", "next", "quit"):
        op.push(action)
    assert [op.get(0) for _ in range(5)] == ["redo", "skip", "pause", "next", "quit"]
    with pytest.raises(ValueError):
        op.push("r")


def test_a_page_that_reads_slowly_does_not_hold_up_the_others(console):
    """Two sockets, one never read: the other still gets fresh frames, and the server keeps
    no queue of frames for the stalled one (it sends the latest when there is room)."""
    server, feed, _ = console
    img = np.random.default_rng(0).integers(0, 255, (384, 512), np.uint8)  # poorly compressible
    stop = threading.Event()

    def camera():
        i = 0
        while not stop.is_set():
            feed.offer_frame("left", i, i, img, np.zeros((3, 2), np.float32), 0.0)
            i += 1
            stop.wait(0.005)

    t = threading.Thread(target=camera, daemon=True)
    t.start()

    async def run():
        async with aiohttp.ClientSession() as s:
            stalled = await s.ws_connect(f"{server.base_url}/ws")  # never read
            async with s.ws_connect(f"{server.base_url}/ws") as ws:
                seen = set()
                while len(seen) < 10:
                    msg = await asyncio.wait_for(ws.receive(), 10)
                    if msg.type == aiohttp.WSMsgType.BINARY:
                        (frame,) = read_update(msg.data)[1]
                        n = struct.unpack(">I", frame[:4])[0]
                        seen.add(json.loads(frame[4 : 4 + n])["index"])
            await stalled.close()
            return seen

    try:
        assert len(asyncio.run(run())) == 10
    finally:
        stop.set()
        t.join()


def test_rig_record_refuses_a_remote_console_without_console_bind(tmp_path, capsys):
    from visemecap.rig.cli import main

    out = tmp_path / "s.h5"
    code = main(["record", "--config", "sim", "--out", str(out), "--console", "0.0.0.0:8765"])
    assert code == 2
    assert "--console-bind" in capsys.readouterr().err
    assert not out.exists()  # refused before anything was opened


def test_the_led_shows_a_flash_that_fell_between_two_previews():
    from visemecap.rig.console.snapshot import led_lit

    feed = ConsoleFeed(rate_hz=1e-3)  # one preview, then only when forced below
    feed.add_camera("left", 64, 48, NAMES)
    cam = feed.cameras["left"]
    img = np.zeros((48, 64), np.uint8)
    mk = np.zeros((3, 2), np.float32)

    def preview_after(levels):
        cam._due_ns = 10**30  # not due while these frames arrive
        for i, level in enumerate(levels):
            feed.offer_frame("left", i, i, img, mk, level)
        cam._due_ns = 0  # the next frame is due
        feed.offer_frame("left", 99, 99, img, mk, 10.0)
        return led_lit(cam, cam.latest)

    assert preview_after([10.0, 11.0]) is None  # no contrast seen yet: unknown
    assert preview_after([10.0, 180.0, 12.0]) is True  # the flash was between previews
    assert preview_after([10.0, 12.0]) is False


def test_previews_of_every_camera_are_taken_at_the_same_instants(monkeypatch):
    """The cameras' previews are due on one grid of instants, so the previews of one instant
    reach a page in one update, whatever the phase of each camera's frames."""
    import visemecap.rig.console.feed as feed_module

    clock = [0]
    monkeypatch.setattr(feed_module.time, "monotonic_ns", lambda: clock[0])
    feed = ConsoleFeed(rate_hz=10.0, started_ns=0)  # a preview every 100 ms from 0
    for name in ("left", "right"):
        feed.add_camera(name, 64, 48, NAMES)
    img, mk = np.zeros((48, 64), np.uint8), np.zeros((3, 2), np.float32)
    taken = {"left": [], "right": []}  # host times (ns) of the frames taken as previews
    # 300 fps cameras; the right one starts 151.7 ms after the left one
    frame_ns = 3_333_333
    for name, start_ns in (("left", 0), ("right", 151_700_000)):
        for i in range(150):
            clock[0] = start_ns + i * frame_ns
            feed.offer_frame(name, i, clock[0], img, mk, 0.0)
            if feed.cameras[name].latest.index == i:
                taken[name].append(clock[0])
    # after its first preview, each camera takes its first frame after 200, 300, 400 ms
    left, right = np.array(taken["left"][2:5]), np.array(taken["right"][1:4])
    grid = 100_000_000 * np.arange(2, 5)
    assert len(left) == len(right) == 3
    assert np.all((left >= grid) & (left < grid + frame_ns))
    assert np.all((right >= grid) & (right < grid + frame_ns))


def test_an_update_message_carries_the_state_and_every_frame():
    from visemecap.rig.console.snapshot import update_message

    state, frames = read_update(update_message('{"beats": 3}', [b"\x00\x01", b"xyz"]))
    assert state == {"beats": 3} and frames == [b"\x00\x01", b"xyz"]
    assert read_update(update_message(None, [b"f"])) == (None, [b"f"])
