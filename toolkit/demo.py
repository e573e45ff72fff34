"""``make demo``: the main job on simulated data, end to end, printing where the output is.

Run as ``python -m toolkit.demo --out DIR``. Each step is the same command a user would type
(printed before it runs), so the demo doubles as a worked example.
"""
from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from rig.cli import main as rig_main
from toolkit.cli import main as toolkit_main

SPEAKERS = ("female", "male")
SPEEDS = (100, 200)


def _step(title: str, prog: str, argv: list[str]) -> None:
    print(f"\n== {title}\n$ {prog} {shlex.join(argv)}", flush=True)
    t0 = time.perf_counter()
    code = (rig_main if prog == "rig" else toolkit_main)(argv)
    if code != 0:
        print(f"demo: step failed with exit code {code}: {prog} {shlex.join(argv)}", file=sys.stderr)
        raise SystemExit(code)
    print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m toolkit.demo", description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("demo-output"))
    ap.add_argument("--reps", type=int, default=None, help="repetitions per item (default 10)")
    args = ap.parse_args(argv)
    out: Path = args.out
    corpus_dir = out / "corpus"
    if corpus_dir.exists() and any(corpus_dir.iterdir()):
        print(f"demo: {corpus_dir} already holds a corpus; remove {out} (or pass --out) to rerun",
              file=sys.stderr)
        return 3
    reps = ["--reps", str(args.reps)] if args.reps else []
    analyses = []
    for speaker in SPEAKERS:
        for speed in SPEEDS:
            _step(f"simulate the corpus: {speaker} speaker at {speed} spm", "toolkit",
                  ["simulate-corpus", "--speaker", speaker, "--speed", str(speed),
                   "--out", str(corpus_dir), *reps])
            analyses.append(corpus_dir / f"{speaker}-{speed}spm.analysis.h5")
    _step("inspect a raw session", "rig", ["inspect", str(corpus_dir / "female-100spm.h5")])
    _step("inspect its analysis file", "rig", ["inspect", str(analyses[0])])
    print(f"\ndemo: done. Output is in {out.resolve()}")
    print(f"  raw sessions and analysis files: {corpus_dir.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
