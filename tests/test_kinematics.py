"""The MJCF arm against the manufacturer's published kinematics table."""

import mujoco
import numpy as np
import pytest

from v2f.sim.model import ARM_JOINTS, TOOLS, build_robot_spec
from v2f.sim.published_kinematics import EFFORT, LOWER, UPPER, XARM6_JOINTS, flange_transform, random_joints


@pytest.fixture(scope="module")
def arm():
    model = build_robot_spec("pusher").compile()
    return model, mujoco.MjData(model)


def test_published_table_puts_flange_where_the_datasheet_says():
    transform = flange_transform(np.zeros(6))
    np.testing.assert_allclose(transform[:3, 3], [0.207, 0.0, 0.112], atol=1e-5)
    np.testing.assert_allclose(transform[:3, 2], [0.0, 0.0, -1.0], atol=1e-4)  # flange z points down


def test_model_matches_published_forward_kinematics(arm):
    model, data = arm
    flange = model.site("flange").id
    for q in random_joints(np.random.default_rng(1), 200):
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        reference = flange_transform(q)
        np.testing.assert_allclose(data.site_xpos[flange], reference[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), reference[:3, :3], atol=1e-6)


def test_model_limits_and_efforts_are_the_published_ones(arm):
    model, _ = arm
    for name, joint, lower, upper, effort in zip(ARM_JOINTS, XARM6_JOINTS, LOWER, UPPER, EFFORT, strict=True):
        index = model.joint(name).id
        np.testing.assert_allclose(model.jnt_range[index], [lower, upper], atol=1e-5)
        np.testing.assert_allclose(model.actuator(name).ctrlrange, [-effort, effort])
        np.testing.assert_allclose(model.jnt_actfrcrange[index], [-effort, effort])
        assert joint.effort == effort


@pytest.mark.parametrize("tool", TOOLS)
def test_every_tool_mounts_after_the_sensor_with_a_tcp(tool):
    model = build_robot_spec(tool).compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    tcp = data.site("tool/tcp").xpos
    flange = data.site("flange").xpos
    assert tcp[2] < flange[2] - 0.05  # below the flange at q = 0 (tool points down)
    sensor_body = model.body("ft_sensor").id
    tool_body = model.body("tool/tool").id
    assert model.body_parentid[tool_body] == sensor_body
    assert model.body_subtreemass[sensor_body] > model.body_mass[sensor_body]
