"""Small v2f-demos zarr stores in exactly the layout of docs/dataset.md, for the contact-policy tests.

Each episode: the tool descends from a random start (the approach), the handover comes at a given
step, then it presses down; the wrench grows with depth after contact and the fixed camera shows a
bright square where the tool is, so both images and forces carry information.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

HEIGHT, WIDTH = 240, 320
TOOL_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # w, x, y, z: 180 degrees about x, the tcp z axis pointing down


def episode(rng: np.random.Generator, steps: int, handover: int) -> dict[str, np.ndarray]:
    start = np.array([0.3, 0.0, 0.25]) + rng.uniform(-0.05, 0.05, 3)
    z = start[2] - 0.004 * np.arange(steps)
    position = np.stack([np.full(steps, start[0]), np.full(steps, start[1]), z], axis=1)
    surface = z[handover] - 0.01
    depth = np.clip(surface - z, 0.0, None)
    wrench = np.zeros((steps, 6))
    wrench[:, 2] = -2000.0 * depth + rng.normal(0, 0.05, steps)
    wrench[:, 3] = 5.0 * depth
    tcp_pose = np.concatenate([position, np.tile(TOOL_DOWN, (steps, 1))], axis=1)
    action = np.zeros((steps, 7))
    action[:, 2] = -0.004
    action[:, 6] = 1.0
    rgb = np.full((steps, HEIGHT, WIDTH, 3), 40, dtype=np.uint8)
    wrist = np.full((steps, HEIGHT, WIDTH, 3), 90, dtype=np.uint8)
    for t in range(steps):
        u = int(120 + 400 * (position[t, 0] - 0.3))
        v = int(100 + 400 * (position[t, 1]))
        rgb[t, v : v + 40, u : u + 40] = 230
        wrist[t, :, :, 0] = np.uint8(min(255, 90 + 2000 * depth[t]))
    return {
        "rgb_fixed": rgb,
        "rgb_wrist": wrist,
        "tcp_pose": tcp_pose,
        "gripper": np.full(steps, 1.0),
        "wrench": wrench,
        "joints": np.zeros((steps, 6)),
        "action": action,
        "target_pose": tcp_pose,
        "time": np.arange(steps) / 30.0,
    }


def write_store(
    path: Path,
    episodes: int = 3,
    steps: int = 24,
    handover: int = 6,
    seed: int = 0,
    drop: tuple[str, ...] = (),
    image_size: tuple[int, int] = (HEIGHT, WIDTH),
    nan_wrench_at: int | None = None,
) -> Path:
    """Write a store; `drop` leaves arrays out, `image_size` and `nan_wrench_at` make broken ones on purpose."""
    rng = np.random.default_rng(seed)
    eps = [episode(rng, steps, handover) for _ in range(episodes)]
    data = {key: np.concatenate([e[key] for e in eps]) for key in eps[0]}
    if image_size != (HEIGHT, WIDTH):
        for key in ("rgb_fixed", "rgb_wrist"):
            data[key] = np.ascontiguousarray(data[key][:, : image_size[0], : image_size[1]])
    if nan_wrench_at is not None:
        data["wrench"][nan_wrench_at, 0] = np.nan
    root = zarr.open_group(path, mode="w")
    dtypes = {"rgb_fixed": "uint8", "rgb_wrist": "uint8"}
    for key, values in data.items():
        name = f"data/{key}"
        if name in drop:
            continue
        chunks = (1, *values.shape[1:]) if key.startswith("rgb") else values.shape
        array = root.create_array(name, shape=values.shape, chunks=chunks, dtype=dtypes.get(key, "float32"))
        array[:] = values
    per_episode = {
        "meta/episode_ends": np.cumsum([steps] * episodes).astype(np.int64),
        "episode/handover_index": np.full(episodes, handover, dtype=np.int64),
        "episode/success": np.ones(episodes, dtype=bool),
        "episode/expert_force": np.full(episodes, 10.0, dtype=np.float32),
        "episode/seed": np.arange(episodes, dtype=np.int64),
    }
    for name, values in per_episode.items():
        if name in drop:
            continue
        root.create_array(name, shape=values.shape, dtype=values.dtype)[:] = values
    root.attrs["format"] = "v2f-demos"
    root.attrs["version"] = 1
    root.attrs["episodes"] = [
        {
            "task": "press",
            "instruction": "press the button",
            "region": "train",
            "variant": "seen",
            "physical": {},
            "tool": "pusher",
        }
        for _ in range(episodes)
    ]
    return path


def tiny_config(**overrides):
    """A ForceFlow small enough to train in a test: the real architecture at toy widths."""
    from contact_policy.config import ForceFlowConfig

    values = dict(
        force_history=4,
        action_horizon=8,
        action_execute=4,
        image_height=24,
        image_width=32,
        image_encoder="convnet",
        convnet_channels=(8, 16),
        image_embed_dim=16,
        state_hidden=16,
        state_embed_dim=8,
        force_hidden=16,
        force_embed_dim=16,
        d_model=32,
        depth=2,
        heads=2,
        euler_steps=4,
    )
    values.update(overrides)
    return ForceFlowConfig(**values)


def tiny_train(**overrides):
    from contact_policy.config import TrainConfig

    values = dict(batch_size=8, max_steps=4, lr=1e-3, warmup_steps=2, checkpoint_every=2, log_every=2, ema_decay=0.9)
    values.update(overrides)
    return TrainConfig(**values)


@pytest.fixture
def one_thread():
    """Run a test on one intra-op thread: on a shared 2-core machine two OpenMP threads stall each other
    behind other processes (docs/results.md), and results stay bit-reproducible."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
