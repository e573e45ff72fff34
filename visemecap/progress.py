"""Progress bars of the long commands: on a terminal only, and never with ``--quiet``.

A bar that writes ``\\r`` frames into a redirected stderr fills log files with noise, so a
bar is drawn only when stderr is a terminal. :func:`close_bars` ends every bar still drawn
before the command line prints an error, so the message starts on a line of its own.
"""

from __future__ import annotations

import argparse
import sys

from tqdm import tqdm

__all__ = ["add_quiet_option", "close_bars", "progress"]


def add_quiet_option(parser: argparse.ArgumentParser) -> None:
    """``-q/--quiet``: no progress bar and no informational log lines (warnings and errors
    still go to stderr, results to stdout)."""
    parser.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bar and no informational log lines on stderr",
    )


def progress(iterable=None, *, quiet: bool = False, **kwargs) -> tqdm:
    """A tqdm bar on stderr, disabled with ``quiet`` or when stderr is not a terminal
    (``kwargs`` go to :class:`tqdm.tqdm`: ``total``, ``desc``, ``unit``, ``leave``...;
    ``disable=True`` turns it off too)."""
    kwargs.setdefault("file", sys.stderr)
    disable = quiet or bool(kwargs.pop("disable", False)) or not _is_terminal(kwargs["file"])
    return tqdm(iterable, disable=disable, **kwargs)


def _is_terminal(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # closed or replaced stream
        return False


def close_bars() -> None:
    """End every progress bar still on screen (an error then starts on a fresh line)."""
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.leave = False  # a half-drawn bar is cleared, not left above the message
        bar.close()
