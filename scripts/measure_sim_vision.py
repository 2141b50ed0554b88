"""Measure one training step (forward, backward, AdamW) of candidate sim-preset vision paths on this CPU.

Prints one line per candidate: median seconds per step over a few steps after warm-up, and the
implied steps per hour. Used to choose the `sim` preset (docs/contact_policy.md).

    python scripts/measure_sim_vision.py [--batch 32] [--steps 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch

from contact_policy.config import preset
from contact_policy.model import ForceFlow, PolicyBatch

CANDIDATES = {
    "resnet18 x2 @96x128": dict(image_encoder="resnet18", image_height=96, image_width=128),
    "resnet18 x2 @48x64": dict(image_encoder="resnet18", image_height=48, image_width=64),
    "resnet18 shared @48x64": dict(image_encoder="resnet18", image_height=48, image_width=64, share_image_encoder=True),
    "convnet x2 @96x128": dict(image_encoder="convnet", image_height=96, image_width=128),
    "convnet x2 @72x96": dict(image_encoder="convnet", image_height=72, image_width=96),
    "convnet x2 @96x128, DiT 256x6": dict(image_encoder="convnet", image_height=96, image_width=128, d_model=256),
}


def step_seconds(overrides: dict, batch: int, steps: int) -> float:
    base, _ = preset("sim")
    config = dataclasses.replace(base, **overrides)
    torch.manual_seed(0)
    model = ForceFlow(config)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    data = PolicyBatch(
        images=torch.randint(0, 256, (batch, config.obs_horizon, 2, 3, config.image_height, config.image_width)).to(
            torch.uint8
        ),
        state=torch.rand(batch, config.obs_horizon, 7) * 2 - 1,
        force_history=torch.rand(batch, config.force_history, 6) * 2 - 1,
        action=torch.rand(batch, config.action_horizon, config.action_dim) * 2 - 1,
    )
    times = []
    for i in range(steps + 1):
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss = model.loss(data)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        if i:  # the first step pays for allocation and kernel selection
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=4)
    args = parser.parse_args()
    print(f"threads {torch.get_num_threads()}, batch {args.batch}, median of {args.steps} steps")
    for name, overrides in CANDIDATES.items():
        seconds = step_seconds(overrides, args.batch, args.steps)
        print(f"{name:34s} {seconds:7.3f} s/step  {3600 / seconds:8.0f} steps/hour", flush=True)


if __name__ == "__main__":
    main()
