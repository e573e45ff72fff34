"""Errors meant for the user: the CLI prints their message (no traceback) and exits with
their ``exit_code``. Anything else that escapes is a bug and keeps its traceback.

Exit codes (documented in docs/cli.md):
    0 success · 1 failure while running (device, disk, interrupted) · 2 usage ·
    3 bad input (missing/corrupt/foreign file, malformed config) · 4 infeasible request
"""


class VisemecapError(Exception):
    """Base of every error a user is expected to read and act on."""

    exit_code = 1


class UsageError(VisemecapError):
    """The command line itself is wrong: options that need each other, exclude each other or
    do not fit together (exit 2, like argparse's own usage errors)."""

    exit_code = 2


class InputError(VisemecapError):
    """A file, config or argument is missing, malformed, corrupt or of the wrong kind."""

    exit_code = 3


class ConfigError(InputError):
    """A config file is malformed: the message names the file, the key, what was wrong
    (``problem``, e.g. "unknown key", or the value ``got``) and what was expected."""

    def __init__(self, path, key: str, expected: str, got=None, *, problem: str | None = None):
        self.path = str(path)
        self.key = key
        self.expected = expected
        self.problem = problem
        detail = f"{self.path}: key '{key}': "
        detail += f"{problem}; expected {expected}" if problem else f"expected {expected}"
        if got is not None:
            detail += f", got {got!r}"
        super().__init__(detail)


class InfeasibleError(VisemecapError):
    """A request has no solution (e.g. synthesis constraints that conflict)."""

    exit_code = 4


class DeviceError(VisemecapError):
    """A device (camera, metronome) is missing, failed or misbehaved."""

    exit_code = 1
