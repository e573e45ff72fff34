"""Suite-wide test settings.

Under CI (the environment variable CI set) property-based tests run derandomized: the same
examples every run, so a landing never depends on the draw; locally they explore new examples
each run (and keep any failure found in .hypothesis/ to replay).

The rig's compiled tracking loops are compiled (or loaded from numba's cache) once before the
tests start, in the controlling process: on a fresh checkout the rigs the tests start would
otherwise each spend their first seconds compiling, inside the tests' time limits.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


def pytest_sessionstart(session):
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller did it
        return
    from visemecap.rig.tracking.pipeline import compile_tracking

    compile_tracking()
