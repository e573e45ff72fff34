"""Fixtures shared by the rig's tests."""

from __future__ import annotations

import os

import pytest

from visemecap.rig.console.browser import browser_missing, launch


def require_browser() -> None:
    """Skip the calling test, saying why, when Debian's headless Chromium can not start here;
    fail instead when the CI environment variable is set."""
    reason = browser_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)


@pytest.fixture(scope="module")
def browser():
    """Debian's headless Chromium through Playwright (:func:`require_browser` first)."""
    require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()
