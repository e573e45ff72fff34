"""Rig frame path: two virtual 512x384 8-bit cameras at 300 fps, 29 markers each.

Each camera has a capture worker process (rendering the virtual camera, tracking its markers)
handing frames over a shared-memory ring to this process, which writes the 2D markers (and
optionally the raw frames) to a real raw session file (:mod:`rig.session_file`).

Figures (one line each):
1. capacity: frames fed as fast as the pipeline takes them (pre-rendered frames replayed,
   so the renderer's cost is not counted), tracking + 2D writing, as a multiple of real time
   (goal >= 4x);
2. a real-time run (default 60 s): dropped frames (goal 0) and frame-to-disk latency
   (frame timestamp to the flush of the file that holds its row; goal p99 < 100 ms). The
   frames are rendered before the run (4.8 s of them, replayed in a cycle at 300 fps, LED on
   the beats): the renderer's CPU would otherwise compete with the pipeline, where a real
   camera costs the host nothing;
3. tracking in that run against the virtual cameras' truth (centroid RMSE, identity swaps);
4. the LED sync check in that run (latency found vs the simulated one; onset error vs the
   true beat times);
5. the same real-time run with the raw frames stored (goal: zero drops at 2 x 300 fps), then
   again with the machine loaded by other work (``--loaded-by N`` busy processes in a session
   of their own). Every real-time run also prints what the VM's host took from it (steal)
   and the late wake-ups of an independent SCHED_FIFO sleeper: frames the host's stalls cost
   are told from the rig's own;
6. capacity with the operator console serving 0 and 2 connected consoles, measured in the
   same run (rounds of capacity runs in rotating order, medians; goal: at most 10 % less with
   2). The frames go to the console as the daemon hands them over
   (:class:`visemecap.rig.console.feed.ConsoleFeed`). The 2 consoles are WebSocket clients in
   another process that read every update (what the rig itself spends), then two windows of
   a headless Debian Chromium with no automation attached while they run
   (:class:`visemecap.rig.console.browser.PlainChromium`) that draw them on the same machine
   (what the rig and the browsers spend together; skipped without chromium), started as an
   operator's browser runs (a session of its own, unprivileged), and the same started by
   root in the rig's session (Chromium then raises its display threads to nice -8); and a
   real-time run with 2 operator's Chromium consoles: frames dropped (goal 0) and the
   previews each page drew per camera and second (goal >= 10);
7. capacity with every frame encoded to lossless video against encoding off (rounds of
   rotating order), then a real-time run with encoding on: frames lost, and where (the
   virtual driver's buffers or the capture ring), frames left out of the video. The frame
   loop here raises its priority as the daemon's camera threads do (``rig.ring.CAPTURE_NICE``).

Run: ``.venv/bin/python benchmarks/rig_throughput.py [--seconds 60] [--capacity-seconds 10]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from visemecap.rig.cameras.v4l2 import DEFAULT_BUFFERS  # noqa: E402
from visemecap.rig.console.binding import ConsoleAddress  # noqa: E402
from visemecap.rig.console.browser import (  # noqa: E402
    PlainChromium,
    browser_missing,
    process_tree_cpu_s,
)
from visemecap.rig.console.feed import ConsoleFeed  # noqa: E402
from visemecap.rig.console.server import ConsoleServer  # noqa: E402
from visemecap.rig.console.snapshot import read_update  # noqa: E402
from visemecap.rig.frames import open_source  # noqa: E402
from visemecap.rig.host_stalls import StallWitness  # noqa: E402
from visemecap.rig.ring import (  # noqa: E402
    CAPTURE_NICE,
    CapturedFrame,
    CaptureEvent,
    CaptureWorker,
    raise_priority,
    session_priority,
    set_priority,
)
from visemecap.rig.session_file import RawSession, RawSessionWriter, SessionMetadata, TakeStart  # noqa: E402
from visemecap.rig.sync_check import sync_offset  # noqa: E402
from visemecap.rig.tracking.led import flash_onsets  # noqa: E402

CAMERAS = ("left", "right")
FPS = 300.0
BUFFERS_MS = 1e3 * DEFAULT_BUFFERS / FPS  # what the virtual driver holds for a late reader
MAX_BACKLOG_BYTES = 2 << 30  # raw frames waiting for the disk; beyond this they are dropped
REPLAY_FRAMES = 1440  # 4.8 s at 300 fps: two 2.4 s utterances, whole beats at 100 spm


@contextlib.contextmanager
def background_load(n: int):
    """``n`` CPU-bound processes (NumPy matrix products, one thread each) in a session of
    their own at nice 0, as another user's build on the rig machine, for the ``with``
    block."""
    busy = (
        "import numpy as np\n"
        "a = np.random.default_rng(0).random((300, 300))\n"
        "while True:\n"
        "    a = a @ a\n"
        "    a /= a.max()\n"
    )
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    procs = [
        subprocess.Popen([sys.executable, "-c", busy], start_new_session=True, env=env)
        for _ in range(n)
    ]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def run(*args, **kw) -> dict:
    """:func:`_run` with the session's scheduling group raised, as the daemon has it."""
    with session_priority():
        return _run(*args, **kw)


def _run(
    out: Path,
    seconds: float,
    pace: str,
    store_frames: bool,
    prerender: int = 0,
    loop: str = "pingpong",
    flush_every_s: float = 0.03,
    batch_every_s: float = 0.01,
    lead_s: float = 6.0,
    n_slots: int = 256,
    console: ConsoleFeed | None = None,
    video: str | None = None,
) -> dict:
    """One recording of both cameras into ``out``; returns counts and timings. Frames are
    offered to ``console`` as the daemon does."""
    # both cameras share the scene clock (and so the beats); it starts once they are ready
    t0_ns = time.monotonic_ns() + int(lead_s * 1e9)
    workers, truth_paths = {}, {}
    for name in CAMERAS:
        uri = f"sim:speaker?camera={name}&pace={pace}"
        if prerender:
            uri += f"&prerender={prerender}&loop={loop}"
        truth_paths[name] = out.with_suffix(f".{name}.truth.npz")
        opts = {"t0_ns": t0_ns, "truth_path": str(truth_paths[name]), "preload_s": seconds + 5}
        cfg = open_source(uri, name, **opts).tracking_config()
        # fork: the workers start with this process's imports (spawn re-imports SciPy & co.)
        workers[name] = (
            CaptureWorker(
                uri,
                name,
                options=opts,
                tracking=cfg,
                n_slots=n_slots,
                read_timeout_s=0.5,
                start_method="fork",
                nice=CAPTURE_NICE,  # as the daemon runs a live camera's worker
            ),
            cfg,
        )
    meta = SessionMetadata("bench", "synthetic-female", 100, "", "bench", True)
    w = RawSessionWriter.create(out, meta, flush_interval_s=3600.0, fsync=False)
    for name, (cw, cfg) in workers.items():
        w.add_camera(name, cw.uri, cw.width, cw.height, FPS, cfg.marker_names, store_frames)
        if console is not None:
            console.add_camera(name, cw.width, cw.height, cfg.marker_names)
    # as the daemon's camera and writer threads: the frame path ahead of other work (the
    # writer thread started below inherits this thread's priority)
    nice0 = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    raise_priority()
    recorders = start_video(out, video, workers) if video else {}
    for cw, _ in workers.values():
        cw.start()
    w.begin_take(TakeStart("t1", "bench", "bench", 0, 100, "vcv", ("a",), t0_ns))
    # the writer runs in its own thread (h5py releases the GIL while HDF5 writes), so a slow
    # disk holds up the writer, not the release of ring slots; its queue is bounded in bytes
    write_q: queue.Queue = queue.Queue()
    backlog = {"bytes": 0}
    latencies: list[np.ndarray] = []
    writer_error: list[BaseException] = []

    def writer():
        unflushed: list[np.ndarray] = []
        last_flush = time.monotonic()
        try:
            while True:
                try:
                    job = write_q.get(timeout=flush_every_s)
                except queue.Empty:
                    job = ()
                if job is None:
                    break
                if job and job[0] == "drop":
                    w.add_drop(*job[1:])
                elif job:
                    name, cols, imgs, nbytes = job
                    w.append_frames(name, *cols)
                    if imgs is not None:
                        w.append_images(name, *imgs)
                    unflushed.append(cols[1])
                    backlog["bytes"] -= nbytes
                if unflushed and time.monotonic() - last_flush >= flush_every_s:
                    w.flush()
                    done = time.monotonic_ns()
                    latencies.extend(done - h for h in unflushed)
                    unflushed.clear()
                    last_flush = time.monotonic()
            w.flush()
            done = time.monotonic_ns()
            latencies.extend(done - h for h in unflushed)
        except BaseException as exc:  # reported by the main thread
            writer_error.append(exc)

    wt = threading.Thread(target=writer, name="writer", daemon=True)
    wt.start()
    pending = {n: [] for n in CAMERAS}
    counts = {n: 0 for n in CAMERAS}
    drops = {n: 0 for n in CAMERAS}
    raw_skipped = {n: 0 for n in CAMERAS}
    video_lost = {n: 0 for n in CAMERAS}
    lost_in = {"ring": 0}  # frames a full capture ring dropped (the others: the driver)
    last_index = {n: None for n in CAMERAS}
    end_ns = t0_ns + int(seconds * 1e9) if pace == "realtime" else None
    started = None
    last_batch = time.monotonic()
    stop = False
    while not stop:
        if writer_error:
            raise writer_error[0]
        got = False
        for name, (cw, _) in workers.items():
            for _ in range(64):
                item = cw.get(timeout_s=0)
                if item is None:
                    break
                got = True
                if isinstance(item, CapturedFrame):
                    r = item.record
                    if started is None:
                        started = time.monotonic()
                        cpu0 = time.process_time()
                    # copy out of the ring: the writer keeps references until it writes
                    keep_image = store_frames and backlog["bytes"] < MAX_BACKLOG_BYTES
                    pending[name].append(
                        (
                            r.index,
                            r.host_ns,
                            r.sequence,
                            r.flags,
                            item.markers2d.copy(),
                            item.led,
                            r.image.copy() if keep_image else None,
                        )
                    )
                    if console is not None:
                        console.offer_frame(
                            name, r.index, r.host_ns, r.image, item.markers2d, item.led
                        )
                    if name in recorders:
                        video_lost[name] += offer_video(recorders[name], r.image, pace)
                    cw.release()
                    if store_frames and not keep_image:
                        drops[name] += 1  # raw frame not kept (disk behind): counted, not hidden
                        raw_skipped[name] += 1
                    # the virtual driver numbers every frame it exposed: a jump is a loss
                    if last_index[name] is not None and r.index > last_index[name] + 1:
                        drops[name] += r.index - last_index[name] - 1
                    last_index[name] = r.index
                    if end_ns is not None and r.host_ns >= end_ns:
                        stop = True
                elif isinstance(item, CaptureEvent):
                    if item.kind == "drop":
                        # counted in the jump of the frame index that follows
                        lost_in["ring"] += item.count
                        write_q.put(
                            ("drop", name, item.index, item.host_ns, item.count, item.reason)
                        )
                    elif item.kind in ("disconnect", "end"):
                        raise RuntimeError(f"{name}: {item.kind}: {item.message}")
        now = time.monotonic()
        if now - last_batch >= batch_every_s:
            for name, rows in pending.items():
                if not rows:
                    continue
                cols = list(zip(*rows))
                arrays = (
                    np.array(cols[0], np.int64),
                    np.array(cols[1], np.int64),
                    np.array([-1 if q is None else q for q in cols[2]], np.int64),
                    np.array(cols[3], np.uint32),
                    np.stack(cols[4]),
                    np.array(cols[5], np.float32),
                )
                imgs = None
                with_img = [x for x in rows if x[6] is not None]
                if with_img:  # raw frames: a separate table, written beside the 2D rows
                    imgs = (
                        np.array([x[0] for x in with_img], np.int64),
                        np.array([x[1] for x in with_img], np.int64),
                        np.stack([x[6] for x in with_img]),
                    )
                nbytes = 0 if imgs is None else imgs[2].nbytes
                backlog["bytes"] += nbytes
                write_q.put((name, arrays, imgs, nbytes))
                counts[name] += len(rows)
                rows.clear()
            last_batch = now
        if pace == "fast" and started is not None and now - started >= seconds:
            stop = True
        if not got:
            time.sleep(0.001)
    elapsed = time.monotonic() - (started or time.monotonic())
    main_cpu = time.process_time() - cpu0 if started is not None else 0.0
    for cw, _ in workers.values():
        cw.stop()
    video_cpu_s, video_bytes = stop_video(recorders)
    write_q.put(None)
    wt.join()
    set_priority(nice0)
    if writer_error:
        raise writer_error[0]
    w.end_take("t1", "complete", time.monotonic_ns())
    lost_in["driver"] = sum(drops.values()) - sum(raw_skipped.values()) - lost_in["ring"]
    w.close()
    worker_cpu = sum(cw.cpu_s or 0.0 for cw, _ in workers.values())
    worker_frames = sum(cw.frames_written for cw, _ in workers.values())
    lat = np.concatenate(latencies) if latencies else np.zeros(1)
    return {
        "counts": counts,
        "drops": drops,
        "raw_skipped": raw_skipped,
        "elapsed": elapsed,
        "latency_ns": lat,
        "main_cpu_s": main_cpu,
        "worker_cpu_s": worker_cpu,
        "worker_frames": worker_frames,
        "truth": truth_paths,
        "t0_ns": t0_ns,
        "bytes": out.stat().st_size,
        "video_lost": video_lost,
        "lost_in": lost_in,
        "nice": {name: cw.nice for name, (cw, _) in workers.items()},
        "video_cpu_s": video_cpu_s,
        "video_bytes": video_bytes,
    }


def start_video(out: Path, codec_name: str, workers: dict) -> dict:
    """One lossless video recorder per camera (as the daemon's camera threads have), each
    writing one file beside ``out``; started (encoder processes ready) before the frames."""
    from visemecap.rig.video import VideoRecorder

    recorders = {}
    for name, (cw, _) in workers.items():
        rec = VideoRecorder(name, codec_name, cw.width, cw.height, FPS, n_slots=300, fsync=False)
        rec.start()
        rec.open_file(out.with_name(f"{out.stem}.{name}{rec.codec.suffix}"))
        rec.bench_cpu0 = _process_cpu_s(rec._proc.pid)  # not counting the process's start
        recorders[name] = rec
    return recorders


def _process_cpu_s(pid: int) -> float:
    import psutil

    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def offer_video(rec, image, pace: str) -> int:
    """Hand a frame to a video recorder; 1 when it was left out. Live (``realtime``) as the
    daemon does: never wait. Fed as fast as taken (``fast``): wait for the encoder, so the
    capacity counts every frame encoded."""
    while not rec.offer(image):
        if pace == "realtime":
            return 1
        time.sleep(0.002)  # the encoder has its ring of frames to go: do not take its CPU
    return 0


def stop_video(recorders: dict) -> tuple[float, int]:
    """Finish the videos; (CPU seconds of the encoder processes, bytes written)."""
    cpu, size = 0.0, 0
    for rec in recorders.values():
        rec.close_file()
        while not rec.poll() and rec.alive:  # the encoder drained its ring, closed the file
            time.sleep(0.01)
        cpu += _process_cpu_s(rec._proc.pid) - rec.bench_cpu0
        rec.stop()
        size += sum(Path(m[1]).stat().st_size for m in rec.messages if m[0] == "closed")
    return cpu, size


def tracking_vs_truth(out: Path, res: dict) -> dict:
    """Compare the written 2D markers with the virtual cameras' truth."""
    errs, swaps, missing, total = [], 0, 0, 0
    sync = {}
    from visemecap.simulators.virtual_camera import SpeakerScene

    beats_s = SpeakerScene(seed=0).beats_between(0, 10_000)
    with RawSession.open(out) as s:
        for name in CAMERAS:
            ft = s.frames(name)
            truth = np.load(res["truth"][name])
            pos = {k: i for i, k in enumerate(truth["index"])}
            rows = np.array([pos.get(k, -1) for k in ft.index])
            ok = rows >= 0
            xy = ft.markers2d[ok]
            txy = truth["xy"][rows[ok]]
            vis = truth["visible"][rows[ok]]
            e = np.linalg.norm(xy - txy, axis=2)
            seen = np.isfinite(e)
            errs.append(e[seen & (e < 2.0)])
            swaps += int((e[seen] >= 2.0).sum())
            missing += int((vis & ~seen).sum())
            total += int(vis.sum())
            beats_ns = res["t0_ns"] + np.round(beats_s * 1e9).astype(np.int64)
            beats_ns = beats_ns[
                (beats_ns > ft.host_ns[0] + 50_000_000) & (beats_ns < ft.host_ns[-1])
            ]
            r = sync_offset(name, ft.host_ns, ft.led, beats_ns, exposure_s=0.003)
            onsets = flash_onsets(ft.host_ns, ft.led, exposure_s=0.003).onset_ns - 1_500_000
            d = (
                np.abs(onsets[:, None] - beats_ns[None]).min(axis=1)
                if len(onsets)
                else np.array([np.inf])
            )
            sync[name] = (r, float(d.max() / (1e9 / FPS)), len(onsets), len(beats_ns))
    e = np.concatenate(errs)
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "swaps": swaps,
        "missing": missing / max(total, 1),
        "sync": sync,
    }


def console_clients(url: str, n: int, kind: str) -> None:
    """(Runs in its own process.) Keep ``n`` consoles open on ``url`` until stdin closes;
    print 'ready' once each is live (has a state update), then as JSON the frames each
    received (websocket) or drew (chromium) and the CPU seconds this process and its children
    (the browser) spent in between."""

    def cpu_s() -> float:
        return process_tree_cpu_s(os.getpid())

    if kind.startswith("chromium"):
        # no automation attached while the pages run (Playwright would subscribe to every
        # WebSocket message): the browser costs what it costs an operator; "chromium-root" is
        # the browser as root starts it (its display threads raised to nice -8)
        with PlainChromium([url] * n, as_operator=kind == "chromium") as b:
            end = time.monotonic() + 60
            while sum(x is not None for x in b.evaluate("document.body.dataset.state")) < n:
                if time.monotonic() > end:
                    raise RuntimeError("the console pages did not go live within 60 s")
                time.sleep(0.2)
            print("ready", flush=True)
            cpu0, t0 = cpu_s(), time.monotonic()
            sys.stdin.read()
            frames = b.evaluate("window.framesDrawn || 0")
            cpu, wall = cpu_s() - cpu0, time.monotonic() - t0
    else:
        import asyncio

        import aiohttp

        async def main():
            states, frames = [0] * n, [0] * n

            async def one(k, s):
                async with s.ws_connect(url.split("/?")[0].replace("http", "ws", 1) + "/ws") as ws:
                    async for msg in ws:
                        if msg.type == aiohttp.WSMsgType.BINARY:  # an update with frames
                            frames[k] += len(read_update(msg.data)[1])
                        else:
                            states[k] += 1

            async with aiohttp.ClientSession() as s:
                tasks = [asyncio.create_task(one(k, s)) for k in range(n)]
                while min(states) < 1:
                    await asyncio.sleep(0.05)
                print("ready", flush=True)
                cpu0, t0 = cpu_s(), time.monotonic()
                await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
                for t in tasks:
                    t.cancel()
                return list(frames), cpu_s() - cpu0, time.monotonic() - t0

        frames, cpu, wall = asyncio.run(main())
    print(json.dumps({"frames": frames, "cpu_s": cpu, "wall_s": wall}), flush=True)


CONSOLE_SETUPS = (("none", 0), ("websocket", 2), ("chromium", 2), ("chromium-root", 2))


class ConnectedConsoles:
    """``n`` consoles of ``kind`` (see :func:`console_clients`) on ``url`` in a process of
    their own, connected and live once the ``with`` block starts; :attr:`reply` (frames each
    received or drew, the process's CPU seconds and wall time) once it ends. ``n = 0``: none."""

    def __init__(self, url: str, kind: str, n: int):
        self.url, self.kind, self.n = url, kind, n
        self.client: subprocess.Popen | None = None
        self.reply: dict | None = None

    def __enter__(self) -> ConnectedConsoles:
        if self.n:
            self.client = subprocess.Popen(
                [sys.executable, __file__, "--console-client", self.url]
                + ["--client-kind", self.kind, "--clients", str(self.n)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            line = self.client.stdout.readline().strip()
            if line != "ready":
                self.client.kill()
                raise RuntimeError(f"console clients did not start: {line!r}")
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            got, _ = self.client.communicate("", timeout=60)
            if exc[0] is None:
                if not got.strip():
                    raise RuntimeError(
                        f"the {self.kind} console clients ended without their figures "
                        f"(exit code {self.client.returncode}; their error is above)"
                    )
                self.reply = json.loads(got.strip().splitlines()[-1])


def capacity_with_consoles(
    tmp: Path, seconds: float, rounds: int, setups=CONSOLE_SETUPS, settle_s: float = 2.0
) -> dict:
    """Capacity (frames/s) with the console serving each of ``setups`` (client kind, number
    of consoles), ``rounds`` times, the order rotated every round so a drift in the machine's
    load hits every setup alike; each run starts after ``settle_s`` of quiet (the previous
    run's workers gone, the clients connected and live)."""
    rates = {s: [] for s in setups}
    shown = {s: [] for s in setups}  # frames/s each console received or drew
    server_cores = {s: [] for s in setups}  # CPU of the console's server thread, in cores
    client_cores = {s: [] for s in setups}  # CPU of the consoles' process (and browser)
    for k in range(rounds):
        order = setups[k % len(setups) :] + setups[: k % len(setups)]
        for kind, n_consoles in order:
            feed = ConsoleFeed()
            out = tmp / f"console-{k}-{kind}.h5"
            with ConsoleServer(feed, ConsoleAddress("127.0.0.1", 0)) as server:
                with ConnectedConsoles(server.url, kind, n_consoles) as consoles:
                    time.sleep(settle_s)
                    cpu0, t0 = thread_cpu_s(server._thread.native_id), time.monotonic()
                    res = run(out, seconds, "fast", False, prerender=600, console=feed)
                server_cores[kind, n_consoles].append(
                    (thread_cpu_s(server._thread.native_id) - cpu0) / (time.monotonic() - t0)
                )
                n = sum(res["counts"].values())
                if (reply := consoles.reply) is not None:
                    shown[kind, n_consoles].append([f / res["elapsed"] for f in reply["frames"]])
                    client_cores[kind, n_consoles].append(reply["cpu_s"] / reply["wall_s"])
            rates[kind, n_consoles].append(n / res["elapsed"])
            out.unlink()
    return {"rates": rates, "shown": shown, "server": server_cores, "clients": client_cores}


def realtime_with_consoles(tmp: Path, seconds: float, live: dict) -> str:
    """A real-time run (the rate a recording runs at) with 2 Chromium consoles started as an
    operator's browser runs: frames dropped and the previews each page drew, as one line."""
    feed = ConsoleFeed()
    with ConsoleServer(feed, ConsoleAddress("127.0.0.1", 0)) as server:
        with ConnectedConsoles(server.url, "chromium", 2) as consoles:
            res = run(tmp / "rt-consoles.h5", seconds, "realtime", False, console=feed, **live)
    (tmp / "rt-consoles.h5").unlink()
    n = sum(res["counts"].values())
    drawn = [f / res["elapsed"] / len(CAMERAS) for f in consoles.reply["frames"]]
    return (
        f"real time {seconds:.0f} s with 2 Chromium consoles (started as an operator's browser "
        f"runs): {sum(res['drops'].values())} dropped of {n} frames (goal 0); previews drawn "
        f"per camera and second: {', '.join(f'{d:.1f}' for d in drawn)} (one per page; goal "
        f">= 10); the consoles' process used "
        f"{100 * consoles.reply['cpu_s'] / consoles.reply['wall_s']:.1f} % of a core; load "
        f"average {os.getloadavg()[0]:.1f}"
    )


VIDEO_SETUPS = (None, "ffvhuff", "ffv1")


def _idle_cores(ms_per_frame: list[float]) -> str:
    """What the measured CPU per frame (median) gives on 2 otherwise idle cores."""
    ms = float(np.median(ms_per_frame))
    rate = 2 / (ms * 1e-3)
    return (
        f"; CPU per frame {ms:.2f} ms (tracking + writer + encoder): on 2 otherwise idle cores "
        f"{rate:.0f} frames/s = {rate / (2 * FPS):.1f}x real time"
    )


def video_figures(tmp: Path, args) -> None:
    """Capacity with tracking and lossless video encoding on (each codec) against encoding
    off, in rounds of rotating order (medians, ratios in the same round), then a real-time
    run with encoding on (the shipped real-rig codec): frames lost and left out of the
    video."""
    rates = {v: [] for v in VIDEO_SETUPS}
    enc_ms = {v: [] for v in VIDEO_SETUPS}
    cpu_ms = {v: [] for v in VIDEO_SETUPS}  # all CPU per frame: tracking, writer, encoder
    load0 = os.getloadavg()[0]
    for k in range(args.video_rounds):
        order = VIDEO_SETUPS[k % 3 :] + VIDEO_SETUPS[: k % 3]
        for v in order:
            out = tmp / f"video-{k}-{v}.h5"
            res = run(out, args.capacity_seconds, "fast", False, prerender=600, video=v)
            n = sum(res["counts"].values())
            rates[v].append(n / res["elapsed"])
            enc_ms[v].append(1e3 * res["video_cpu_s"] / max(n, 1))
            track_ms = 1e3 * res["worker_cpu_s"] / max(res["worker_frames"], 1)
            cpu_ms[v].append(track_ms + 1e3 * (res["main_cpu_s"] + res["video_cpu_s"]) / max(n, 1))
            for f in tmp.glob(f"video-{k}-*"):
                f.unlink()
    base = np.array(rates[None])
    print(
        f"capacity, tracking on, video encoding off: {np.median(base):.0f} frames/s = "
        f"{np.median(base) / (2 * FPS):.1f}x real time (median of {len(base)} runs of "
        f"{args.capacity_seconds:g} s; runs {', '.join(f'{x / (2 * FPS):.1f}x' for x in base)}; "
        f"should not be lower than without video support: 4.5x on a quiet machine)"
        + _idle_cores(cpu_ms[None])
    )
    for v in VIDEO_SETUPS[1:]:
        r = np.array(rates[v])
        print(
            f"capacity, tracking on, every frame encoded ({v}, lossless, own process per "
            f"camera): {np.median(r):.0f} frames/s = {np.median(r) / (2 * FPS):.1f}x real time "
            f"(goal >= 2x; runs {', '.join(f'{x / (2 * FPS):.1f}x' for x in r)}); ratio to "
            f"encoding off median {np.median(r / base):.3f}; encoder CPU "
            f"{np.median(enc_ms[v]):.2f} ms/frame; load average {load0:.1f} at start, "
            f"{os.getloadavg()[0]:.1f} now on {os.cpu_count()} cores" + _idle_cores(cpu_ms[v])
        )
    live = dict(prerender=REPLAY_FRAMES, loop="cycle", lead_s=15.0)
    load0 = os.getloadavg()[0]
    with StallWitness() as host:
        rt = run(tmp / "video-rt.h5", args.seconds, "realtime", False, video="ffvhuff", **live)
    n = sum(rt["counts"].values())
    print(
        f"real time {args.seconds:.0f} s with tracking and video encoding (ffvhuff): "
        f"{sum(rt['drops'].values())} frames lost of {n} (goal 0), "
        f"{sum(rt['video_lost'].values())} left out of the video (goal 0); lost in the "
        f"camera driver's buffers {rt['lost_in']['driver']}, in the capture ring "
        f"{rt['lost_in']['ring']}; capture workers at nice {max(rt['nice'].values())}; video "
        f"{rt['video_bytes'] / 1e6 / max(rt['elapsed'], 1e-9):.1f} MB/s, encoder CPU "
        f"{1e3 * rt['video_cpu_s'] / max(n, 1):.2f} ms/frame; load average {load0:.1f} at "
        f"start, {os.getloadavg()[0]:.1f} at end on {os.cpu_count()} cores; "
        + host.stalls(*_window(rt, args.seconds)).summary(BUFFERS_MS)
    )


def raw_frames_run(out: Path, seconds: float, live: dict, loaded_by: int = 0):
    """The real-time run with raw frames stored (2 s rings: writing 118 MB/s, the page cache's
    writeback now and then holds a flush for a good part of a second), beside ``loaded_by``
    busy processes of another session: the run's results (with ``load_at_end``), its
    frame-to-disk latencies (ms) and the host's stalls over it as a line."""
    with background_load(loaded_by), StallWitness() as host:
        fr = run(out, seconds, "realtime", True, n_slots=600, **live)
        fr["load_at_end"] = os.getloadavg()[0]
    return fr, fr["latency_ns"] / 1e6, host.stalls(*_window(fr, seconds)).summary(BUFFERS_MS)


def _window(res: dict, seconds: float) -> tuple[int, int]:
    """Host times (ns) of a real-time run's first and last frame."""
    return res["t0_ns"], res["t0_ns"] + int(seconds * 1e9)


@contextlib.contextmanager
def tracking_implementation(kind: str):
    """The capture workers track with the compiled loops (``compiled``, the rig's) or with the
    vectorised NumPy implementation they replaced (``vectorised``, kept in
    ``tests/rig/vectorised_tracking.py``; same bits). The workers are forked, so they inherit
    the swap."""
    from tests.rig.vectorised_tracking import VectorisedTracker, vectorised_detect_markers
    from visemecap.rig.tracking import pipeline

    saved = pipeline.detect_markers, pipeline.MarkerTracker
    if kind == "vectorised":
        pipeline.detect_markers, pipeline.MarkerTracker = (
            vectorised_detect_markers,
            VectorisedTracker,
        )
    try:
        yield
    finally:
        pipeline.detect_markers, pipeline.MarkerTracker = saved


def per_frame_us(kind: str, cfg, frames) -> float:
    """Tracking one camera's frames in this process: microseconds per frame (the first pass
    over the frames labels the layout and warms the caches; the second is timed)."""
    from visemecap.rig.tracking.pipeline import MarkerPipeline

    with tracking_implementation(kind):
        p = MarkerPipeline(cfg)
        for r in frames[:60]:
            p.process(r.image, r.host_ns)
        t = time.perf_counter()
        for r in frames:
            p.process(r.image, r.host_ns)
        return 1e6 * (time.perf_counter() - t) / len(frames)


def tracking_figures(tmp: Path, args) -> None:
    """The compiled tracking against the vectorised NumPy one it replaced, in the same run:
    tracking alone per frame in this process, then the capacity (tracking in the capture
    workers + 2D writing, encoding off) in rounds of alternating order; medians, ratios."""
    from visemecap.rig.tracking.pipeline import compile_tracking

    compile_tracking()  # not counted: a worker does it before its camera starts
    # the in-process runs as a capture worker has OpenCV (one thread), and no thread pool
    # left behind for the capture workers forked afterwards
    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    src = open_source("sim:speaker?camera=left&pace=fast&occlude=3+4@0.3:0.2", "left")
    src.open()
    frames = [src.read() for _ in range(600)]
    src.close()
    cfg = src.tracking_config()
    kinds = ("compiled", "vectorised")
    load0 = os.getloadavg()[0]
    us = {k: [] for k in kinds}
    for r in range(2 * args.tracking_rounds + 1):
        for k in kinds if r % 2 == 0 else kinds[::-1]:
            us[k].append(per_frame_us(k, cfg, frames))
    cv2.setNumThreads(n_threads)
    ratio = np.array(us["vectorised"]) / np.array(us["compiled"])
    print(
        f"tracking per frame (detection + identities + LED, one camera, 600 frames of the "
        f"virtual camera with 2 markers hidden for a while): compiled "
        f"{np.median(us['compiled']):.0f} us, vectorised NumPy (previous) "
        f"{np.median(us['vectorised']):.0f} us, {np.median(ratio):.2f}x faster (median of "
        f"{len(ratio)} interleaved runs; {', '.join(f'{x:.2f}' for x in ratio)}); load average "
        f"{load0:.1f} at start, {os.getloadavg()[0]:.1f} now on {os.cpu_count()} cores"
    )
    rates = {k: [] for k in kinds}
    worker_ms = {k: [] for k in kinds}
    load0 = os.getloadavg()[0]
    for r in range(args.tracking_rounds):
        for k in kinds if r % 2 == 0 else kinds[::-1]:
            with tracking_implementation(k):
                res = run(
                    tmp / f"track-{r}-{k}.h5", args.capacity_seconds, "fast", False, prerender=600
                )
            n = sum(res["counts"].values())
            rates[k].append(n / res["elapsed"])
            worker_ms[k].append(1e3 * res["worker_cpu_s"] / max(res["worker_frames"], 1))
            (tmp / f"track-{r}-{k}.h5").unlink()
    rate = np.array(rates["compiled"]) / np.array(rates["vectorised"])
    cpu = np.array(worker_ms["vectorised"]) / np.array(worker_ms["compiled"])
    print(
        f"capacity, tracking + 2D writing, compiled tracking: "
        f"{np.median(rates['compiled']):.0f} frames/s = "
        f"{np.median(rates['compiled']) / (2 * FPS):.1f}x real time; vectorised NumPy "
        f"(previous) {np.median(rates['vectorised']):.0f} frames/s = "
        f"{np.median(rates['vectorised']) / (2 * FPS):.1f}x; ratio median {np.median(rate):.2f} "
        f"(runs {', '.join(f'{x:.2f}' for x in rate)}); capture worker CPU per frame (copy + "
        f"tracking) {np.median(worker_ms['compiled']):.3f} ms against "
        f"{np.median(worker_ms['vectorised']):.3f} ms, {np.median(cpu):.2f}x less (median of "
        f"{len(cpu)} rounds of {args.capacity_seconds:g} s); load average {load0:.1f} at start, "
        f"{os.getloadavg()[0]:.1f} now"
    )


def thread_cpu_s(native_id: int) -> float:
    """CPU seconds (user + system) one thread of this process has used."""
    import psutil

    for t in psutil.Process().threads():
        if t.id == native_id:
            return t.user_time + t.system_time
    raise RuntimeError(f"no thread {native_id} in this process")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each real-time run")
    ap.add_argument("--capacity-seconds", type=float, default=10.0)
    ap.add_argument("--skip-frames-run", action="store_true", help="no raw-frames run")
    ap.add_argument(
        "--loaded-by",
        type=int,
        default=4,
        metavar="N",
        help="repeat the raw-frames run with N busy processes of another session (0: not)",
    )
    ap.add_argument("--capacity-only", action="store_true", help="only the capacity figure")
    ap.add_argument(
        "--console-rounds", type=int, default=3, help="rounds of runs for the console figures"
    )
    ap.add_argument("--console-seconds", type=float, default=6.0)
    ap.add_argument("--skip-console", action="store_true", help="no console figures")
    ap.add_argument(
        "--console-realtime-seconds",
        type=float,
        default=20.0,
        help="length of the real-time run with 2 Chromium consoles",
    )
    ap.add_argument("--skip-video", action="store_true", help="no video-encoding figures")
    ap.add_argument("--video-only", action="store_true", help="only the video-encoding figures")
    ap.add_argument("--video-rounds", type=int, default=3, help="rounds of video capacity runs")
    ap.add_argument(
        "--tracking-only",
        action="store_true",
        help="only the compiled tracking against the vectorised one it replaced",
    )
    ap.add_argument("--skip-tracking", action="store_true", help="no tracking comparison")
    ap.add_argument(
        "--tracking-rounds", type=int, default=3, help="rounds of the tracking comparison"
    )
    ap.add_argument("--console-client", metavar="URL", help=argparse.SUPPRESS)
    ap.add_argument("--client-kind", default="websocket", help=argparse.SUPPRESS)
    ap.add_argument("--clients", type=int, default=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.console_client:
        console_clients(args.console_client, args.clients, args.client_kind)
        return 0

    print(
        f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start "
        "(other work on the machine slows every figure below)"
    )
    with tempfile.TemporaryDirectory(prefix="rig-bench-") as tmp:
        tmp = Path(tmp)
        if args.video_only:
            video_figures(tmp, args)
            return 0
        if args.tracking_only or not args.skip_tracking:
            tracking_figures(tmp, args)
        if args.tracking_only:
            return 0
        cap = run(tmp / "capacity.h5", args.capacity_seconds, "fast", False, prerender=600)
        n = sum(cap["counts"].values())
        rate = n / cap["elapsed"]
        print(
            f"capacity (2 cameras, tracking in the capture workers + 2D writing, fed as fast as "
            f"taken): {rate:.0f} frames/s = {rate / (2 * FPS):.1f}x real time (goal >= 4x)"
        )
        w_ms = 1e3 * cap["worker_cpu_s"] / max(cap["worker_frames"], 1)
        m_ms = 1e3 * cap["main_cpu_s"] / max(n, 1)
        idle = 2 / ((w_ms + m_ms) * 1e-3)
        print(
            f"CPU per frame in that run: capture worker (copy + tracking) {w_ms:.2f} ms + "
            f"writer {m_ms:.2f} ms; on 2 otherwise idle cores that is {idle:.0f} frames/s = "
            f"{idle / (2 * FPS):.1f}x real time"
        )
        if not args.skip_console:
            setups = [CONSOLE_SETUPS[0]] + [
                x
                for x in CONSOLE_SETUPS[1:]
                if not (x[0].startswith("chromium") and browser_missing())
            ]
            load0 = os.getloadavg()[0]
            con = capacity_with_consoles(tmp, args.console_seconds, args.console_rounds, setups)
            base = np.array(con["rates"][setups[0]])
            print(
                f"capacity with the console serving 0 connected consoles: {np.median(base):.0f} "
                f"frames/s = {np.median(base) / (2 * FPS):.1f}x real time (median of "
                f"{len(base)} runs of {args.console_seconds:g} s)"
            )
            what = {
                "websocket": "WebSocket clients in another process reading every update: the "
                "rig's own cost",
                "chromium": "headless Chromium pages drawing them on the same machine, started as "
                "an operator's browser runs (a session of its own, no right to raise its "
                "threads' priority): the rig's cost and the browsers'",
                "chromium-root": "the same pages in a Chromium started by root in the rig's "
                "session, its display threads at nice -8",
            }
            for setup in setups[1:]:
                r = np.array(con["rates"][setup])
                ratios = r / base
                per_s = np.median(np.array(con["shown"][setup]), axis=0)
                srv = float(np.median(con["server"][setup]))
                cl = float(np.median(con["clients"][setup]))
                print(
                    f"capacity with 2 connected consoles ({what[setup[0]]}; each got "
                    f"{per_s[0]:.0f} and {per_s[1]:.0f} frames/s for 2 cameras): "
                    f"{np.median(r):.0f} frames/s = {np.median(r) / (2 * FPS):.1f}x; ratio to 0 "
                    f"consoles median {np.median(ratios):.3f} (runs "
                    f"{', '.join(f'{x:.3f}' for x in ratios)}; goal >= 0.90); the console's server "
                    f"thread used {100 * srv:.1f} % of a core and the consoles' process "
                    f"{100 * cl:.1f} %, so on 2 otherwise idle cores (capacity bound by their "
                    f"CPU) the ratio would be {1 - srv / 2:.3f} counting the rig's console and "
                    f"{1 - (srv + cl) / 2:.3f} counting the consoles too; load average "
                    f"{load0:.1f} at start, {os.getloadavg()[0]:.1f} at end"
                )
        if args.capacity_only:
            return 0
        if not args.skip_video:
            video_figures(tmp, args)
        # real time: 4.8 s of frames (2 utterances, 8 beats) rendered before the run and replayed
        # at 300 fps, so the renderer's CPU does not compete with the pipeline (a real camera
        # costs the host nothing to expose a frame); the LED stays on the beats
        live = dict(prerender=REPLAY_FRAMES, loop="cycle", lead_s=15.0)
        with StallWitness() as host:
            rt = run(tmp / "rt.h5", args.seconds, "realtime", False, **live)
        n = sum(rt["counts"].values())
        lat = rt["latency_ns"] / 1e6
        print(
            f"real time {args.seconds:.0f} s, 2D only: {sum(rt['drops'].values())} dropped of "
            f"{n} frames (goal 0); frame-to-disk latency p50 {np.percentile(lat, 50):.1f} ms, "
            f"p99 {np.percentile(lat, 99):.1f} ms, max {lat.max():.1f} ms (goal p99 < 100 ms); "
            + host.stalls(*_window(rt, args.seconds)).summary(BUFFERS_MS)
        )
        acc = tracking_vs_truth(tmp / "rt.h5", rt)
        print(
            f"tracking vs truth over the {args.seconds:.0f} s run: centroid RMSE "
            f"{acc['rmse']:.3f} px (goal < 0.1), identity swaps {acc['swaps']} (goal 0), "
            f"visible markers not reported {100 * acc['missing']:.2f} %"
        )
        parts = []
        for name, (r, max_err, n_on, n_beats) in acc["sync"].items():
            parts.append(
                f"{name} latency {r.latency_ns / 1e6:+.3f} ms (simulated +1.500), spread "
                f"{r.spread_ns / 1e3:.0f} us, {n_on} onsets for {n_beats} beats, max onset "
                f"error {max_err:.3f} frame"
            )
        print("LED sync check: " + "; ".join(parts) + " (goal < 0.5 frame)")
        (tmp / "rt.h5").unlink()
        if not args.skip_console and not browser_missing():
            print(realtime_with_consoles(tmp, args.console_realtime_seconds, live))
        if not args.skip_frames_run:
            fr, lat, host = raw_frames_run(tmp / "frames.h5", args.seconds, live)
            mb_s = fr["bytes"] / 1e6 / max(fr["elapsed"], 1e-9)
            print(
                f"real time {args.seconds:.0f} s, raw frames stored (2 s rings): "
                f"{sum(fr['drops'].values())} "
                f"dropped of {sum(fr['counts'].values())} frames (goal 0; "
                f"{sum(fr['raw_skipped'].values())} of them raw frames the disk could not "
                "take, the others lost by the virtual driver or a full ring); "
                "frame-to-disk latency p50 "
                f"{np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms; "
                f"{mb_s:.0f} MB/s written; " + host
            )
        if not args.skip_frames_run and args.loaded_by:
            fr, lat, host = raw_frames_run(
                tmp / "frames-loaded.h5", args.seconds, live, args.loaded_by
            )
            print(
                f"real time {args.seconds:.0f} s, raw frames stored (2 s rings), the machine "
                f"loaded by {args.loaded_by} busy processes of another session: "
                f"{sum(fr['drops'].values())} dropped of {sum(fr['counts'].values())} frames "
                f"(goal 0; {sum(fr['raw_skipped'].values())} of them raw frames the disk could "
                f"not take); frame-to-disk latency p50 {np.percentile(lat, 50):.1f} ms, p99 "
                f"{np.percentile(lat, 99):.1f} ms; load average {fr['load_at_end']:.1f} at end; "
                + host
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
