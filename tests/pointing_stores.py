"""Small demonstration stores in exactly the layout of docs/dataset.md, for the pointing tests.

Each episode is a few steps whose first fixed-camera frame is a rendered pointing scene; the
per-step arrays the pointing code never reads are filled with plausible constants, so the store
is complete and a validator would accept it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import zarr

from pointing.evaluation import PointingSample

STEPS_PER_EPISODE = 3


def write_demo_store(path: Path, samples: list[PointingSample], steps: int = STEPS_PER_EPISODE) -> Path:
    """A zarr v3 store with one episode per sample (its image is the episode's first frame)."""
    n_episodes, height, width = len(samples), *samples[0].image.shape[:2]
    n = n_episodes * steps
    root = zarr.open_group(str(path), mode="w", zarr_format=3)

    def array(name: str, shape: tuple[int, ...], dtype, chunks: tuple[int, ...] | None = None):
        return root.create_array(name, shape=shape, dtype=dtype, chunks=chunks or shape, fill_value=0)

    rgb_fixed = array("data/rgb_fixed", (n, height, width, 3), np.uint8, chunks=(1, height, width, 3))
    rgb_wrist = array("data/rgb_wrist", (n, height, width, 3), np.uint8, chunks=(1, height, width, 3))
    for name, columns in (("tcp_pose", 7), ("wrench", 6), ("joints", 6), ("action", 7), ("target_pose", 7)):
        array(f"data/{name}", (n, columns), np.float32)[:] = 0.0
    array("data/gripper", (n,), np.float32)[:] = 0.0
    array("data/time", (n,), np.float32)[:] = np.tile(np.arange(steps, dtype=np.float32) / 30.0, n_episodes)
    for k, sample in enumerate(samples):
        for step in range(steps):
            # Later frames differ from the first, so reading the wrong frame is caught.
            rgb_fixed[k * steps + step] = sample.image if step == 0 else 255 - sample.image
        rgb_wrist[k * steps : (k + 1) * steps] = 0

    array("meta/episode_ends", (n_episodes,), np.int64)[:] = np.arange(1, n_episodes + 1) * steps
    array("episode/handover_index", (n_episodes,), np.int64)[:] = steps - 1
    array("episode/success", (n_episodes,), bool)[:] = True
    array("episode/expert_force", (n_episodes,), np.float32)[:] = 10.0
    array("episode/seed", (n_episodes,), np.int64)[:] = np.arange(n_episodes)
    array("episode/keypoint_pixel", (n_episodes, 2), np.float32)[:] = [[s.target.u, s.target.v] for s in samples]
    array("episode/keypoint_base", (n_episodes, 3), np.float32)[:] = np.stack([s.target_base for s in samples])
    array("episode/target_mask", (n_episodes, height, width), bool, chunks=(1, height, width))[:] = np.stack(
        [s.mask for s in samples]
    )
    array("episode/first_depth", (n_episodes, height, width), np.float32, chunks=(1, height, width))[:] = np.stack(
        [s.depth for s in samples]
    )
    array("episode/fixed_intrinsics", (n_episodes, 3, 3), np.float32)[:] = np.stack([s.intrinsics for s in samples])
    array("episode/fixed_extrinsics", (n_episodes, 4, 4), np.float32)[:] = np.stack(
        [s.base_from_camera for s in samples]
    )
    root.attrs.update(
        {
            "format": "v2f-demos",
            "version": 1,
            "episodes": [
                {
                    "task": s.task,
                    "instruction": s.instruction,
                    "region": s.region,
                    "variant": "seen",
                    "physical": {},
                    "tool": "pusher",
                }
                for s in samples
            ],
        }
    )
    return Path(path)
