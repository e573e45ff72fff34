"""Suite-wide test settings.

Under CI (the environment variable CI set) property-based tests run derandomized: the same
examples every run, so a landing never depends on the draw; locally they explore new examples
each run (and keep any failure found in .hypothesis/ to replay).
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")
