"""Inverse kinematics for a tcp pose: damped least squares from several seeds, inside the joint limits.

Seeds are the current configuration first, then uniform random configurations from the caller's
generator. Every seed that converges gives a candidate; candidates are moved by whole turns
towards the current configuration where the limits allow (joints with a +-2 pi range reach the
same pose at q and q +- 2 pi). Once one candidate is collision-free, a few more seeds look for a
nearer one, and the nearest (L1 joint distance) is returned. A seed that stops making progress
(stuck on a joint limit) is abandoned early, so an unreachable pose fails quickly (docs/results.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.errors import UnreachableTargetError
from planner.robot import RobotModel


@dataclass(frozen=True)
class IkConfig:
    position_tolerance_m: float = 1e-4
    orientation_tolerance_rad: float = 1e-3
    max_iterations: int = 150  # per seed
    max_seeds: int = 128  # including the current configuration; all are tried before a target is unreachable
    extra_seeds: int = 3  # seeds tried after the first collision-free solution, looking for a nearer one
    damping: float = 1e-4  # Levenberg-Marquardt damping: damping + error_damping * |error|^2
    error_damping: float = 0.1
    max_step_rad: float = 0.5  # largest joint change per iteration
    stall_iterations: int = 12  # abandon a seed after this many iterations without 1 % progress


@dataclass(frozen=True)
class IkResult:
    joints: np.ndarray | None  # (n,) rad: the collision-free solution nearest the current joints, or None
    free: tuple[np.ndarray, ...]  # every distinct collision-free solution found
    colliding: tuple[np.ndarray, ...]  # distinct solutions that are in collision
    seeds_tried: int


def pose_error(robot: RobotModel, q: np.ndarray, target: pin.SE3) -> tuple[float, float]:
    """(position error m, orientation error rad) of the tcp at `q` from `target`."""
    current = pin.SE3(robot.frame_pose(q))
    return float(np.linalg.norm(current.translation - target.translation)), float(
        np.linalg.norm(pin.log3(current.rotation.T @ target.rotation))
    )


def solve_ik(
    robot: RobotModel,
    target_tcp: np.ndarray,
    current: np.ndarray,
    rng: np.random.Generator,
    is_free: Callable[[np.ndarray], bool],
    config: IkConfig | None = None,
) -> IkResult:
    """Solutions for `target_tcp` (4x4, base frame); `joints` is the free one nearest `current`.

    Raises `UnreachableTargetError` (with the smallest residual reached) when no seed converges;
    when every solution collides, `joints` is None and `colliding` holds them.
    """
    config = config or IkConfig()
    target = pin.SE3(np.asarray(target_tcp, dtype=float))
    limits = robot.limits
    free: list[np.ndarray] = []
    colliding: list[np.ndarray] = []
    best = (np.inf, np.inf)
    seeds_tried = 0
    last_seed = config.max_seeds
    for seed_index in range(config.max_seeds):
        if seed_index >= last_seed:
            break
        seed = current if seed_index == 0 else rng.uniform(limits.lower, limits.upper)
        seeds_tried += 1
        q, residual = _descend(robot, target, seed, config)
        if q is None:
            if residual[0] + 0.1 * residual[1] < best[0] + 0.1 * best[1]:
                best = residual
            continue
        q = _nearest_turn(q, current, limits.lower, limits.upper)
        if any(np.abs(q - other).max() < 1e-3 for other in free + colliding):
            continue
        if is_free(q):
            free.append(q)
            last_seed = min(last_seed, seed_index + 1 + config.extra_seeds)
        else:
            colliding.append(q)
    if not free and not colliding:
        raise UnreachableTargetError(target.translation, best[0], best[1], seeds_tried)
    chosen = min(free, key=lambda q: float(np.abs(q - current).sum())) if free else None
    return IkResult(chosen, tuple(free), tuple(colliding), seeds_tried)


def _descend(
    robot: RobotModel, target: pin.SE3, seed: np.ndarray, config: IkConfig
) -> tuple[np.ndarray | None, tuple[float, float]]:
    model, data, frame = robot.model, robot.data, robot.tcp_frame
    lower, upper = robot.limits.lower, robot.limits.upper
    q = np.clip(np.asarray(seed, dtype=float).copy(), lower, upper)
    eye = np.eye(6)
    error_p = error_r = np.inf
    best, best_iteration = np.inf, 0
    for iteration in range(config.max_iterations):
        pin.computeJointJacobians(model, data, q)  # runs the forward kinematics too
        current = pin.updateFramePlacement(model, data, frame)
        # Error in the tcp frame: log of current^-1 * target (the twist that moves current onto target).
        error = pin.log6(current.actInv(target)).vector
        error_p, error_r = float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:]))
        if error_p < config.position_tolerance_m and error_r < config.orientation_tolerance_rad:
            return q, (error_p, error_r)
        # A seed that stops improving is stuck (usually against a joint limit): give up on it early.
        if error_p + 0.1 * error_r < 0.99 * best:
            best, best_iteration = error_p + 0.1 * error_r, iteration
        elif iteration - best_iteration > config.stall_iterations:
            break
        jacobian = pin.getFrameJacobian(model, data, frame, pin.LOCAL)
        # As in Pinocchio's IK example (-Jlog6(...) J and a step of -J^T(...)^-1 e): the two signs cancel.
        jacobian = pin.Jlog6(target.actInv(current)) @ jacobian
        damping = config.damping + config.error_damping * float(error @ error)
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping * eye, error)
        # Joints pressed against a limit cannot help: solve again without them, so the others do the work
        # instead of the step being clipped away.
        blocked = ((q <= lower) & (step < 0)) | ((q >= upper) & (step > 0))
        if blocked.any():
            jacobian[:, blocked] = 0.0
            step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping * eye, error)
        largest = np.abs(step).max()
        if largest > config.max_step_rad:
            step *= config.max_step_rad / largest
        q = np.clip(q + step, lower, upper)
    return None, (error_p, error_r)


def _nearest_turn(q: np.ndarray, reference: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """`q` with whole turns added or removed per joint to come nearest `reference`, within the limits."""
    out = q.copy()
    for i in range(len(q)):
        turns = np.round((reference[i] - q[i]) / (2 * np.pi))
        for k in (turns, turns - np.sign(turns)) if turns else ():
            candidate = q[i] + 2 * np.pi * k
            if lower[i] <= candidate <= upper[i]:
                out[i] = candidate
                break
    return out
