"""Table 4 experiments as synthesis settings, and the batch entry point used by the evaluation.

An experiment (``visemecap.corpus.Experiment``) fixes how a curve is interpolated:

* ``interpolation == "spline"`` (0, 4–6): the spline baseline through the centres
  (:mod:`toolkit.synthesis.baseline`), boundary conditions of Table 1, nothing else;
* ``interpolation == "constraints"``: the QP with boundary (Table 1), ranges (2.4, unless the
  range type is "none"), the global limit gamma (2.6) and zero acceleration at targets (2.7);
  ``enhanced`` experiments (10–15) add the local limits (2.5) from ``Targets.accel_bounds``.

Which centres and ranges (static / coarticulated Types 1–3) is the caller's business: they come
in the :class:`~toolkit.synthesis.model.Targets` (see ``toolkit.extraction``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from visemecap.errors import InputError, VisemecapError

from .baseline import spline_baseline_batch
from .model import SynthesisConfig, Targets
from .solve import synthesize_batch


def config_for_experiment(
    experiment,
    gamma="auto",
    mu: float = 1e-6,
    start_value=None,
    end_value=None,
    knots_per_gap: int = 2,
) -> SynthesisConfig:
    """The :class:`SynthesisConfig` of a Table 4 row (``experiment`` has ``interpolation``,
    ``range_type`` and ``enhanced``, like ``visemecap.corpus.Experiment``)."""
    if experiment.interpolation not in ("spline", "constraints"):
        raise InputError(
            f"experiment {getattr(experiment, 'number', '?')}: unknown interpolation "
            f"{experiment.interpolation!r} (spline | constraints)"
        )
    constraints = experiment.interpolation == "constraints"
    return SynthesisConfig(
        boundary=True,
        ranges=constraints and experiment.range_type != "none",
        local_accel=constraints and bool(experiment.enhanced),
        global_accel=constraints,
        zero_accel=constraints,
        gamma=gamma if constraints else None,
        mu=mu,
        start_value=start_value,
        end_value=end_value,
        knots_per_gap=knots_per_gap,
    )


def synthesize_experiment(
    experiment,
    problems: Sequence[Targets],
    sample_times: Sequence[np.ndarray],
    gamma="auto",
    gammas: Sequence | None = None,
    mu: float = 1e-6,
    start_values: Sequence | None = None,
    end_values: Sequence | None = None,
    errors: str = "collect",
) -> list:
    """Synthetic curves of one Table 4 experiment for many takes, sampled where asked.

    Parameters
    ----------
    experiment : a Table 4 row (``visemecap.corpus.Experiment``).
    problems : per take, the :class:`Targets` (instants, centres, ranges, accel bounds; any
        number of PCs) built for this experiment's viseme and range types.
    sample_times : per take, the times (n_frames,) s at which to sample the curve.
    gamma : number, (n_pcs,) array or "auto", for every take (e.g. ``gamma_from_curves`` of
        the speaker and speed); ``gammas`` overrides it with one such value per take.
    start_values, end_values : per take boundary values (n_pcs,) or None (first/last centre).
    errors : "collect" puts the exception (e.g. an InfeasibleError) in the take's slot;
        "raise" stops at the first.

    Returns
    -------
    list with, per take, an array (n_frames, n_pcs) or the exception raised for it.
    Timings shared between takes (and all PCs of a take) reuse one set of matrices.
    """
    n = len(problems)
    if len(sample_times) != n:
        raise InputError(f"{len(sample_times)} sample-time arrays for {n} takes")
    if gammas is not None and len(gammas) != n:
        raise InputError(f"{len(gammas)} gamma values for {n} takes")
    configs = []
    for i in range(n):
        configs.append(
            config_for_experiment(
                experiment,
                gamma if gammas is None else gammas[i],
                mu,
                None if start_values is None else start_values[i],
                None if end_values is None else end_values[i],
            )
        )
    if experiment.interpolation == "spline":
        results = []
        for targets, cfg in zip(problems, configs):
            try:
                results.append(spline_baseline_batch([targets], cfg)[0])
            except VisemecapError as exc:
                if errors == "raise":
                    raise
                results.append(exc)
    else:
        results = synthesize_batch(problems, configs=configs, errors=errors)
    return [
        r if isinstance(r, Exception) else r.evaluate(np.asarray(t, float))
        for r, t in zip(results, sample_times)
    ]
