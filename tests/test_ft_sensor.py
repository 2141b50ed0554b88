"""The wrist wrench: sign, frame, gravity and inertia compensation, taring, noise and delay."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from v2f.errors import ConfigError
from v2f.geometry import Pose
from v2f.sim.ft_sensor import WrenchNoise
from v2f.sim.robot import SimConfig, SimRobot


def _settle(robot: SimRobot, steps: int = 30) -> None:
    for _ in range(steps):
        robot.step()


def _push_at(robot: SimRobot, force_world: np.ndarray, point_world: np.ndarray) -> None:
    """An external force on the tool body at a world point (MuJoCo applies xfrc at the COM)."""
    body = robot.model.body("tool/tool").id
    torque = np.cross(point_world - robot.data.xipos[body], force_world)
    robot.data.xfrc_applied[body] = np.concatenate([force_world, torque])


def test_wrench_reports_what_the_environment_exerts_in_the_tcp_frame(quiet_robot):
    robot = quiet_robot
    applied = np.array([3.0, -2.0, 5.0])  # N, world frame, pushing the tool up and sideways
    for _ in range(3):  # a moving tool too: the compensation covers inertia, not only weight
        _push_at(robot, applied, robot.tcp_pose.position)
        robot.step()
        wrench = robot.ft.read()
        np.testing.assert_allclose(wrench[:3], robot.tcp_pose.rotation.T @ applied, atol=1e-6)
        # Applied at the tcp: no moment about it, up to the rotational inertia of the tool, which
        # the compensation leaves out (about 1e-3 N m while the arm is jolted like this).
        np.testing.assert_allclose(wrench[3:], 0.0, atol=3e-3)


def test_torque_is_about_the_tcp(quiet_robot):
    robot = quiet_robot
    applied = np.array([0.0, 0.0, 4.0])
    for _ in range(40):  # hold the load still so rotational inertia (not compensated) is nil
        tcp = robot.tcp_pose
        lever = tcp.rotation @ np.array([0.03, 0.0, 0.0])  # 3 cm along tcp x
        _push_at(robot, applied, tcp.position + lever)
        robot.step()
    tcp = robot.tcp_pose
    expected_torque = tcp.rotation.T @ np.cross(tcp.rotation @ np.array([0.03, 0.0, 0.0]), applied)
    np.testing.assert_allclose(robot.ft.read()[3:], expected_torque, atol=1e-4)


def test_gravity_compensation_holds_in_any_orientation(quiet_robot):
    robot = quiet_robot
    start = robot.tcp_pose
    tilt = np.empty(4)
    mujoco.mju_axisAngle2Quat(tilt, np.array([1.0, 0.0, 0.0]), 0.6)
    tilted = np.empty(4)
    mujoco.mju_mulQuat(tilted, tilt, start.quaternion)
    robot.command_tcp_pose(Pose(start.position, tilted))
    _settle(robot, 60)
    # Tared at the upright home pose; tilting changes the weight's direction in the sensor frame,
    # which an uncompensated sensor would report as ~4 N of force.
    assert np.linalg.norm(robot.ft.read()[:3]) < 1e-6


def test_tare_removes_a_steady_load(quiet_robot):
    robot = quiet_robot
    _push_at(robot, np.array([0.0, 0.0, 6.0]), robot.tcp_pose.position)
    _settle(robot, 60)
    assert abs(np.linalg.norm(robot.ft.read()[:3]) - 6.0) < 1e-6
    robot.tare()
    robot.step()
    assert np.linalg.norm(robot.ft.read()) < 1e-4


def test_noise_drift_and_delay_are_applied():
    noise = WrenchNoise(force_std_n=0.2, torque_std_nm=0.01, force_drift_n_per_sqrt_s=0.5, delay_s=3 / 30)
    robot = SimRobot(replace(SimConfig(render=False), wrench_noise=noise))
    readings = []
    for _ in range(90):
        robot.step()
        readings.append(robot.ft.read())
    readings = np.array(readings)
    detrended = np.diff(readings[:, :3], axis=0) / np.sqrt(2)
    assert 0.15 < detrended.std() < 0.3  # white noise std ~0.2 N (drift is much smaller per step)
    # Delay: a load applied now shows up exactly three control steps later.
    _push_at(robot, np.array([0.0, 0.0, 50.0]), robot.tcp_pose.position)
    seen = []
    for _ in range(5):
        robot.step()
        seen.append(np.linalg.norm(robot.ft.read()[:3]) > 25.0)
    assert seen == [False, False, False, True, True]
    robot.close()


def test_bad_noise_settings_are_refused():
    with pytest.raises(ConfigError, match="force_std_n"):
        WrenchNoise(force_std_n=-1.0)
    with pytest.raises(ConfigError, match="delay_s"):
        WrenchNoise(delay_s=float("nan"))
