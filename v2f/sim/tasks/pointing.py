"""Fresh seeded task scenes as pointing queries: `v2f eval pointer` scores them, `v2f annotate --scenes` labels them."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointing.deprojection import project_points
from pointing.evaluation import PointingSample
from pointing.records import Pixel, PointRecord, Source, relative_image_path, save_rgb, write_records
from v2f.runtime.robot import Observation
from v2f.sim.robot import SimConfig, SimRobot
from v2f.sim.tasks import REGION_NAMES, TASK_NAMES, make_task
from v2f.sim.tasks.base import REGIONS, Distractor, Task, TaskInstance

SCENES_SOURCE = "sim-scenes"  # the `dataset` of a rendered scene's record; its `episode` is the scene seed


@dataclass(frozen=True)
class RenderedScene:
    """A task scene's first fixed-camera frame with what ground truth needs: camera and geom segmentation."""

    instance: TaskInstance
    observation: Observation
    segmentation: np.ndarray  # (H, W) geom id per pixel
    geom_ids: dict[str, int]

    def mask(self, geoms: tuple[str, ...]) -> np.ndarray:
        return np.isin(self.segmentation, [self.geom_ids[g] for g in geoms])

    def pixel(self, point: np.ndarray) -> Pixel:
        camera = self.observation.fixed_camera
        ((u, v),) = project_points(np.asarray(point)[None], camera.intrinsics, camera.base_from_camera)
        return Pixel(float(u), float(v))


def render_scene(task: Task, instance: TaskInstance) -> RenderedScene:
    """Reset a world for `instance` (arm at home, as every episode starts) and render the fixed camera."""
    robot = SimRobot(SimConfig(world=instance.world(), scene_hook=lambda spec: task.build(spec, instance)))
    try:
        obs = robot.reset(seed=instance.seed)
        segmentation = robot.cameras.segmentation(robot.data, "fixed")
        geoms = (*instance.target_geoms, *(g for d in instance.distractors for g in d.geoms))
        return RenderedScene(instance, obs, segmentation, {g: robot.model.geom(g).id for g in geoms})
    finally:
        robot.close()


def pointing_samples(scenes: int, seed: int = 0) -> Iterator[PointingSample]:
    """`scenes` scenes per task and region, rendered from their first frame with ground truth."""
    for name in TASK_NAMES:
        task = make_task(name)
        for region in REGION_NAMES:
            for k in range(scenes):
                scene = render_scene(task, task.sample(seed + k, region))
                obs, instance = scene.observation, scene.instance
                yield PointingSample(
                    image=obs.rgb_fixed,
                    instruction=instance.instruction,
                    target=scene.pixel(instance.keypoint),
                    mask=scene.mask(instance.target_geoms),
                    task=name,
                    region=region,
                    depth=obs.depth_fixed,
                    intrinsics=obs.fixed_camera.intrinsics,
                    base_from_camera=obs.fixed_camera.base_from_camera,
                    target_base=instance.keypoint,
                    slots={"colour": instance.target_colour},
                )


def scene_records(
    out: str | os.PathLike,
    scenes: int,
    seed: int = 0,
    region: str = "train",
    distractors: bool = False,
    tasks: tuple[str, ...] = TASK_NAMES,
    on_scene: Callable[[], None] = lambda: None,
) -> dict[str, int]:
    """`v2f annotate --scenes`: label fresh scenes of every task from ground truth into a records JSONL.

    One record per scene asks for its target. With `distractors`, every distractor that stands in the
    scene's own region and is in plain view becomes a query of its own on the same image (an
    instruction naming its colour), so the head must read the colour word instead of learning that
    the target is whatever stands in the training half of the table. Distractors in the other region
    are left out: no labelled point falls where the evaluation is.
    """
    records: list[PointRecord] = []
    counts = {"scenes": 0, "target_records": 0, "distractor_records": 0}
    images = Path(f"{out}.images")
    for name in tasks:
        task = make_task(name)
        for k in range(scenes):
            instance = task.sample(seed + k, region)
            scene = render_scene(task, instance)
            image = scene.observation.rgb_fixed
            image_file = save_rgb(images / f"{name}_{seed + k:06d}.png", image)
            queries = [(instance.instruction, instance.keypoint, instance.target_geoms)]
            if distractors:
                for index, other in enumerate(instance.distractors, 1):
                    if REGIONS[region].contains(other.keypoint[:2]) and _in_plain_view(scene, other):
                        instruction = task.instruction(np.random.default_rng([instance.seed, index]), other.colour)
                        queries.append((instruction, other.keypoint, other.geoms))
            for number, (instruction, point, geoms) in enumerate(queries):
                records.append(
                    PointRecord(
                        image=relative_image_path(image_file, out),
                        instruction=instruction,
                        points=(scene.pixel(point),),
                        width=image.shape[1],
                        height=image.shape[0],
                        mask=scene.mask(geoms),
                        source=Source(dataset=SCENES_SOURCE, episode=instance.seed, task=name, region=region),
                    )
                )
                counts["distractor_records" if number else "target_records"] += 1
            counts["scenes"] += 1
            on_scene()
    write_records(out, records)
    return counts


def _in_plain_view(scene: RenderedScene, other: Distractor, tolerance_m: float = 0.01) -> bool:
    """The keypoint projects into the image and the depth there is its own (nothing in front of it)."""
    pixel = scene.pixel(other.keypoint)
    depth = scene.observation.depth_fixed
    height, width = depth.shape
    if not (0 <= pixel.u < width and 0 <= pixel.v < height):
        return False
    camera_from_base = np.linalg.inv(scene.observation.fixed_camera.base_from_camera)
    expected = (camera_from_base @ np.append(other.keypoint, 1.0))[2]
    measured = float(depth[int(pixel.v), int(pixel.u)])
    return measured > 0 and abs(measured - expected) < tolerance_m
