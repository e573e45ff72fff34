"""Synthesis: the paper's constraint-based coarticulation model (Section 2) as an exact QP.

Public API::

    Targets, SynthesisConfig, SynthesisResult          (model)
    synthesize(targets, config, solver="daqp")          one utterance, every PC
    synthesize_batch(list_of_targets, config, ...)      many, matrices shared per timing
    spline_baseline(targets, ...)                       Table 4 "spline" interpolation
    synthesize_experiment(experiment, targets, times)   Table 4 row -> sampled curves (batch)
    gamma_from_curves(curves, percentile=95)            data-driven gamma
    SynthesisInfeasibleError                            (an InfeasibleError, exit code 4)

See docs/synthesis.md.
"""

from .baseline import spline_baseline, spline_baseline_batch
from .experiments import config_for_experiment, synthesize_experiment
from .gamma import gamma_from_curves
from .infeasible import SynthesisInfeasibleError
from .model import CONSTRAINT_GROUPS, SynthesisConfig, SynthesisResult, Targets
from .solve import SOLVERS, synthesize, synthesize_batch

__all__ = [
    "CONSTRAINT_GROUPS",
    "SOLVERS",
    "SynthesisConfig",
    "SynthesisInfeasibleError",
    "SynthesisResult",
    "Targets",
    "config_for_experiment",
    "gamma_from_curves",
    "spline_baseline",
    "spline_baseline_batch",
    "synthesize",
    "synthesize_batch",
    "synthesize_experiment",
]
