"""Errors the planner raises on purpose; each says what is wrong and what to try."""

from __future__ import annotations

import numpy as np


class PlannerError(Exception):
    """Base of every planner error (the CLI prints these in one line and exits with status 2)."""


class ModelError(PlannerError, ValueError):
    """The robot MJCF is missing, malformed or lacks a named joint or frame."""


class InvalidStartError(PlannerError, ValueError):
    """The start configuration is malformed or outside the joint limits."""


class InvalidTargetError(PlannerError, ValueError):
    """The target pose is malformed (not a finite rigid transform)."""


class StartInCollisionError(PlannerError):
    """The start configuration is closer than its margin to an obstacle or to the robot itself."""


class UnreachableTargetError(PlannerError):
    """No IK seed reached the target pose; carries the smallest residual found."""

    def __init__(self, position: np.ndarray, position_residual_m: float, orientation_residual_rad: float, seeds: int):
        self.position_residual_m = position_residual_m
        self.orientation_residual_rad = orientation_residual_rad
        super().__init__(
            f"target tcp pose at {np.round(position, 3).tolist()} m is out of reach: the best of {seeds} IK seeds "
            f"stops {position_residual_m * 1000:.1f} mm and {np.degrees(orientation_residual_rad):.1f} deg from it; "
            "move the target closer to the base or tilt it towards the arm"
        )


class TargetInCollisionError(PlannerError):
    """The target pose is reachable, but every IK solution found is in collision."""


class NoPathError(PlannerError):
    """The path planner found no collision-free path within its time budget."""
