"""The small controllers of the V2F stages that are not the policy: follow a planned trajectory, settle."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from v2f.geometry import Pose, rotation_error
from v2f.runtime.robot import Command, Observation


class JointTrajectoryController:
    """Commands the rows of a joint trajectory sampled at the control rate, one per period."""

    def __init__(self, positions: np.ndarray, gripper: float = 0.0) -> None:
        self.positions = np.asarray(positions, dtype=float)
        self.gripper = gripper
        self._row = 0
        self.done = len(self.positions) == 0

    def act(self, obs: Observation) -> Command:
        command = Command(gripper=self.gripper, joints=self.positions[self._row])
        self._row += 1
        self.done = self._row >= len(self.positions)
        return command


@dataclass(frozen=True)
class SettleTolerances:
    position_m: float = 0.004
    orientation_rad: float = 0.05
    speed_m_s: float = 0.01


class SettleController:
    """Holds `goal` until the tcp is within the tolerances and at rest, then calls `on_settled` once
    (the handover re-tares the sensor there) and finishes after one more period."""

    def __init__(
        self,
        goal: Pose,
        tolerances: SettleTolerances,
        gripper: float = 0.0,
        on_settled: Callable[[Observation], None] = lambda _: None,
    ) -> None:
        self.goal, self.tolerances, self.gripper, self.on_settled = goal, tolerances, gripper, on_settled
        self.done = False
        self.errors: tuple[float, float] | None = None  # position (m) and angle (rad) error when it settled

    def act(self, obs: Observation) -> Command:
        tol = self.tolerances
        position_error = float(np.linalg.norm(obs.tcp_pose.position - self.goal.position))
        angle_error = float(np.linalg.norm(rotation_error(self.goal.rotation, obs.tcp_pose.rotation)))
        speed = float(np.linalg.norm(obs.tcp_velocity[:3]))
        if (
            not self.done
            and position_error < tol.position_m
            and angle_error < tol.orientation_rad
            and speed < tol.speed_m_s
        ):
            self.done, self.errors = True, (position_error, angle_error)
            self.on_settled(obs)
        return Command(self.goal, self.gripper)
