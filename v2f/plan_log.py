"""Logs a motion plan to a Rerun recording: scene, target, tcp path, arm skeleton and joint curves over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import rerun as rr

from planner import HeightField, MotionPlan, MotionPlanner, SceneObstacle

OBSTACLE_COLOUR = (150, 150, 160, 120)
PATH_COLOUR = (40, 120, 230)
ARM_COLOUR = (230, 120, 40)


def log_plan(path: Path, planner: MotionPlanner, plan: MotionPlan, target_tcp: np.ndarray) -> Path:
    """Write `plan` (from `planner`, towards the 4x4 `target_tcp`) to the Rerun file `path` (.rrd)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    recording = rr.RecordingStream("v2f_plan")
    recording.save(path)
    recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for obstacle in planner.checker.obstacles:
        recording.log(f"world/obstacles/{obstacle.name}", _primitive(obstacle), static=True)
    recording.log(
        "world/target",
        rr.Transform3D(translation=target_tcp[:3, 3], mat3x3=target_tcp[:3, :3]),
        rr.TransformAxes3D(axis_length=0.05),
        static=True,
    )
    robot = planner.robot
    waypoint_tcp = np.array([robot.frame_pose(q)[:3, 3] for q in plan.waypoints])
    recording.log("world/waypoints", rr.Points3D(waypoint_tcp, radii=0.008, colors=PATH_COLOUR), static=True)
    trajectory = plan.trajectory
    tcp = np.array([robot.frame_pose(q)[:3, 3] for q in trajectory.positions])
    recording.log("world/tcp_path", rr.LineStrips3D([tcp], colors=PATH_COLOUR, radii=0.002), static=True)

    for k, time_s in enumerate(trajectory.times_s):
        recording.set_time("time", duration=float(time_s))
        q = trajectory.positions[k]
        recording.log("world/arm", rr.LineStrips3D([_skeleton(robot, q)], colors=ARM_COLOUR, radii=0.01))
        recording.log("world/tcp", rr.Points3D(tcp[k : k + 1], radii=0.01, colors=ARM_COLOUR))
        for i, name in enumerate(robot.arm_joints):
            recording.log(f"joints/position/{name}", rr.Scalars(q[i]))
            recording.log(f"joints/velocity/{name}", rr.Scalars(trajectory.velocities[k, i]))
    recording.flush()
    return path


def _skeleton(robot, q: np.ndarray) -> np.ndarray:
    """Joint origins from the base to the tcp, base frame."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    points = [np.zeros(3)] + [data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
    return np.array([*points, robot.frame_pose(q)[:3, 3]])


def _primitive(obstacle: SceneObstacle):
    if isinstance(obstacle, HeightField):
        return _columns(obstacle)
    w, x, y, z = obstacle.quaternion
    rotation = rr.Quaternion(xyzw=[x, y, z, w])
    position = np.asarray(obstacle.position, dtype=float)
    s = obstacle.size
    if obstacle.shape == "box":
        return rr.Boxes3D(centers=[position], half_sizes=[s[:3]], quaternions=[rotation], colors=OBSTACLE_COLOUR)
    if obstacle.shape == "cylinder":
        return rr.Cylinders3D(
            lengths=[2 * s[1]], radii=[s[0]], centers=[position], quaternions=[rotation], colors=OBSTACLE_COLOUR
        )
    if obstacle.shape == "capsule":
        # Rerun's capsule runs from its origin along +z; MuJoCo's is centred.
        axis = pin.Quaternion(w, x, y, z).matrix()[:, 2]
        start = position - s[1] * axis
        return rr.Capsules3D(
            lengths=[2 * s[1]], radii=[s[0]], translations=[start], quaternions=[rotation], colors=OBSTACLE_COLOUR
        )
    return rr.Ellipsoids3D(centers=[position], half_sizes=[[s[0]] * 3], colors=OBSTACLE_COLOUR)


def _columns(field: HeightField) -> rr.Boxes3D:
    """The cells that hold something, as boxes from the field's floor to their tops."""
    rows, cols = np.nonzero(field.heights > field.heights.min())
    tops = field.heights[rows, cols]
    centres = np.column_stack(
        [
            field.origin[0] + (cols + 0.5) * field.cell_m,
            field.origin[1] + (rows + 0.5) * field.cell_m,
            (tops + field.min_height) / 2,
        ]
    )
    half_sizes = np.column_stack([np.full((len(tops), 2), field.cell_m / 2), (tops - field.min_height) / 2])
    return rr.Boxes3D(centers=centres, half_sizes=half_sizes, colors=OBSTACLE_COLOUR)
