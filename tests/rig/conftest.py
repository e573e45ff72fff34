"""Fixtures shared by the rig's tests."""

from __future__ import annotations

import os

import pytest

from visemecap.rig.console.browser import browser_missing, launch


@pytest.fixture(scope="module")
def browser():
    """Debian's headless Chromium through Playwright; skips saying why when it can not start,
    fails instead when the CI environment variable is set."""
    reason = browser_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()
