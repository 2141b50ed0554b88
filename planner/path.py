"""Joint-space path planning with OMPL (RRTConnect by default) and path shortcutting.

OMPL plans in scaled joint coordinates x_i = r_i q_i, where r_i bounds how far joint i can move
any robot point per radian (`CollisionChecker.displacement_radii`). In those coordinates OMPL's
discrete motion check at a resolution of `step / sqrt(n)` never lets a robot point move more
than `step` between two checked states.

Search and shortcutting run with a step `exploration_step_factor` times the conservative one
(`CollisionChecker.motion_step_m`), which is several times quicker; the resulting path is then
checked conservatively, segment by segment, and only if that fails is the search repeated at the
conservative step, where every edge OMPL accepts already keeps the margins. Either way the path
returned has passed the conservative check (see `planner.collision`).

Joints with more than a turn of travel (the xArm6's joints 1, 4 and 6 have +-2 pi) are bounded to
the span of start and goal plus half a turn on each side: a path that winds a joint round a
whole extra turn is never the one wanted, and the smaller space is quicker to search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

from planner.collision import CollisionChecker
from planner.errors import NoPathError, PlannerError

PLANNERS = {
    "RRTConnect": og.RRTConnect,
    "RRT": og.RRT,
    "RRTstar": og.RRTstar,
    "BKPIECE1": og.BKPIECE1,
    "LBKPIECE1": og.LBKPIECE1,
    "KPIECE1": og.KPIECE1,
    "PRM": og.PRM,
    "BITstar": og.BITstar,
}
LOG_LEVELS = {"none": ou.LOG_NONE, "error": ou.LOG_ERROR, "warn": ou.LOG_WARN, "info": ou.LOG_INFO}


@dataclass(frozen=True)
class PathConfig:
    planner: str = "RRTConnect"  # a key of PLANNERS
    time_budget_s: float = 1.0  # for OMPL's search
    shortcut_rounds: int = 3  # rounds of vertex reduction and partial shortcuts (counted, not timed: deterministic)
    try_direct: bool = True  # first check the straight joint motion start -> goal
    exploration_step_factor: float = 6.0  # search at this multiple of the conservative motion step
    log_level: str = "warn"  # OMPL's own messages: none | error | warn | info

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise PlannerError(f"unknown OMPL planner {self.planner!r}; choose one of {', '.join(PLANNERS)}")
        if self.log_level not in LOG_LEVELS:
            raise PlannerError(f"unknown OMPL log level {self.log_level!r}; choose one of {', '.join(LOG_LEVELS)}")
        if self.time_budget_s <= 0:
            raise PlannerError(f"path planning time budget must be > 0 s, got {self.time_budget_s}")


def plan_path(
    checker: CollisionChecker, start: np.ndarray, goal: np.ndarray, seed: int, config: PathConfig | None = None
) -> np.ndarray:
    """Collision-free joint waypoints (k, n) from `start` to `goal`, both assumed free; straight between them."""
    config = config or PathConfig()
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    if config.try_direct and checker.motion_is_free(start, goal):
        return np.stack([start, goal])
    if config.exploration_step_factor > 1.0:
        step = checker.motion_step_m * config.exploration_step_factor
        waypoints = _search(checker, start, goal, seed, config, step)
        if checker.path_is_free(waypoints):
            return waypoints
    return _search(checker, start, goal, seed, config, checker.motion_step_m)


def _search(
    checker: CollisionChecker, start: np.ndarray, goal: np.ndarray, seed: int, config: PathConfig, step_m: float
) -> np.ndarray:
    limits = checker.robot.limits
    radii = np.maximum(checker.displacement_radii, 1e-3)
    n = len(start)
    lower, upper = limits.lower.copy(), limits.upper.copy()
    wide = upper - lower > 2 * np.pi
    lower[wide] = np.maximum(lower[wide], np.minimum(start, goal)[wide] - np.pi)
    upper[wide] = np.minimum(upper[wide], np.maximum(start, goal)[wide] + np.pi)

    ou.setLogLevel(ou.LOG_NONE)
    # Re-seeding OMPL's seed generator makes every planner and simplifier built below draw the same
    # numbers for the same seed. OMPL logs that seeding "already started" in this process; it
    # still re-seeds, so the message is silenced rather than shown on every plan.
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    ou.setLogLevel(LOG_LEVELS[config.log_level])

    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(lower[i] * radii[i]))
        bounds.setHigh(i, float(upper[i] * radii[i]))
    space.setBounds(bounds)
    info = ob.SpaceInformation(space)
    is_free = checker.is_free

    def valid(state: ob.State) -> bool:
        return is_free(np.array([state[i] for i in range(n)]) / radii)

    info.setStateValidityChecker(valid)
    resolution = step_m / math.sqrt(n)  # an L2 step whose weighted L1 length is <= step_m
    info.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    info.setup()

    problem = ob.ProblemDefinition(info)
    start_state, goal_state = info.allocState(), info.allocState()
    for i in range(n):
        start_state[i] = float(start[i] * radii[i])
        goal_state[i] = float(goal[i] * radii[i])
    problem.setStartAndGoalStates(start_state, goal_state)
    planner = PLANNERS[config.planner](info)
    planner.setProblemDefinition(problem)
    planner.setup()
    planner.solve(config.time_budget_s)
    if not problem.hasExactSolution():
        raise NoPathError(
            f"{config.planner} found no collision-free path in {config.time_budget_s:g} s; the goal may be enclosed "
            "by obstacles: raise the time budget, lower the safety margin or move the obstacles"
        )
    path = problem.getSolutionPath()
    _shortcut(og.PathSimplifier(info), path, config.shortcut_rounds)
    states = [path.getState(i) for i in range(path.getStateCount())]
    waypoints = np.array([[state[i] for i in range(n)] for state in states]) / radii
    waypoints[0], waypoints[-1] = start, goal  # exact, not rescaled
    return waypoints


def _shortcut(simplifier: og.PathSimplifier, path: og.PathGeometric, rounds: int) -> None:
    # OMPL's simplify() ends with B-spline smoothing, which adds many closely spaced vertices (bad for
    # a trajectory that follows the path) and is bounded by wall time (not reproducible). These are
    # its shortcutting steps alone, a fixed number of times.
    simplifier.reduceVertices(path)
    simplifier.collapseCloseVertices(path)
    for _ in range(rounds):
        shortened = simplifier.partialShortcutPath(path)
        reduced = simplifier.reduceVertices(path)
        if not (shortened or reduced):
            break
