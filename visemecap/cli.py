"""CLI plumbing shared by ``rig`` and ``toolkit``: a table of commands, imported lazily.

Each subcommand lives in its own module inside ``<room>/cli/`` and defines
``register(subparsers)``, which adds the command's parser (description, arguments, handler).
The room's ``cli/__init__.py`` lists its commands in a table of :class:`Command` (name, module,
one-line help). A run imports only the module of the command given on the command line: the
top-level help and the other commands' entries are built from the table alone, so a one-word
command does not pay for OpenCV, h5py or the simulators that other commands need. A command's
handler returns an int exit code (or None for 0).

Old spellings of renamed commands are :class:`Alias` entries: the command line is rewritten to
the new spelling before parsing (so the old spelling behaves identically) and a one-line
deprecation notice goes to standard error.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from visemecap import __version__
from visemecap.errors import VisemecapError

#: options of the top-level parser; none of them takes a value, so the first other word of the
#: command line is the command
_GLOBAL_OPTIONS = ("-h", "--help", "--version", "-v", "--verbose")


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, its module (relative to the room's ``cli`` package) and the
    one-line help the top-level ``--help`` lists."""

    name: str
    module: str
    help: str


@dataclass(frozen=True)
class Alias:
    """An old spelling kept for one release: ``old`` words are replaced by ``new`` words.

    When ``new`` starts with ``old`` (a command that became a group of the same name, e.g.
    ``board FILE`` -> ``board render FILE``), the alias applies only when a next word is there
    and is not one of ``verbs`` (the group's own verbs) or a help option.
    """

    old: tuple[str, ...]
    new: tuple[str, ...]
    verbs: tuple[str, ...] = ()


def _command_index(argv: Sequence[str]) -> int | None:
    for i, word in enumerate(argv):
        if word not in _GLOBAL_OPTIONS:
            return None if word.startswith("-") else i
    return None


def resolve_aliases(prog: str, argv: Sequence[str], aliases: Sequence[Alias]) -> list[str]:
    """``argv`` with an old spelling replaced by the new one (notice on stderr)."""
    argv = list(argv)
    i = _command_index(argv)
    if i is None:
        return argv
    for alias in aliases:
        n = len(alias.old)
        if tuple(argv[i : i + n]) != alias.old:
            continue
        if alias.new[:n] == alias.old:
            following = argv[i + n] if len(argv) > i + n else None
            if following is None or following in alias.verbs or following in ("-h", "--help"):
                continue  # the group itself (its help), or already the new spelling
        print(
            f"{prog}: '{prog} {' '.join(alias.old)}' is deprecated and goes in the next release; "
            f"use '{prog} {' '.join(alias.new)}'",
            file=sys.stderr,
        )
        return argv[:i] + list(alias.new) + argv[i + n :]
    return argv


def build_parser(
    prog: str,
    description: str,
    package: str,
    commands: Sequence[Command],
    argv: Sequence[str] = (),
) -> argparse.ArgumentParser:
    """The top-level parser; only the command named in ``argv`` (if any) has its module imported
    and its full parser built, the others are listed from the table."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    i = _command_index(argv)
    chosen = argv[i] if i is not None else None
    for cmd in commands:
        if cmd.name == chosen:
            module = importlib.import_module(f"{package}.{cmd.module}")
            module.register(_WithHelp(sub, cmd.help))
        else:
            sub.add_parser(cmd.name, help=cmd.help)
    return parser


class _WithHelp:
    """The subparsers action, giving the table's help to the command's ``add_parser`` call (the
    one-line help is stated once, in the table)."""

    def __init__(self, sub, help_text: str):
        self._sub, self._help = sub, help_text

    def add_parser(self, name, **kwargs):
        kwargs.setdefault("help", self._help)
        return self._sub.add_parser(name, **kwargs)


def _close_bars() -> None:
    """End the progress bars still drawn (only a command that drew one imported them)."""
    progress = sys.modules.get("visemecap.progress")
    if progress is not None:
        progress.close_bars()


def run(
    prog: str,
    description: str,
    package: str,
    commands: Sequence[Command],
    aliases: Sequence[Alias] = (),
    argv: Sequence[str] | None = None,
) -> int:
    argv = resolve_aliases(prog, sys.argv[1:] if argv is None else argv, aliases)
    parser = build_parser(prog, description, package, commands, argv)
    args = parser.parse_args(argv)
    quiet = getattr(args, "quiet", False) and not args.verbose
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING if quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        code = args.func(args)
        sys.stdout.flush()
    except VisemecapError as exc:
        _close_bars()
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        _close_bars()
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout piped into e.g. `head`, which has exited: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # the system refused (disk full, no permission, ...): say what
        _close_bars()
        where = f": {exc.filename}" if exc.filename else ""
        print(f"{prog}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
    return 0 if code is None else int(code)
