"""``rig``: the acquisition daemon's command line (one module per subcommand, see docs/cli.md)."""

import sys

from visemecap.cli import Command, run

COMMANDS = (
    Command("check", "check", "open the rig's devices briefly: rates, drops, clock offset"),
    Command("devices", "devices", "list video devices and serial ports"),
    Command("export", "export", "export beats, takes or 2D marker tracks of a raw session as CSV"),
    Command("inspect", "inspect", "summarise a raw session file"),
    Command("layout", "layout", "name each camera's markers from a reference frame"),
    Command("record", "record", "record a session: prompts, beats, cameras -> raw session file"),
    Command("repair", "repair", "write a readable copy of a session whose writer failed"),
    Command("view", "view", "render a take's frames with the tracked markers to a video"),
)


def main(argv=None) -> int:
    return run(
        "rig",
        "visemecap capture rig: record, check and inspect sessions.",
        __name__,
        COMMANDS,
        argv=argv,
    )


if __name__ == "__main__":
    sys.exit(main())
