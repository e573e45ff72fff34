"""Model recovery: the whole chain (simulate, label, extract, evaluate) on a speaker generator
whose coarticulation is known (``docs/speaker-model.md``), and the verdicts the evaluation
reaches on it. Run over every generator by ``benchmarks/model_recovery.py``.
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visemecap.toolkit.analysis_file import AnalysisFile, Labels
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.simulated_session import write_session

from .experiments import EvaluationSettings
from .findings import FINDINGS
from .run import Options, evaluate


@dataclass
class Recovery:
    """What the evaluation reported on one generator's corpus."""

    generator: str
    verdicts: dict  # (set, finding key) -> paired.DesignVerdict (PC1)
    seconds: dict  # stage -> wall seconds
    evaluation: object  # run.Evaluation


def recover(
    generator: str,
    folder: Path,
    *,
    speaker: str = "female",
    speed: int = 100,
    reps: int = 4,
    items=None,
    seed: int = 0,
    workers: int | None = None,
    settings: EvaluationSettings | None = None,
    crossval: bool = False,
    oracle_labels: bool = False,
) -> Recovery:
    """Simulate ``generator``'s corpus into ``folder``, label it, extract its library and
    evaluate it (VCV set, and ``vcv-loro`` with ``crossval``; PC1; ``settings``' experiments).

    ``oracle_labels``: instead of the automatic labeller, the simulator's true instants are
    stored as manual labels (to separate what the labeller loses from what the evaluation
    can show; never what the pipeline does on real data)."""
    # the simulated speaker is this harness's input: imported here, as the demo does
    from visemecap.simulators.corpus import simulate_session

    folder = Path(folder) / generator
    t0 = time.perf_counter()
    session = simulate_session(
        speaker,
        speed,
        seed=seed,
        reps=reps,
        items=items,
        plan=("static", "vcv"),
        generator=generator,
    )
    _raw, ana = write_session(session, folder)
    t1 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        if oracle_labels:
            _truth_as_manual_labels(ana)
        elif toolkit_main(["label", str(ana)]) != 0:
            raise RuntimeError(f"toolkit label {ana} failed")
        if toolkit_main(["extract", str(ana), "--out", str(folder / "library.json")]) != 0:
            raise RuntimeError(f"toolkit extract {ana} failed")
    t2 = time.perf_counter()
    ev = evaluate(
        [ana],
        Options(
            settings=settings or EvaluationSettings(),
            words=False,
            ablation=False,
            workers=workers,
            crossval=crossval,
            paper_statistics=False,  # the matrix is decided by the design-aware verdicts
        ),
    )
    t3 = time.perf_counter()
    verdicts = {(r.set, v.key): v for r in ev.results for v in r.design[1]}
    return Recovery(
        generator,
        verdicts,
        {"simulate": t1 - t0, "label+extract": t2 - t1, "evaluate": t3 - t2, "total": t3 - t0},
        ev,
    )


def matrix(recoveries: list[Recovery], set_name: str = "vcv") -> str:
    """The generator x finding table of one set as text."""
    keys = [k for k, *_ in FINDINGS]
    width = max(len(k) for k in keys)
    head = f"{'finding':<{width}}  " + "  ".join(f"{r.generator:>13}" for r in recoveries)
    lines = [head, "-" * len(head)]
    for k in keys:
        cells = [
            r.verdicts[(set_name, k)].verdict if (set_name, k) in r.verdicts else "—"
            for r in recoveries
        ]
        lines.append(f"{k:<{width}}  " + "  ".join(f"{c:>13}" for c in cells))
    return "\n".join(lines)


def _truth_as_manual_labels(path: Path) -> None:
    with AnalysisFile.open(path, "r+") as a:
        truth = dict(a.iter_labels(prefer=("truth",)))
        for take_id, lab in truth.items():
            a.write_labels(
                take_id, Labels(lab.visemes, lab.times_s, "manual", np.ones(len(lab.times_s)))
            )


def gain(recovery: Recovery, set_name: str, a: int, b: int) -> float:
    """Relative paired difference (mean RMS_a − mean RMS_b) / mean RMS_b of one set, PC1."""
    for (s, _k), v in recovery.verdicts.items():
        if s != set_name:
            continue
        for c in v.pairs:
            if (c.a, c.b) == (a, b):
                return c.relative
    from .paired import compare_pair

    r = next(x for x in recovery.evaluation.results if x.set == set_name)
    return compare_pair(r.columns, 1, a, b).relative
