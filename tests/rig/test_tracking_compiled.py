"""The tracking's compiled loops are all compiled before the first frame: after
:func:`compile_tracking` (what a capture worker runs before it opens its camera), tracking the
virtual cameras' frames compiles nothing more, so no frame waits for the compiler."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = r"""
import json
from numba.core.registry import CPUDispatcher
from visemecap.rig.frames import open_source
from visemecap.rig.tracking import detect, led, pipeline, track


def signatures():
    out = {}
    for mod in (detect, track, led, pipeline):
        for name, f in vars(mod).items():
            if isinstance(f, CPUDispatcher):
                out[f"{mod.__name__}.{name}"] = [str(s) for s in f.signatures]
    return out


before = signatures()
pipeline.compile_tracking()
warm = signatures()
rows = {}
for name in ("left", "right"):
    src = open_source(f"sim:speaker?camera={name}&pace=fast&occlude=3+4@0.1:0.1", name)
    src.open()
    recs = [src.read() for _ in range(120)]
    src.close()
    for polarity in ("bright", "dark"):
        cfg = src.tracking_config()
        cfg.polarity = polarity
        if polarity == "dark":  # dark dots on a bright frame
            recs_used = [(255 - r.image, r.host_ns) for r in recs]
        else:
            recs_used = [(r.image, r.host_ns) for r in recs]
        p = pipeline.MarkerPipeline(cfg)
        res = [p.process(image, ns) for image, ns in recs_used]
        rows[f"{name} {polarity}"] = sum(bool(r.labelled) for r in res)
print(json.dumps({"before": before, "warm": warm, "after": signatures(), "labelled": rows}))
"""


def test_compile_tracking_leaves_nothing_to_compile_for_frames():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, check=True
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(got["warm"]) >= 8  # the detector's and the tracker's loops were found
    assert all(not s for s in got["before"].values())  # nothing compiled at import
    assert all(len(s) == 1 for s in got["warm"].values()), got["warm"]
    assert got["after"] == got["warm"]
    # the frames were tracked (labelled), with both polarities
    assert all(n > 100 for n in got["labelled"].values()), got["labelled"]
