"""Opening the console in Debian's Chromium without a display or a network (the browser
tests and the throughput benchmark drive it through Playwright; nothing is downloaded)."""

from __future__ import annotations

import contextlib
import os

CHROMIUM = os.environ.get("VISEMECAP_CHROMIUM", "/usr/bin/chromium")
# Headless, and nothing that would reach out to the network on a closed machine. Playwright
# gives each launch a fresh user-data directory of its own.
HEADLESS_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def browser_missing() -> str | None:
    """Why a headless console browser can not be started here (None: it can)."""
    if not os.path.exists(CHROMIUM):
        return f"{CHROMIUM} is missing (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright Python package is missing (pip install -e '.[dev]')"
    return None


def process_tree_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` and all its descendants have used so far
    (a process that exits meanwhile counts nothing)."""
    import psutil

    total = 0.0
    root = psutil.Process(pid)
    for p in [root, *root.children(recursive=True)]:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def without_priority_rights() -> None:
    """(In a child before it runs its program.) Take away the right to raise priority: no
    headroom below nice 0 (``RLIMIT_NICE``) and, for root, no ``CAP_SYS_NICE`` after the
    program starts (dropped from the capability bounding set, which the program's permitted
    set is cut to)."""
    import ctypes
    import resource

    resource.setrlimit(resource.RLIMIT_NICE, (0, 0))
    if os.geteuid() == 0:
        pr_capbset_drop, cap_sys_nice = 24, 23  # <linux/prctl.h>, <linux/capability.h>
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(pr_capbset_drop, cap_sys_nice, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP, CAP_SYS_NICE) failed")


def launch(playwright):
    """A headless Chromium from a started ``sync_playwright()``."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=list(HEADLESS_ARGS))


class PlainChromium:
    """Headless Chromium showing ``urls`` (one tab each) with no automation attached while it
    runs: no DevTools domain is enabled until :meth:`evaluate` asks a page for one value, so
    the browser costs what it costs an operator (Playwright, by contrast, subscribes to every
    network event, WebSocket messages included). Used by the throughput benchmark.

    Parameters
    ----------
    urls : list of str
        The pages to open (at least one).
    size : (int, int)
        Window size in CSS pixels.
    as_operator : bool
        Start the browser as an operator's would run: in a session of its own (a desktop's,
        so a scheduling group of its own where Linux has autogroups) and without the right to
        raise its threads' priority (an unprivileged user's). Chromium started by root raises
        its display and compositor threads to nice -8, next to the rig's capture threads at
        -10: a browser no operator runs. False starts it as this process may.
    """

    def __init__(
        self, urls: list[str], size: tuple[int, int] = (1240, 860), as_operator: bool = True
    ):
        import subprocess
        import tempfile

        self._profile = tempfile.TemporaryDirectory(prefix="console-chromium-")
        cmd = [
            CHROMIUM,
            *HEADLESS_ARGS,
            f"--user-data-dir={self._profile.name}",
            "--remote-debugging-port=0",
            f"--window-size={size[0]},{size[1]}",
            urls[0],  # headless Chromium takes one URL; the others are opened over DevTools
        ]
        self.process = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=as_operator,
            preexec_fn=without_priority_rights if as_operator else None,
        )
        self.port = self._devtools_port()
        for url in urls[1:]:  # each in a window of its own: every page is visible and drawn
            self._cdp(
                self._http("GET", "/json/version")["webSocketDebuggerUrl"],
                "Target.createTarget",
                {"url": url, "newWindow": True},
            )

    def _devtools_port(self, timeout_s: float = 30.0) -> int:
        import time
        from pathlib import Path

        marker = Path(self._profile.name) / "DevToolsActivePort"
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.process.poll() is not None:
                raise RuntimeError(f"{CHROMIUM} exited at start ({self.process.returncode})")
            if marker.exists() and (text := marker.read_text().split()):
                return int(text[0])
            time.sleep(0.05)
        raise RuntimeError(f"{CHROMIUM} opened no DevTools port within {timeout_s:g} s")

    def _http(self, method: str, path: str):
        import json
        import urllib.request

        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", method=method)
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read())

    def pages(self) -> list[dict]:
        return [t for t in self._http("GET", "/json/list") if t["type"] == "page"]

    @staticmethod
    def _cdp(ws_url: str, method: str, params: dict):
        """One DevTools command on the target at ``ws_url``; its result."""
        import asyncio

        import aiohttp

        async def call():
            async with aiohttp.ClientSession() as session:
                async with session.ws_connect(ws_url, max_msg_size=0) as ws:
                    await ws.send_json({"id": 1, "method": method, "params": params})
                    async for msg in ws:
                        reply = msg.json()
                        if reply.get("id") == 1:
                            if "error" in reply:
                                raise RuntimeError(f"{method}: {reply['error']}")
                            return reply["result"]

        return asyncio.run(call())

    def evaluate(self, expression: str) -> list:
        """The value of a JavaScript ``expression`` in every page (in the order opened)."""
        params = {"expression": expression, "returnByValue": True}
        return [
            self._cdp(t["webSocketDebuggerUrl"], "Runtime.evaluate", params)["result"].get("value")
            for t in reversed(self.pages())
        ]

    def cpu_s(self) -> float:
        """CPU seconds (user + system) the browser's processes have used so far."""
        return process_tree_cpu_s(self.process.pid)

    def close(self) -> None:
        """End the browser and every process it started, then remove its profile (a child
        still running would go on writing into it)."""
        import psutil

        try:
            procs = [psutil.Process(self.process.pid)]
            procs += procs[0].children(recursive=True)
        except psutil.Error:  # already gone
            procs = []
        for p in procs:
            with contextlib.suppress(psutil.Error):
                p.terminate()
        _gone, alive = psutil.wait_procs(procs, timeout=10)
        for p in alive:
            with contextlib.suppress(psutil.Error):
                p.kill()
        psutil.wait_procs(alive, timeout=10)
        self.process.wait()
        self._profile.cleanup()

    def __enter__(self) -> PlainChromium:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
