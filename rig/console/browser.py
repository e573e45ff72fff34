"""Opening the console in Debian's Chromium without a display or a network (the browser
tests and the throughput benchmark drive it through Playwright; nothing is downloaded)."""

from __future__ import annotations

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


def launch(playwright):
    """A headless Chromium from a started ``sync_playwright()``."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=list(HEADLESS_ARGS))
