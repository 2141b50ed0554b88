"""Fresh seeded task scenes as pointing queries, for `v2f eval pointer` (every task, both regions)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from pointing.deprojection import project_points
from pointing.evaluation import PointingSample
from pointing.records import Pixel
from v2f.sim.robot import SimConfig, SimRobot
from v2f.sim.tasks import REGION_NAMES, TASK_NAMES, make_task


def pointing_samples(scenes: int, seed: int = 0) -> Iterator[PointingSample]:
    """`scenes` scenes per task and region, rendered from their first frame with ground truth."""
    for name in TASK_NAMES:
        task = make_task(name)
        for region in REGION_NAMES:
            for k in range(scenes):
                instance = task.sample(seed + k, region)
                robot = SimRobot(
                    SimConfig(world=instance.world(), scene_hook=lambda spec, t=task, i=instance: t.build(spec, i))
                )
                try:
                    obs = robot.reset(seed=instance.seed)
                    camera = obs.fixed_camera
                    segmentation = robot.cameras.segmentation(robot.data, "fixed")
                    ids = [robot.model.geom(g).id for g in instance.target_geoms]
                    ((u, v),) = project_points(instance.keypoint[None], camera.intrinsics, camera.base_from_camera)
                    yield PointingSample(
                        image=obs.rgb_fixed,
                        instruction=instance.instruction,
                        target=Pixel(float(u), float(v)),
                        mask=np.isin(segmentation, ids),
                        task=name,
                        region=region,
                        depth=obs.depth_fixed,
                        intrinsics=camera.intrinsics,
                        base_from_camera=camera.base_from_camera,
                        target_base=instance.keypoint,
                        slots={"colour": instance.target_colour},
                    )
                finally:
                    robot.close()
