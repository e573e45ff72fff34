"""``toolkit``: the offline pipeline's command line (one module per subcommand)."""

import sys

from visemecap.cli import run


def main(argv=None) -> int:
    return run(
        "toolkit",
        "visemecap offline toolkit: from sessions to visemes, curves and reports.",
        __name__,
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
