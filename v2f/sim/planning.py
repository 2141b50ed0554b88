"""The planner for this robot: xArm6 limits, scene objects as obstacles, and a planner built from the sim's MJCF.

`planner/` knows nothing of v2f (it takes an MJCF path and plain data); this module is where the
simulator's descriptions are turned into that data.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from planner import JointLimits, MotionPlanner, Obstacle, PlannerConfig, RobotModel
from v2f.sim.model import ARM_JOINTS, TABLE, TCP_SITE, SceneObject, write_robot_mjcf
from v2f.sim.published_kinematics import JOINT_SPEED_LIMIT, LOWER, UPPER

# UFACTORY publishes position and speed limits only. Acceleration and jerk bound the approach
# motions: gentle enough that the simulator's joint PD tracks them within a few millimetres at
# the tool, quick enough that a typical approach takes one to two seconds.
APPROACH_ACCELERATION = 6.0  # rad/s^2, every joint
APPROACH_JERK = 40.0  # rad/s^3, every joint


def xarm6_limits(
    velocity: float = JOINT_SPEED_LIMIT, acceleration: float = APPROACH_ACCELERATION, jerk: float = APPROACH_JERK
) -> JointLimits:
    """The published position and speed limits with the approach acceleration and jerk bounds."""
    n = len(ARM_JOINTS)
    return JointLimits(LOWER.copy(), UPPER.copy(), np.full(n, velocity), np.full(n, acceleration), np.full(n, jerk))


def obstacle(obj: SceneObject) -> Obstacle:
    return Obstacle(obj.name, obj.shape, tuple(obj.size), tuple(obj.position), tuple(obj.quaternion))


def scene_obstacles(objects: Iterable[SceneObject], include_table: bool = True) -> tuple[Obstacle, ...]:
    """Obstacles for the colliding scene objects (visual-only ones are left out), table first."""
    chosen = [TABLE] if include_table else []
    chosen += [obj for obj in objects if getattr(obj, "collide", True)]
    return tuple(obstacle(obj) for obj in chosen)


def robot_model(tool: str, mjcf_path: Path | None = None, limits: JointLimits | None = None) -> RobotModel:
    """The planner's model of the arm with `tool`, read from the same MJCF the simulator builds.

    The file is written to `mjcf_path`, or to a temporary directory (the model is read at once).
    """
    limits = limits or xarm6_limits()
    if mjcf_path is not None:
        write_robot_mjcf(tool, mjcf_path)
        return RobotModel(mjcf_path, limits, ARM_JOINTS, tcp_frame=TCP_SITE, flange_frame="flange")
    with tempfile.TemporaryDirectory(prefix="v2f-robot-") as directory:
        path = write_robot_mjcf(tool, Path(directory) / f"xarm6_{tool}.xml")
        return RobotModel(path, limits, ARM_JOINTS, tcp_frame=TCP_SITE, flange_frame="flange")


def motion_planner(
    tool: str, objects: Iterable[SceneObject] = (), config: PlannerConfig | None = None
) -> MotionPlanner:
    """A planner for the arm with `tool` among `objects` (and the table)."""
    return MotionPlanner(robot_model(tool), scene_obstacles(objects), config)
