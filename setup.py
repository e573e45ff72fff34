"""The package list of the one installed namespace (the rest of the build is in pyproject.toml).

Each room keeps its top-level folder and installs under ``visemecap.``; the list is computed so a
new subpackage cannot be forgotten.
"""

from setuptools import find_packages, setup

ROOMS = ("rig", "toolkit", "calibration", "simulators", "configs")

setup(
    packages=["visemecap"]
    + [f"visemecap.{p}" for room in ROOMS for p in find_packages(include=[room, f"{room}.*"])]
)
