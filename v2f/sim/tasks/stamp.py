"""`stamp`: stamp a paper stack whose height (one sheet to 5 cm) the cameras cannot tell.

The stack sits in a white tray with walls taller than any stack, white on white, so its height is
not visible; only the moment the force rises tells where the paper is. A clear imprint needs the
contact force inside a window for long enough; more than the crush limit ruins it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from v2f.geometry import Pose
from v2f.runtime.robot import Observation
from v2f.sim.model import SceneObject
from v2f.sim.tasks.base import (
    COLOURS,
    REGIONS,
    Monitor,
    ReleaseWatch,
    Task,
    TaskInstance,
    distractor,
    pick_colours,
    place_apart,
)
from v2f.sim.tasks.expert import STIFFNESS_N_PER_M, Command, Expert, Script, hold, move, normal_force

SHEET_M = 0.0001
TRAY_INNER, TRAY_WALL, TRAY_HEIGHT, TRAY_FLOOR = 0.065, 0.006, 0.065, 0.004
IMPRINT_WINDOW_N = (8.0, 25.0)
IMPRINT_HOLD_S = 0.4
CRUSH_N = 40.0
PAPER_WHITE = (0.96, 0.96, 0.94, 1.0)
# Paper compliance as MuJoCo contact softness (solref time constant): plain paper vs card stock.
PAPER = {"seen": (0.02, 0.03), "unseen": (0.012, 0.045)}


class StampTask(Task):
    name = "stamp"
    tool = "pusher"
    force_statistic = "peak"
    force_limit_n = CRUSH_N
    instructions = (
        "stamp the paper in the {colour} tray",
        "put a stamp on the paper in the {colour} tray",
        "stamp the {colour} tray's paper stack",
        "press the stamp onto the paper in the {colour} tray",
    )

    def _sample(self, rng: np.random.Generator, seed: int, region: str, variant: str) -> TaskInstance:
        n_trays = int(rng.integers(1, 4))
        xy = place_apart(rng, REGIONS[region], n_trays, min_distance=0.16, margin=0.075)
        colours = pick_colours(rng, n_trays)
        height = float(SHEET_M * rng.integers(1, 501))  # 1 to 500 sheets, uniformly
        softness = float(rng.choice(PAPER[variant]))
        objects, tops = [], []
        for i, ((x, y), colour) in enumerate(zip(xy, colours, strict=True)):
            name = "target" if i == 0 else f"distractor{i}"
            h = height if i == 0 else float(SHEET_M * rng.integers(1, 500))
            objects.extend(_tray(name, x, y, colour, h))
            tops.append(np.array([x, y, TRAY_FLOOR + h]))
        x, y = xy[0]
        top = TRAY_FLOOR + height
        return TaskInstance(
            task=self.name,
            tool=self.tool,
            seed=seed,
            region=region,
            variant=variant,
            instruction=self.instruction(rng, colours[0]),
            target_colour=colours[0],
            physical={"stack_height_m": height, "paper_timeconst_s": softness},
            objects=tuple(objects),
            keypoint=np.array([x, y, top]),
            normal=np.array([0.0, 0, 1]),
            tool_yaw=0.0,
            target_geoms=tuple(o.name for o in objects if o.name.startswith("target_")),
            distractors=tuple(distractor(colours[i], tops[i], objects, i) for i in range(1, n_trays)),
        )

    def build(self, spec: mujoco.MjSpec, instance: TaskInstance) -> None:
        spec.geom("target_paper").solref = [instance.physical["paper_timeconst_s"], 1.0]

    def monitor(self, model: mujoco.MjModel, instance: TaskInstance) -> Monitor:
        return StampMonitor(model, instance)


def _tray(name: str, x: float, y: float, colour: str, stack_height: float) -> list[SceneObject]:
    half = TRAY_INNER + TRAY_WALL
    wall_z = TRAY_HEIGHT / 2
    walls = [
        SceneObject(
            f"{name}_tray_floor", "box", (half, half, TRAY_FLOOR / 2), (x, y, TRAY_FLOOR / 2), rgba=PAPER_WHITE
        ),
        SceneObject(
            f"{name}_tray_n",
            "box",
            (half, TRAY_WALL / 2, wall_z),
            (x, y + half - TRAY_WALL / 2, wall_z),
            rgba=COLOURS[colour],
        ),
        SceneObject(
            f"{name}_tray_s",
            "box",
            (half, TRAY_WALL / 2, wall_z),
            (x, y - half + TRAY_WALL / 2, wall_z),
            rgba=COLOURS[colour],
        ),
        SceneObject(
            f"{name}_tray_e",
            "box",
            (TRAY_WALL / 2, half, wall_z),
            (x + half - TRAY_WALL / 2, y, wall_z),
            rgba=COLOURS[colour],
        ),
        SceneObject(
            f"{name}_tray_w",
            "box",
            (TRAY_WALL / 2, half, wall_z),
            (x - half + TRAY_WALL / 2, y, wall_z),
            rgba=COLOURS[colour],
        ),
    ]
    paper = SceneObject(
        f"{name}_paper",
        "box",
        (0.05, 0.05, stack_height / 2),
        (x, y, TRAY_FLOOR + stack_height / 2),
        rgba=PAPER_WHITE,
        friction=0.6,
    )
    return [*walls, paper]


class StampMonitor(Monitor):
    """Success: force on the paper inside the imprint window for long enough, then the stamp lifted off
    the paper, never above crush in the whole episode."""

    def __init__(self, model: mujoco.MjModel, instance: TaskInstance) -> None:
        super().__init__(model, instance)
        self.in_window_steps = self.best_run = 0
        self.peak_force = 0.0
        self._steps_needed = int(np.ceil(IMPRINT_HOLD_S * 30))
        self.release = ReleaseWatch()

    def update(self, data: mujoco.MjData, wrench_tcp: np.ndarray) -> None:
        force = float(np.linalg.norm(wrench_tcp[:3]))
        lo, hi = IMPRINT_WINDOW_N
        self.in_window_steps = self.in_window_steps + 1 if lo <= force <= hi else 0
        self.best_run = max(self.best_run, self.in_window_steps)
        self.peak_force = max(self.peak_force, force)
        self.release.update(self.best_run >= self._steps_needed, wrench_tcp)

    def success(self) -> bool:
        return self.best_run >= self._steps_needed and self.release.released and self.peak_force <= CRUSH_N

    def summary(self) -> dict[str, float]:
        return {
            "imprint_s": self.best_run / 30.0,
            "peak_force_n": self.peak_force,
            "lifted": float(self.release.released),
        }


class StampExpert(Expert):
    """Descend until the paper pushes back, ramp to 15 N, hold, lift."""

    FORCE_N = 15.0

    def script(self, obs: Observation) -> Script:
        normal = self.instance.normal
        start = yield from self.approach(obs)
        contact, touched = yield from self.descend_until_contact(start, normal, 0.03, 1.0, max_travel_m=0.12)
        if not touched:
            return
        depth = 0.0
        for k in range(45):  # ramp in 0.3 s, then hold with an integral correction on the force error
            desired = self.FORCE_N * min(1.0, (k + 1) / 9)
            feedforward = desired / STIFFNESS_N_PER_M
            target = Pose(contact.position - normal * (feedforward + depth), contact.quaternion)
            obs = yield Command(target)
            if k >= 9:
                depth += 0.3 * (desired - normal_force(obs, normal)) / STIFFNESS_N_PER_M
        lift = Pose(contact.position + normal * 0.05, contact.quaternion)
        yield from move(target, lift, 0.06)
        yield from hold(lift, 10)
