"""Shared fixtures: small simulated robots built once per test module where state allows."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from v2f.sim.ft_sensor import WRENCH_NOISE_PRESETS
from v2f.sim.robot import SimConfig, SimRobot


@pytest.fixture
def quiet_robot():
    """A pusher-equipped robot without cameras or sensor noise (fast, exact)."""
    robot = SimRobot(SimConfig(wrench_noise=WRENCH_NOISE_PRESETS["none"], render=False))
    yield robot
    robot.close()
