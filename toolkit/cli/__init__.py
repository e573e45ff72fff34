"""``toolkit``: the offline pipeline's command line (one module per subcommand).

A command is a verb (``toolkit reconstruct``); where several verbs act on one kind of thing they
form a group named after it (``toolkit calibration solve|report``, ``toolkit labels
auto|export|import``, ``toolkit board render``). See docs/cli.md.
"""

import sys

from visemecap.cli import Alias, Command, run

COMMANDS = (
    Command("board", "board", "calibration boards: render one to SVG or PDF at exact size"),
    Command(
        "calibration", "calibration", "stereo calibration: solve one from board views, report it"
    ),
    Command("evaluate", "evaluate", "run the Table 4 experiments and write the evaluation report"),
    Command(
        "export", "export", "PC curves, viseme labels or 3D markers of an analysis file as CSV/C3D"
    ),
    Command("extract", "extract", "extract the viseme library (Types 0-4) from labelled takes"),
    Command("inspect", "inspect", "summarise an analysis file or a raw session"),
    Command("labels", "labels", "label takes automatically, export to / import from Praat"),
    Command(
        "reconstruct", "reconstruct", "2D marker tracks of a session -> 3D markers -> PC curves"
    ),
    Command("retrack", "retrack", "track the markers again from the video a session kept"),
    Command("simulate-corpus", "simulate_corpus", "simulate one speaker's corpus at one speed"),
    Command("synth", "synth", "synthesise a viseme trajectory (constraint-based QP)"),
    Command("visemes", "visemes", "print the viseme sequence of Mexican-Spanish text"),
)

#: old spellings, kept for one release
ALIASES = (
    Alias(("calibrate",), ("calibration", "solve")),
    Alias(("label",), ("labels", "auto")),
    Alias(("board",), ("board", "render"), verbs=("render",)),
)


def main(argv=None) -> int:
    return run(
        "toolkit",
        "visemecap offline toolkit: from sessions to visemes, curves and reports.",
        __name__,
        COMMANDS,
        ALIASES,
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
