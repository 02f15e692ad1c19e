"""Shared fixtures: the Panda model, profiles, and helpers for end-to-end runs."""

from __future__ import annotations

import os

import numpy as np
import pytest

from shared.geometry import axis_angle_to_matrix
from shared.kinematics import FrankaKinematics
from shared.params import load_profile
from shared.robot import READY_Q


@pytest.fixture(scope="session", autouse=True)
def private_config_home(tmp_path_factory):
    """Every process of the tests keeps its stores (pairing keys, calibrations, the
    page's certificate) in a folder of the test run, never in the user's."""
    before = os.environ.get("XDG_CONFIG_HOME")
    os.environ["XDG_CONFIG_HOME"] = str(tmp_path_factory.mktemp("config"))
    yield
    if before is None:
        os.environ.pop("XDG_CONFIG_HOME", None)
    else:
        os.environ["XDG_CONFIG_HOME"] = before


@pytest.fixture(scope="session")
def kinematics() -> FrankaKinematics:
    return FrankaKinematics()


@pytest.fixture(scope="session")
def profile():
    return load_profile("authoritative")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def offset_goal(kin: FrankaKinematics, shift=(0.15, 0.3, -0.2), yaw: float = 0.4) -> np.ndarray:
    """A TCP pose displaced and turned from the ready pose's TCP."""
    goal = kin.tcp_pose(READY_Q)
    goal[:3, 3] += np.asarray(shift)
    goal[:3, :3] = axis_angle_to_matrix([0, 0, 1], yaw) @ goal[:3, :3]
    return goal
