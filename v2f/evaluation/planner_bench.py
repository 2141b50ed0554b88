"""`v2f bench planner`: plan approach motions to seeded random targets and execute them in MuJoCo.

Targets are tcp poses over the table, tool pointing down (tilted up to 30 degrees): half of them
at a standoff above the top of a scene object (the approach the handover makes, with that object
named as the planner's target), half anywhere in the free space above the table. A target counts
as reachable when a collision-free IK solution exists (found with many more seeds than the
planner gets, from an independent generator); only reachable targets are kept.

The planner's obstacles (`scene`): "perceived" (the default) are what `PerceivedScene` makes of
the fixed camera's RGB-D frame, rendered once with the arm at home before the first target, as
V2F perceives its scene once, at home, before the approach; each object approach names the
perceived target part around the target's xy. "oracle" are the simulator's exact primitives,
with the object itself named as the target. Either way the targets are drawn with the exact
geometry, so both scenes are measured on the same targets.

The simulated arm goes from wherever the previous motion left it (the measured joints) to each
target, following the planned trajectory with its joint controller at 30 Hz, then holds the goal
for half a second. Any contact between a robot geom and a geom of any other body (the world's
table and objects, or any free or sprung body) at any physics substep during that time is an
unintended contact: an independent check of the planner's collision model and, with the
perceived scene, of perception.

Then come requests that must fail, each within a second and with the error that names the
problem: targets out of reach, targets inside an object, and starts in collision.

The obstacles are `benchmark_objects()`: a representative tabletop (boxes, cylinders, a bottle,
a socket block, a vase). Swap that function for the task scenes' objects once those settle.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from planner import (
    IkConfig,
    MotionPlanner,
    PlannerConfig,
    PlannerError,
    StartInCollisionError,
    TargetInCollisionError,
    UnreachableTargetError,
    limit_ratios,
    solve_ik,
)
from v2f.errors import ConfigError
from v2f.runtime.perception import HeightMap, PerceivedScene
from v2f.sim.ft_sensor import WRENCH_NOISE_PRESETS
from v2f.sim.model import ARM_ROOT_BODY, SceneObject, WorldConfig
from v2f.sim.planning import motion_planner
from v2f.sim.robot import SimConfig, SimRobot

STANDOFF_M = (0.02, 0.06)  # tcp height above an object's top, for object approaches
FREE_SPACE = {"x": (0.25, 0.65), "y": (-0.40, 0.40), "z": (0.03, 0.35)}  # tcp box for free-space targets
MAX_TILT_RAD = np.radians(30.0)
SETTLE_STEPS = 15  # control steps holding the goal after the trajectory ends

# What "passing" means for each figure (issue 4's acceptance criteria).
THRESHOLDS = {
    "success_rate": (">=", 0.99),
    "median_ms": ("<=", 50.0),
    "max_limit_ratio": ("<=", 1.0),
    "unintended_contacts": ("<=", 0),
}
IMPOSSIBLE_MAX_MS = 1000.0  # an unreachable or colliding request must fail this fast
IMPOSSIBLE_PER_KIND = 10
SCENES = ("perceived", "oracle")  # where the planner's obstacles come from


def benchmark_objects() -> tuple[SceneObject, ...]:
    """A representative tabletop in front of the robot (stand-in for the task scenes' obstacles)."""
    return (
        SceneObject("box_tall", "box", (0.04, 0.05, 0.09), (0.46, 0.24, 0.09), rgba=(0.2, 0.5, 0.8, 1)),
        SceneObject("box_flat", "box", (0.09, 0.06, 0.02), (0.56, -0.02, 0.02), rgba=(0.9, 0.9, 0.9, 1)),
        SceneObject("cylinder", "cylinder", (0.04, 0.07), (0.36, -0.26, 0.07), rgba=(0.8, 0.3, 0.2, 1)),
        SceneObject("bottle", "cylinder", (0.033, 0.12), (0.62, 0.16, 0.12), rgba=(0.2, 0.7, 0.4, 1)),
        SceneObject("socket", "box", (0.045, 0.06, 0.04), (0.38, 0.06, 0.04), rgba=(0.95, 0.95, 0.9, 1)),
        SceneObject("vase", "capsule", (0.05, 0.08), (0.60, -0.24, 0.13), rgba=(0.6, 0.4, 0.7, 1)),
    )


@dataclass(frozen=True)
class ApproachTarget:
    tcp_pose: np.ndarray  # (4, 4) base frame
    target_object: str | None  # the object approached, or None for a free-space target


@dataclass(frozen=True)
class PlannerBenchReport:
    scene: str  # "perceived" or "oracle"
    n: int
    success_rate: float
    median_ms: float
    p95_ms: float
    mean_duration_s: float
    max_limit_ratio: float
    unintended_contacts: int
    failures: dict[str, int]  # error class name -> count (printed, not part of the JSON figures)
    # Impossible requests: kind -> (slowest failure in ms, how many raised the wrong error or none)
    impossible: dict[str, tuple[float, int]]
    perception_ms: float | None = None  # rendering the frame and perceiving the scene (perceived only; printed)

    def unmet(self) -> list[str]:
        """The acceptance criteria this run misses, as 'key = value (needs op bound)'."""
        missed = []
        for key, (op, bound) in THRESHOLDS.items():
            value = getattr(self, key)
            if not (value <= bound if op == "<=" else value >= bound):
                missed.append(f"{key} = {value:.4g} (needs {op} {bound:g})")
        for kind, (slowest_ms, wrong) in self.impossible.items():
            if slowest_ms > IMPOSSIBLE_MAX_MS:
                missed.append(f"{kind}: slowest failure took {slowest_ms:.0f} ms (needs <= {IMPOSSIBLE_MAX_MS:g})")
            if wrong:
                missed.append(f"{kind}: {wrong} request(s) did not fail with the error naming the problem")
        return missed

    def to_json(self) -> dict:
        return {
            "scene": self.scene,
            "n": self.n,
            "success_rate": self.success_rate,
            "median_ms": self.median_ms,
            "p95_ms": self.p95_ms,
            "mean_duration_s": self.mean_duration_s,
            "max_limit_ratio": self.max_limit_ratio,
            "unintended_contacts": self.unintended_contacts,
        }


def sample_targets(
    planner: MotionPlanner, objects: tuple[SceneObject, ...], n: int, rng: np.random.Generator
) -> list[ApproachTarget]:
    """`n` reachable approach targets (see the module notes), alternating object and free-space ones."""
    tops = [obj for obj in objects if obj.shape in ("box", "cylinder", "capsule")]
    search = IkConfig(max_seeds=256, extra_seeds=0)
    targets: list[ApproachTarget] = []
    attempts = 0
    while len(targets) < n:
        attempts += 1
        if attempts > 50 * n:
            raise RuntimeError(f"only {len(targets)} of {n} benchmark targets are reachable; check the scene layout")
        if len(targets) % 2 == 0:
            obj = tops[rng.integers(len(tops))]
            top = obj.position[2] + (obj.size[2] if obj.shape == "box" else obj.size[1])
            if obj.shape == "capsule":
                top += obj.size[0]
            reach = 0.6 * min(obj.size[:2]) if obj.shape == "box" else 0.5 * obj.size[0]
            offset = rng.uniform(-reach, reach, size=2)
            height = top + rng.uniform(*STANDOFF_M)
            position = np.array([obj.position[0] + offset[0], obj.position[1] + offset[1], height])
            name = obj.name
        else:
            position = np.array([rng.uniform(*FREE_SPACE[axis]) for axis in "xyz"])
            name = None
        pose = np.eye(4)
        pose[:3, :3] = _tool_down(rng)
        pose[:3, 3] = position
        planner.checker.set_target([name] if name else [])
        try:
            found = solve_ik(planner.robot, pose, np.zeros(planner.robot.dof), rng, planner.checker.is_free, search)
        except PlannerError:
            continue
        if found.joints is not None:
            targets.append(ApproachTarget(pose, name))
    planner.checker.set_target()
    return targets


def _tool_down(rng: np.random.Generator) -> np.ndarray:
    """A rotation whose z axis (the tool axis) points down, tilted by up to MAX_TILT_RAD, any yaw."""
    yaw, tilt, azimuth = rng.uniform(-np.pi, np.pi), rng.uniform(0, MAX_TILT_RAD), rng.uniform(-np.pi, np.pi)
    down = np.diag([1.0, -1.0, -1.0])  # tool z along -base z
    return _rot_z(azimuth) @ _rot_x(tilt) @ _rot_z(-azimuth) @ down @ _rot_z(yaw)


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def impossible_requests(
    planner: MotionPlanner,
    objects: tuple[SceneObject, ...],
    start: np.ndarray,
    rng: np.random.Generator,
    per_kind: int = IMPOSSIBLE_PER_KIND,
) -> dict[str, list[tuple[np.ndarray, np.ndarray, type[PlannerError]]]]:
    """Seeded requests that must fail: (start joints, target tcp pose, the error expected), by kind."""
    robot, checker = planner.robot, planner.checker
    requests: dict[str, list] = {"unreachable_target": [], "target_in_collision": [], "start_in_collision": []}
    for _ in range(per_kind):
        pose = np.eye(4)
        pose[:3, :3] = _tool_down(rng)
        azimuth, distance = rng.uniform(-1.2, 1.2), rng.uniform(1.0, 1.4)  # the arm reaches ~0.8 m
        pose[:3, 3] = [distance * np.cos(azimuth), distance * np.sin(azimuth), rng.uniform(0.05, 0.4)]
        requests["unreachable_target"].append((start, pose, UnreachableTargetError))
    while len(requests["target_in_collision"]) < per_kind:
        obj = objects[len(requests["target_in_collision"]) % len(objects)]
        pose = np.eye(4)
        pose[:3, :3] = _tool_down(rng)
        pose[:3, 3] = obj.position  # the tcp inside the object
        try:  # kept only if reachable, ignoring collisions: else "out of reach" is the right answer
            solve_ik(robot, pose, start, rng, lambda q: True, IkConfig(max_seeds=256, extra_seeds=0))
        except UnreachableTargetError:
            continue
        requests["target_in_collision"].append((start, pose, TargetInCollisionError))
    reachable = robot.frame_pose(start)
    checker.set_target([obstacle.name for obstacle in checker.obstacles])  # only real contact, not margins
    while len(requests["start_in_collision"]) < per_kind:
        q = rng.uniform(robot.limits.lower, robot.limits.upper)
        if not checker.is_free(q):
            requests["start_in_collision"].append((q, reachable, StartInCollisionError))
    checker.set_target()
    return requests


def _time_impossible(planner: MotionPlanner, requests: dict[str, list]) -> dict[str, tuple[float, int]]:
    results = {}
    for kind, cases in requests.items():
        slowest, wrong = 0.0, 0
        for index, (start, pose, expected) in enumerate(cases):
            began = time.perf_counter()
            try:
                planner.plan(start, pose, seed=index)
                wrong += 1
            except expected:
                pass
            except PlannerError:
                wrong += 1
            slowest = max(slowest, (time.perf_counter() - began) * 1e3)
        results[kind] = (slowest, wrong)
    return results


def robot_bodies(model: mujoco.MjModel) -> np.ndarray:
    """(nbody,) bool: the bodies of the arm's subtree (links, sensor, camera mount, tool)."""
    return model.body_rootid == model.body(ARM_ROOT_BODY).id


def robot_scene_contacts(
    model: mujoco.MjModel, data: mujoco.MjData, robot: np.ndarray | None = None
) -> set[tuple[str, str]]:
    """(robot geom, other geom) names of every contact between the robot and any body not its own right now.

    `robot` is `robot_bodies(model)`, computed here when not given.
    """
    if data.ncon == 0:
        return set()
    robot = robot_bodies(model) if robot is None else robot
    geom1, geom2 = data.contact.geom1[: data.ncon], data.contact.geom2[: data.ncon]
    on_robot1, on_robot2 = robot[model.geom_bodyid[geom1]], robot[model.geom_bodyid[geom2]]
    pairs = set()
    for g1, g2, r1, r2 in zip(geom1, geom2, on_robot1, on_robot2, strict=True):
        if r1 != r2:  # robot-robot pairs never collide in MuJoCo here; scene-scene ones are not the planner's
            robot_geom, other_geom = (g1, g2) if r1 else (g2, g1)
            pairs.add((model.geom(robot_geom).name, model.geom(other_geom).name))
    return pairs


class _ContactLog:
    """Collects unintended contacts at every physics substep (a `SimRobot.on_substep` callback)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.robot = robot_bodies(model)
        self.target_index = 0
        self.contacts: set[tuple[int, str, str]] = set()

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        if data.ncon:
            self.contacts |= {(self.target_index, *pair) for pair in robot_scene_contacts(model, data, self.robot)}


class _PerceivedPlanners:
    """Planners among the perceived scene: one without a target, one per object approach (split at its xy)."""

    def __init__(self, perception: PerceivedScene, height_map: HeightMap, planner: MotionPlanner) -> None:
        self.perception, self.height_map = perception, height_map
        self.robot, self.config = planner.robot, planner.config
        self.untargeted = MotionPlanner(self.robot, perception.scene_from(height_map, None).obstacles, self.config)

    def for_target(self, target: ApproachTarget) -> tuple[MotionPlanner, str | None]:
        if target.target_object is None:
            return self.untargeted, None
        xy = target.tcp_pose[:2, 3]
        point = np.array([*xy, self.height_map.height_at(xy)])  # where the tool will work, below the tcp
        scene = self.perception.scene_from(self.height_map, point)
        return MotionPlanner(self.robot, scene.obstacles, self.config), scene.target


def run_planner_bench(
    n: int = 200,
    seed: int = 0,
    tool: str = "pusher",
    config: PlannerConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    impossible_per_kind: int = IMPOSSIBLE_PER_KIND,
    scene: str = "perceived",
) -> PlannerBenchReport:
    if scene not in SCENES:
        raise ConfigError(f"unknown bench scene {scene!r}; use one of {', '.join(SCENES)}")
    objects = benchmark_objects()
    oracle = motion_planner(tool, objects, config)
    rng = np.random.default_rng(seed)
    targets = sample_targets(oracle, objects, n, rng)
    world = WorldConfig(tool=tool, objects=objects)
    perceived = scene == "perceived"
    robot = SimRobot(SimConfig(world=world, wrench_noise=WRENCH_NOISE_PRESETS["none"], render=perceived))
    times_ms: list[float] = []
    durations: list[float] = []
    ratios: list[float] = []
    failures: dict[str, int] = {}
    log = _ContactLog(robot.model)
    robot.on_substep = log
    perceived_planners, perception_ms = None, None
    try:
        if perceived:  # once, at home, as V2F does
            began = time.perf_counter()
            perception = PerceivedScene()
            height_map = perception.height_map(robot.observe(), oracle.robot)
            perception_ms = (time.perf_counter() - began) * 1e3
            perceived_planners = _PerceivedPlanners(perception, height_map, oracle)
        for index, target in enumerate(targets):
            if perceived_planners is not None:
                planner, target_object = perceived_planners.for_target(target)
            else:
                planner, target_object = oracle, target.target_object
            start = robot.joints
            began = time.perf_counter()
            try:
                plan_seed = seed * 100003 + index
                plan = planner.plan(start, target.tcp_pose, seed=plan_seed, target_object=target_object)
            except PlannerError as error:
                times_ms.append((time.perf_counter() - began) * 1e3)
                failures[type(error).__name__] = failures.get(type(error).__name__, 0) + 1
                if progress:
                    progress(index + 1, len(targets))
                continue
            times_ms.append((time.perf_counter() - began) * 1e3)
            durations.append(plan.trajectory.duration_s)
            ratios.append(max(limit_ratios(plan.timed).values()))
            log.target_index = index
            for q in [*plan.trajectory.positions[1:], *[plan.trajectory.positions[-1]] * SETTLE_STEPS]:
                robot.command_joints(q)
                robot.step()
            if progress:
                progress(index + 1, len(targets))
    finally:
        robot.close()
    home = np.array(SimConfig().home_joints)
    tested = perceived_planners.untargeted if perceived_planners is not None else oracle
    impossible = _time_impossible(tested, impossible_requests(tested, objects, home, rng, impossible_per_kind))
    successes = len(durations)
    return PlannerBenchReport(
        scene=scene,
        n=len(targets),
        success_rate=successes / len(targets),
        median_ms=float(np.median(times_ms)),
        p95_ms=float(np.percentile(times_ms, 95)),
        mean_duration_s=float(np.mean(durations)) if durations else 0.0,
        max_limit_ratio=float(max(ratios)) if ratios else 0.0,
        unintended_contacts=len(log.contacts),
        failures=failures,
        impossible=impossible,
        perception_ms=perception_ms,
    )
