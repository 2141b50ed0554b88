"""What every `v2f.runtime.robot.Robot` must do, as a test suite any implementation can be run against.

To check a new robot, subclass `RobotContract` in a test module and give it a `robot` fixture that
yields a fresh, reset instance (and closes it afterwards)::

    class TestMyArm(RobotContract):
        @pytest.fixture
        def robot(self):
            arm = MyArm(config)
            yield arm
            arm.close()

The suite moves the arm only by a few centimetres in free space above its home pose, never into
contact, so it is safe on hardware with a clear workspace. Class attributes set the tolerances
a real arm needs (`time_tolerance_s` for wall-clock step timing, `tracking_tolerance_m`, ...).
"""

from __future__ import annotations

import numpy as np
import pytest

from v2f.errors import CommandError
from v2f.geometry import Pose
from v2f.runtime.robot import Observation, Robot

UP_1CM = np.array([0.0, 0.0, 0.01])


def _observation_equal(a: Observation, b: Observation) -> None:
    np.testing.assert_array_equal(a.joints, b.joints)
    np.testing.assert_array_equal(a.tcp_pose.as_vector(), b.tcp_pose.as_vector())
    np.testing.assert_array_equal(a.wrench_tcp, b.wrench_tcp)
    np.testing.assert_array_equal(a.rgb_fixed, b.rgb_fixed)
    np.testing.assert_array_equal(a.depth_fixed, b.depth_fixed)
    np.testing.assert_array_equal(a.rgb_wrist, b.rgb_wrist)


def _rigid(transform: np.ndarray) -> bool:
    rotation = transform[:3, :3]
    return (
        transform.shape == (4, 4)
        and np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
        and np.isclose(np.linalg.det(rotation), 1.0, atol=1e-6)
        and np.allclose(transform[3], [0, 0, 0, 1])
    )


class RobotContract:
    """The contract. Tolerances are class attributes so that a real arm can loosen them."""

    time_tolerance_s = 1e-6  # per control step; a real arm's clock jitters by milliseconds
    deterministic_reset = True  # a simulator must reproduce an episode from its seed; hardware cannot
    tracking_tolerance_m = 0.005
    tare_tolerance_n = 1.0  # |force| right after a tare at rest (sensor noise)
    fk_tolerance_m = 0.002  # reported tcp vs the kinematic model's forward kinematics of the reported joints
    settle_s = 2.0

    # -- the protocol and the observation --------------------------------------------------------

    def test_it_is_a_robot(self, robot):
        assert isinstance(robot, Robot)
        assert robot.control_hz > 0

    def test_every_observation_field_has_its_shape_type_and_unit(self, robot):
        obs = robot.observe()
        for image, camera in ((obs.rgb_fixed, obs.fixed_camera), (obs.rgb_wrist, obs.wrist_camera)):
            assert image.dtype == np.uint8 and image.shape == (camera.height, camera.width, 3)
            k = camera.intrinsics
            assert k.shape == (3, 3) and k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1
            assert 0 < k[0, 2] < camera.width and 0 < k[1, 2] < camera.height
            assert _rigid(camera.base_from_camera)
        depth = obs.depth_fixed
        assert depth.dtype == np.float32 and depth.shape == obs.rgb_fixed.shape[:2]
        assert np.isfinite(depth).all() and (depth >= 0).all()
        valid = depth[depth > 0]
        assert valid.size > 0.5 * depth.size, "most of the fixed camera's pixels should carry depth"
        assert 0.1 < np.median(valid) < 5.0, "depth is in metres"
        assert obs.tcp_pose.position.shape == (3,) and obs.tcp_pose.quaternion.shape == (4,)
        assert np.isclose(np.linalg.norm(obs.tcp_pose.quaternion), 1.0, atol=1e-6)
        assert obs.tcp_velocity.shape == (6,) and np.isfinite(obs.tcp_velocity).all()
        assert 0.0 <= obs.gripper <= 1.0
        assert obs.wrench_tcp.shape == (6,) and np.isfinite(obs.wrench_tcp).all()
        assert obs.joints.shape == (6,) and np.isfinite(obs.joints).all()

    def test_the_fixed_camera_sees_the_table_in_the_base_frame(self, robot):
        """Depth, intrinsics and extrinsics agree: the middle of the image deprojects onto the work
        surface (z near 0 in the base frame), in front of the robot."""
        obs = robot.observe()
        camera = obs.fixed_camera
        v, u = camera.height // 2, camera.width // 2
        z = float(obs.depth_fixed[v, u])
        ray = np.linalg.solve(camera.intrinsics, [u, v, 1.0])
        point = camera.base_from_camera[:3, :3] @ (ray * z) + camera.base_from_camera[:3, 3]
        assert -0.02 < point[2] < 0.3 and point[0] > 0.1, point

    def test_the_reported_tcp_is_the_kinematic_models_tcp_at_the_reported_joints(self, robot):
        obs = robot.observe()
        model = robot.kinematic_model()
        assert model.dof == 6 and model.within_limits(obs.joints, tolerance=1e-3)
        fk = model.frame_pose(obs.joints)
        assert np.linalg.norm(fk[:3, 3] - obs.tcp_pose.position) < self.fk_tolerance_m
        assert np.allclose(fk[:3, :3], obs.tcp_pose.rotation, atol=1e-3)

    # -- reset and time --------------------------------------------------------------------------

    def test_reset_with_a_seed_reproduces_the_episode(self, robot):
        if not self.deterministic_reset:
            pytest.skip("this robot cannot reproduce an episode from a seed")
        first = [robot.reset(seed=7)]
        robot.command_tcp_pose(Pose(first[0].tcp_pose.position + UP_1CM, first[0].tcp_pose.quaternion))
        for _ in range(5):
            robot.step()
            first.append(robot.observe())
        second = [robot.reset(seed=7)]
        robot.command_tcp_pose(Pose(second[0].tcp_pose.position + UP_1CM, second[0].tcp_pose.quaternion))
        for _ in range(5):
            robot.step()
            second.append(robot.observe())
        for a, b in zip(first, second, strict=True):
            _observation_equal(a, b)

    def test_a_step_lasts_one_control_period(self, robot):
        period = 1.0 / robot.control_hz
        times = [robot.observe().time_s]
        for _ in range(10):
            robot.step()
            times.append(robot.observe().time_s)
        np.testing.assert_allclose(np.diff(times), period, atol=self.time_tolerance_s)

    # -- commands --------------------------------------------------------------------------------

    def test_a_tcp_target_a_few_centimetres_away_is_reached_and_the_velocity_points_there(self, robot):
        start = robot.observe().tcp_pose
        goal = Pose(start.position + np.array([0.02, -0.02, 0.03]), start.quaternion)
        robot.command_tcp_pose(goal)
        for _ in range(3):
            robot.step()
        moving = robot.observe()
        assert moving.tcp_velocity[:3] @ (goal.position - start.position) > 0, "velocity is in the base frame"
        for _ in range(int(self.settle_s * robot.control_hz)):
            robot.step()
        assert np.linalg.norm(robot.observe().tcp_pose.position - goal.position) < self.tracking_tolerance_m

    def test_joint_targets_are_reached(self, robot):
        start = robot.observe().joints
        goal = start + np.array([0.05, -0.05, 0.05, 0.0, 0.05, 0.1])
        robot.command_joints(goal)
        for _ in range(int(self.settle_s * robot.control_hz)):
            robot.step()
        assert np.abs(robot.observe().joints - goal).max() < 0.01

    @pytest.mark.parametrize(
        "target",
        [
            "nan position",
            "non-unit quaternion",
            "out of reach",
        ],
    )
    def test_an_impossible_tcp_target_is_refused_and_nothing_moves(self, robot, target):
        pose = robot.observe().tcp_pose
        bad = {
            "nan position": Pose(np.array([np.nan, 0.0, 0.2]), pose.quaternion),
            "non-unit quaternion": Pose(pose.position, pose.quaternion * 2.0),
            "out of reach": Pose(np.array([2.0, 0.0, 0.3]), pose.quaternion),
        }[target]
        self._refused_without_motion(robot, lambda: robot.command_tcp_pose(bad))

    @pytest.mark.parametrize("joints", [[np.nan] * 6, [0.0] * 5, [10.0, 0, 0, 0, 0, 0]])
    def test_an_impossible_joint_target_is_refused_and_nothing_moves(self, robot, joints):
        self._refused_without_motion(robot, lambda: robot.command_joints(np.array(joints)))

    @pytest.mark.parametrize("closure", [-0.1, 1.5, float("nan")])
    def test_a_gripper_closure_outside_zero_to_one_is_refused(self, robot, closure):
        with pytest.raises(CommandError):
            robot.command_gripper(closure)

    def _refused_without_motion(self, robot, command) -> None:
        before = robot.observe()
        with pytest.raises(CommandError):
            command()
        for _ in range(10):
            robot.step()
        after = robot.observe()
        assert np.linalg.norm(after.tcp_pose.position - before.tcp_pose.position) < 1e-3

    # -- the force sensor ------------------------------------------------------------------------

    def test_tare_zeroes_the_wrench_at_rest(self, robot):
        pose = robot.observe().tcp_pose
        robot.command_tcp_pose(Pose(pose.position + 2 * UP_1CM, pose.quaternion))
        for _ in range(int(self.settle_s * robot.control_hz)):
            robot.step()
        robot.tare()
        robot.step()
        assert np.linalg.norm(robot.observe().wrench_tcp[:3]) < self.tare_tolerance_n
