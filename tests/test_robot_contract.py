"""The `Robot` contract on the simulated xArm6 and on a robot that is not `SimRobot`; V2F on the latter."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from robot_contract import RobotContract

from v2f.errors import ConfigError
from v2f.runtime.handover import V2FConfig, V2FEpisode
from v2f.runtime.robot import Robot
from v2f.sim.episode import sim_robot
from v2f.sim.oracle import MonitorJudge, OraclePointer, OracleScene
from v2f.sim.robot import SimConfig, SimRobot
from v2f.sim.tasks import make_task


class OpaqueRobot:
    """A `Robot` that is not a `SimRobot`: it forwards the protocol and nothing else (no `model`,
    no `data`), as a driver for real hardware would."""

    def __init__(self, inner: SimRobot) -> None:
        self._inner = inner
        self.control_hz = inner.control_hz

    def reset(self, seed=None):
        return self._inner.reset(seed)

    def observe(self):
        return self._inner.observe()

    def command_tcp_pose(self, target):
        self._inner.command_tcp_pose(target)

    def command_joints(self, joints):
        self._inner.command_joints(joints)

    def command_gripper(self, closure):
        self._inner.command_gripper(closure)

    def tare(self):
        self._inner.tare()

    def step(self):
        self._inner.step()

    def kinematic_model(self):
        return self._inner.kinematic_model()


class TestSimRobot(RobotContract):
    @pytest.fixture
    def robot(self):
        robot = SimRobot(SimConfig())
        robot.reset(seed=0)
        yield robot
        robot.close()


class TestOpaqueRobot(RobotContract):
    @pytest.fixture
    def robot(self):
        inner = SimRobot(SimConfig())
        robot = OpaqueRobot(inner)
        robot.reset(seed=0)
        yield robot
        inner.close()


def test_the_runtime_imports_no_simulator():
    """`v2f.runtime` (loop, handover, policy adapter, perception) runs beside a real arm without MuJoCo."""
    code = (
        "import sys, v2f.runtime.handover, v2f.runtime.loop, v2f.runtime.policy, v2f.runtime.perception;"
        "bad = sorted(m for m in sys.modules if m == 'mujoco' or m.startswith(('mujoco.', 'v2f.sim')));"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


class Hold:
    """A contact 'policy' that keeps the tool where the handover left it."""

    class config:
        action_execute = 8

    def reset(self, handover_pose=None, seed=None):
        self.handover_pose = handover_pose

    def observe(self, observation):
        pass

    def predict_chunk(self, observation=None):
        from contact_policy.policy import Chunk

        return Chunk(np.zeros((64, 7)), np.zeros((64, 6)))


@pytest.mark.parametrize("scene", ["perceived", "oracle"])
def test_v2f_runs_end_to_end_on_a_robot_that_is_not_a_sim_robot(scene):
    from v2f.runtime.perception import PerceivedScene

    task = make_task("press")
    instance = task.sample(2)
    inner = sim_robot(task, instance)
    try:
        robot = OpaqueRobot(inner)
        assert isinstance(robot, Robot) and not hasattr(robot, "data")
        pointer = OraclePointer(instance, inner.cameras.info(inner.data, "fixed"))
        judge = MonitorJudge(task.monitor(inner.model, instance), inner)
        scene_model = PerceivedScene() if scene == "perceived" else OracleScene(inner)
        policy = Hold()
        config = V2FConfig(interaction_timeout_s=0.5)
        result = V2FEpisode(robot, pointer, policy, scene_model, judge, task.spec, config, seed=instance.seed).run(
            instance.instruction
        )
    finally:
        inner.close()
    # Holding still never presses the pump: the episode times out, after a full approach and handover.
    assert result.reason.startswith("timeout: the task was not completed"), result.reason
    assert result.scene == scene and result.stage_seconds.keys() == {"approach", "handover", "interaction"}
    expected = instance.keypoint + 0.035 * instance.normal
    assert np.linalg.norm(policy.handover_pose[:3] - expected) < 0.004


def test_a_missing_pointer_is_an_error_not_the_oracle():
    task = make_task("press")
    with pytest.raises(ConfigError, match="needs a pointer"):
        V2FEpisode(object(), None, Hold(), None, None, task.spec)
