"""Seeded tabletop scenes rendered by the simulator, as pointing samples for the pointing tests.

Coloured boxes and cylinders stand on the table; the instruction names one by colour and shape
and its contact keypoint is the centre of its top face. The target stands in the `train` half
of the table (y < 0, the left of the image) or the `ood` half (y > 0), distractors anywhere.
One simulator is built per scene set; scenes only move and recolour its geoms.
"""

from __future__ import annotations

import mujoco
import numpy as np

# Import torch's compiler stack (and with it triton) before anything renders: triton's bundled
# LLVM crashes the process when it is loaded after Mesa's EGL has made a context, and torch loads
# it lazily (creating an optimizer, importing torchvision.models, ...).
import torch._dynamo  # noqa: F401

from pointing.deprojection import deproject_pixel, project_points
from pointing.evaluation import PointingSample
from pointing.records import Pixel
from v2f.sim.model import SceneObject, WorldConfig
from v2f.sim.robot import SimConfig, SimRobot

COLOURS = {
    "red": (0.85, 0.15, 0.12, 1.0),
    "green": (0.15, 0.65, 0.2, 1.0),
    "blue": (0.15, 0.3, 0.85, 1.0),
    "yellow": (0.92, 0.8, 0.1, 1.0),
}
SHAPES = {"box": (0.03, 0.03, 0.035), "cylinder": (0.032, 0.04)}  # MuJoCo half-sizes
TEMPLATES = ("press the {colour} {shape}", "touch the top of the {colour} {shape}", "tap the {colour} {shape}")
UNSEEN_TEMPLATES = ("could you please poke the {colour} {shape} for me", "the {colour} {shape}: push its top face")
REGION_Y = {"train": (-0.28, -0.06), "ood": (0.06, 0.28)}
N_OBJECTS = 3


class SceneRenderer:
    """Renders `PointingSample`s of random three-object scenes from one simulator."""

    def __init__(self, width: int = 320, height: int = 240) -> None:
        objects = tuple(
            SceneObject(f"obj{i}_{shape}", shape, size, (0.4, 0.1 * i, 0.5), rgba=(0.5, 0.5, 0.5, 1))
            for i in range(N_OBJECTS)
            for shape, size in SHAPES.items()
        )
        world = WorldConfig(objects=objects, image_width=width, image_height=height)
        self.robot = SimRobot(SimConfig(world=world))
        self.geoms = {
            (i, shape): self.robot.model.geom(f"obj{i}_{shape}").id for i in range(N_OBJECTS) for shape in SHAPES
        }

    def close(self) -> None:
        self.robot.close()

    def sample(self, seed: int, region: str = "train", templates: tuple[str, ...] = TEMPLATES) -> PointingSample:
        rng = np.random.default_rng([seed, list(REGION_Y).index(region)])
        model = self.robot.model
        positions = [np.array([rng.uniform(0.36, 0.56), rng.uniform(*REGION_Y[region])])]
        while len(positions) < N_OBJECTS:
            candidate = np.array([rng.uniform(0.32, 0.6), rng.uniform(-0.32, 0.32)])
            if all(np.linalg.norm(candidate - p) > 0.1 for p in positions):
                positions.append(candidate)
        colours = rng.choice(list(COLOURS), size=N_OBJECTS, replace=False)
        shapes = rng.choice(list(SHAPES), size=N_OBJECTS)
        for (i, shape), geom in self.geoms.items():
            model.geom_pos[geom] = (0.0, 0.0, -5.0)  # below the floor, out of sight
            if shape == shapes[i]:
                half_height = SHAPES[shape][-1]
                model.geom_pos[geom] = (*positions[i], half_height)
                model.geom_rgba[geom] = COLOURS[colours[i]]
        mujoco.mj_forward(model, self.robot.data)
        observation = self.robot.observe()
        camera = observation.fixed_camera
        target_geom = self.geoms[(0, shapes[0])]
        keypoint = np.array([*positions[0], 2 * SHAPES[shapes[0]][-1]])
        ((u, v),) = project_points(keypoint[None], camera.intrinsics, camera.base_from_camera)
        template = str(rng.choice(templates))
        return PointingSample(
            image=observation.rgb_fixed,
            instruction=template.format(colour=colours[0], shape=shapes[0]),
            target=Pixel(float(u), float(v)),
            mask=_geom_mask(observation.depth_fixed, camera, model, target_geom, shapes[0]),
            task=f"touch_{shapes[0]}",
            region=region,
            depth=observation.depth_fixed,
            intrinsics=camera.intrinsics,
            base_from_camera=camera.base_from_camera,
            target_base=keypoint,
            slots={"colour": str(colours[0]), "shape": str(shapes[0])},
        )


def _geom_mask(depth: np.ndarray, camera, model: mujoco.MjModel, geom: int, shape: str) -> np.ndarray:
    """Pixels whose rendered surface point lies on the geom (within 3 mm)."""
    height, width = depth.shape
    rows, cols = np.nonzero(depth > 0)
    rays = np.linalg.solve(camera.intrinsics, np.stack([cols, rows, np.ones_like(cols)]).astype(float))
    points = (camera.base_from_camera[:3, :3] @ (rays * depth[rows, cols])).T + camera.base_from_camera[:3, 3]
    local = points - model.geom_pos[geom]
    size, tol = model.geom_size[geom], 0.003
    if shape == "box":
        inside = np.all(np.abs(local) <= size + tol, axis=1)
    else:
        inside = (np.hypot(local[:, 0], local[:, 1]) <= size[0] + tol) & (np.abs(local[:, 2]) <= size[1] + tol)
    mask = np.zeros((height, width), bool)
    mask[rows[inside], cols[inside]] = True
    return mask


def check_keypoint_visible(sample: PointingSample) -> bool:
    """The keypoint's own pixel sees the target's top (not occluded by a taller neighbour)."""
    depth_m = sample.depth[int(round(sample.target.v)), int(round(sample.target.u))]
    seen = deproject_pixel(sample.target.u, sample.target.v, depth_m, sample.intrinsics, sample.base_from_camera)
    return bool(np.linalg.norm(seen - sample.target_base) < 0.01)
