"""Suite-wide test settings.

Under CI (the environment variable CI set) property-based tests run derandomized: the same
examples every run, so a landing never depends on the draw; locally they explore new examples
each run (and keep any failure found in .hypothesis/ to replay).

The project's compiled loops (numba: the rig's tracking, the simulated speaker, the
evaluation's DTW, the synthesis' stacked path) are compiled, or loaded from numba's cache, once
before the tests start, in the controlling process: on a fresh checkout the rigs, virtual
cameras and test workers would otherwise each spend their first seconds compiling (half a
minute on a loaded machine), inside the tests' time limits.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


def pytest_sessionstart(session):
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller did it
        return
    import numpy as np

    from visemecap.rig.tracking.pipeline import compile_tracking
    from visemecap.simulators.corpus import simulate_session
    from visemecap.toolkit.evaluation.dtw import dtw_distances
    from visemecap.toolkit.synthesis.stacked import compile_synthesis

    compile_tracking()
    compile_synthesis()
    simulate_session("female", 100, seed=0, items=1, reps=1, plan=("vcv",))
    dtw_distances(np.zeros((2, 1)), np.zeros((2, 1)), 1)
