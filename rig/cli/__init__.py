"""``rig``: the acquisition daemon's command line (one module per subcommand)."""

import sys

from visemecap.cli import run


def main(argv=None) -> int:
    return run("rig", "visemecap capture rig: record, check and inspect sessions.", __name__, argv)


if __name__ == "__main__":
    sys.exit(main())
