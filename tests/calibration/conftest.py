"""Shared simulated captures for the calibration tests (rendered once per test module)."""

import numpy as np
import pytest

from visemecap.calibration.boards import load_board
from visemecap.simulators.boards import BoardRenderer, RenderSettings, default_rig, random_poses


@pytest.fixture(scope="session")
def truth_rig():
    return default_rig(baseline_mm=120.0)


@pytest.fixture(scope="session")
def aprilgrid():
    return load_board("aprilgrid_6x5_30mm")


@pytest.fixture(scope="session")
def rendered_aprilgrid(aprilgrid, truth_rig):
    """16 rendered stereo views of the shipped AprilGrid: (poses, [[left, right], ...]),
    2x2 supersampling to keep the tests quick."""
    rng = np.random.default_rng(11)
    poses = random_poses(aprilgrid, truth_rig, 16, rng, partial_fraction=0.2)
    renderer = BoardRenderer(
        aprilgrid, truth_rig, RenderSettings(supersample=2, texture_px_per_mm=6.0)
    )
    return poses, renderer.render_pairs(poses, rng)
