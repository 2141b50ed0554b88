"""One call from the current joints and a target tcp pose to a collision-free, jerk-limited joint trajectory."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from planner.collision import CollisionChecker, CollisionMargins
from planner.errors import InvalidStartError, InvalidTargetError, StartInCollisionError, TargetInCollisionError
from planner.ik import IkConfig, pose_error, solve_ik
from planner.path import PathConfig, plan_path
from planner.robot import RobotModel
from planner.scene import SceneObstacle
from planner.trajectory import JointTrajectory, TimedPath

START_LIMIT_TOLERANCE_RAD = 1e-3  # a measured start this close outside a limit is clipped onto it


@dataclass(frozen=True)
class PlannerConfig:
    margins: CollisionMargins = field(default_factory=CollisionMargins)
    ik: IkConfig = field(default_factory=IkConfig)
    path: PathConfig = field(default_factory=PathConfig)
    control_rate_hz: float = 30.0  # rate of the sampled trajectory (the robot's command rate)


PRESETS = {
    "default": PlannerConfig(),
    # Wider berth around obstacles, for scenes whose geometry is only roughly known.
    "careful": PlannerConfig(margins=CollisionMargins(safety_margin_m=0.03, self_margin_m=0.01, target_margin_m=0.01)),
}


@dataclass(frozen=True)
class PlanTimings:
    ik_ms: float
    path_ms: float
    trajectory_ms: float

    @property
    def total_ms(self) -> float:
        return self.ik_ms + self.path_ms + self.trajectory_ms


@dataclass(frozen=True)
class MotionPlan:
    start: np.ndarray  # (n,) rad
    goal: np.ndarray  # (n,) rad, the IK solution reached
    waypoints: np.ndarray  # (k, n) rad, collision-free straight segments start -> goal
    timed: TimedPath  # Ruckig timing of the waypoints (evaluate at any time)
    trajectory: JointTrajectory  # sampled at the control rate
    goal_error: tuple[float, float]  # tcp position (m) and orientation (rad) error at the goal
    timings: PlanTimings


class MotionPlanner:
    """Plans approach motions for one robot model in one static scene."""

    def __init__(
        self, robot: RobotModel, obstacles: Sequence[SceneObstacle], config: PlannerConfig | None = None
    ) -> None:
        self.robot = robot
        self.config = config or PlannerConfig()
        self.checker = CollisionChecker(robot, obstacles, self.config.margins)

    def plan(
        self, start: np.ndarray, target_tcp: np.ndarray, seed: int = 0, target_object: str | None = None
    ) -> MotionPlan:
        """Trajectory from joints `start` to the tcp pose `target_tcp` (4x4, base frame).

        `target_object` names the obstacle being approached: it gets the (smaller) target margin, as
        does any obstacle the start is already within the safety margin of (the one just left).
        The same seed gives the same plan. Raises a `PlannerError` saying what failed: the start
        (outside limits, in collision), the target (unreachable, in collision) or the search.
        """
        began = time.perf_counter()
        start = self._checked_start(start)
        target_tcp = np.asarray(target_tcp, dtype=float)
        if target_tcp.shape != (4, 4) or not np.isfinite(target_tcp).all():
            raise InvalidTargetError(f"target tcp pose must be a finite 4x4 transform, got shape {target_tcp.shape}")
        rotation = target_tcp[:3, :3]
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6 or np.linalg.det(rotation) < 0:
            raise InvalidTargetError(
                "target tcp pose: the rotation block is not a rotation matrix (orthonormal, det +1); "
                "build it from a unit quaternion"
            )
        self.checker.set_target([target_object] if target_object else [])
        self._leave_start(start, target_object)
        rng = np.random.default_rng(seed)
        ik = solve_ik(self.robot, target_tcp, start, rng, self.checker.is_free, self.config.ik)
        if ik.joints is None:
            nearest = min(ik.colliding, key=lambda q: float(np.abs(q - start).sum()))
            hint = "" if target_object else ", or name the approached object as target_object"
            raise TargetInCollisionError(
                f"target tcp pose at {np.round(target_tcp[:3, 3], 3).tolist()} m is reachable but all "
                f"{len(ik.colliding)} IK solutions found are in collision (nearest: "
                f"{self.checker.describe_collisions(nearest)}); move the target away from the obstacle or raise the "
                f"standoff{hint}"
            )
        goal = ik.joints
        ik_done = time.perf_counter()
        waypoints = plan_path(self.checker, start, goal, seed, self.config.path)
        path_done = time.perf_counter()
        timed = TimedPath(waypoints, self.robot.limits)
        trajectory = timed.sample(self.config.control_rate_hz)
        done = time.perf_counter()
        timings = PlanTimings((ik_done - began) * 1e3, (path_done - ik_done) * 1e3, (done - path_done) * 1e3)
        error = pose_error(self.robot, goal, pin.SE3(target_tcp))
        return MotionPlan(start, goal, waypoints, timed, trajectory, error, timings)

    def _leave_start(self, start: np.ndarray, target_object: str | None) -> None:
        """Raise unless `start` is free; obstacles it is already within the safety margin of become targets.

        Right after an approach (or a contact phase) the tool is nearer the object it worked on than
        the safety margin. Such an object gets the target margin for this plan, so the arm can leave
        it; the start must still keep the target margin from it and every other margin.
        """
        if self.checker.is_free(start):
            return
        near = {b for a, b in self.checker.colliding_pairs(start) if b in self.checker.obstacle_geometries}
        if near:
            self.checker.set_target(near | ({target_object} if target_object else set()))
            if self.checker.is_free(start):
                return
        raise StartInCollisionError(
            f"start configuration {np.round(start, 3).tolist()} is in collision: "
            f"{self.checker.describe_collisions(start)}; move the arm clear (e.g. back along the tool axis) "
            "or lower the margins"
        )

    def _checked_start(self, start: np.ndarray) -> np.ndarray:
        q = np.asarray(start, dtype=float)
        if q.shape != (self.robot.dof,) or not np.isfinite(q).all():
            raise InvalidStartError(f"start joints must be {self.robot.dof} finite values (rad), got {q}")
        lower, upper = self.robot.limits.lower, self.robot.limits.upper
        if (q < lower - START_LIMIT_TOLERANCE_RAD).any() or (q > upper + START_LIMIT_TOLERANCE_RAD).any():
            raise InvalidStartError(
                f"start joints outside the limits: {self.robot.limit_violations(q)}; bring the arm inside its range"
            )
        return np.clip(q, lower, upper)
