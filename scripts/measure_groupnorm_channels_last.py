"""Would a channels-last GroupNorm + SiLU make the `sim` training step faster? Three steps side by side.

    python scripts/measure_groupnorm_channels_last.py [--threads 1] [--steps 12] [--json]

Inductor stores the convnet encoders' activations channels-last (its layout optimisation, for the bf16
convolutions), and its GroupNorm lowering then reduces each group over 4 to 16 channels that lie apart
in memory: a 4-lane masked vector per load in the first stage. The variant measured here replaces each
encoder stage's GroupNorm + SiLU with one autograd function written for channels-last: per-channel sums
over the pixels (vectorised along the contiguous channels), the group statistics by a small block matrix
(so every element-wise pass indexes affinely and vectorises), SiLU fused, bf16 in and out; its backward
is written out the same way. Same parameters and the same value up to float rounding.

Steps alternate between the plain step, the shipped fast step (`TrainConfig.step="fast"`, compiled) and
the fast step with the variant, on the same initial weights, batches and flow noise (synthetic batches,
as `v2f bench train`); `max_loss_diff` is the largest difference of the variant's loss from the fast
step's over the timed steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

from cli.output import print_figures
from contact_policy.bench import randomize_zero_init, synthetic_batches
from contact_policy.config import preset
from contact_policy.train import Trainer


def _group_mean_matrix(channels: int, groups: int, count: int) -> torch.Tensor:
    """(C, C): row c averages the per-channel sums of c's group, `count` elements per group."""
    group = torch.arange(channels) // (channels // groups)
    return (group[:, None] == group[None, :]).float() / count


class ChannelsLastGroupNormSiLU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, groups: int, eps: float):
        n, c, h, w = x.shape
        pixels = x.permute(0, 2, 3, 1).reshape(n, h * w, c)  # a view when x is channels-last
        to_group = _group_mean_matrix(c, groups, h * w * (c // groups)).to(x.device)
        mean = pixels.float().sum(1) @ to_group  # (N, C): each channel's group mean
        var = ((pixels.float() - mean[:, None]) ** 2).sum(1) @ to_group
        rstd = torch.rsqrt(var + eps)
        scale = rstd * weight
        y = F.silu(pixels.float() * scale[:, None] + (bias - mean * scale)[:, None]).to(x.dtype)
        ctx.save_for_backward(x, weight, bias, mean, rstd, to_group)
        return y.view(n, h, w, c).permute(0, 3, 1, 2)

    @staticmethod
    def backward(ctx, grad):
        x, weight, bias, mean, rstd, to_group = ctx.saved_tensors
        n, c, h, w = x.shape
        pixels = x.permute(0, 2, 3, 1).reshape(n, h * w, c).float()
        grad = grad.permute(0, 2, 3, 1).reshape(n, h * w, c).float()
        normed = (pixels - mean[:, None]) * rstd[:, None]
        z = normed * weight + bias
        sig = torch.sigmoid(z)
        dz = grad * sig * (1 + z * (1 - sig))  # through SiLU
        sum_dz, sum_dz_normed = dz.sum(1), (dz * normed).sum(1)
        m1 = (sum_dz * weight) @ to_group
        m2 = (sum_dz_normed * weight) @ to_group
        dx = rstd[:, None] * (dz * weight - m1[:, None] - normed * m2[:, None])
        dx = dx.to(x.dtype).view(n, h, w, c).permute(0, 3, 1, 2)
        return dx, sum_dz_normed.sum(0), sum_dz.sum(0), None, None


class _FusedStage(nn.Module):
    def __init__(self, norm: nn.GroupNorm) -> None:
        super().__init__()
        self.norm = norm

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_autocast_enabled("cpu"):
            x = x.to(torch.bfloat16)
        return ChannelsLastGroupNormSiLU.apply(x, self.norm.weight, self.norm.bias, self.norm.num_groups, self.norm.eps)


def use_fused_stages(trainer: Trainer) -> None:
    """Each (conv, GroupNorm, SiLU) stage of the convnet encoders becomes (conv, fused, identity)."""
    for view in trainer.model.images.views:
        layers = view.features
        for i in range(0, len(layers), 3):
            assert isinstance(layers[i + 1], nn.GroupNorm) and isinstance(layers[i + 2], nn.SiLU)
            layers[i + 1], layers[i + 2] = _FusedStage(layers[i + 1]), nn.Identity()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=12, help="timed steps of each variant")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if min(args.steps, args.warmup, args.threads) < 1:
        parser.error("--steps, --warmup and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    config, train = preset("sim")
    device = torch.device("cpu")
    variants = {
        "plain": Trainer(config, dataclasses.replace(train, step="plain", compile=False), device),
        "fast": Trainer(config, dataclasses.replace(train, step="fast", compile=True), device),
        "fast_groupnorm_cl": Trainer(config, dataclasses.replace(train, step="fast", compile=True), device),
    }
    for trainer in variants.values():
        randomize_zero_init(trainer.model, train.seed)
    # The Trainer compiled its model at construction; the compiled graph is traced at its first call, so
    # replacing modules now changes what is compiled.
    use_fused_stages(variants["fast_groupnorm_cl"])
    total = args.warmup + args.steps
    batches = synthetic_batches(config, train.batch_size, total, train.seed)
    times = {name: [] for name in variants}
    losses = {name: [] for name in variants}
    for i in range(total):
        names = list(variants) if i % 2 else list(reversed(variants))
        for name in names:
            generator = torch.Generator().manual_seed(train.seed + i)
            begin = time.perf_counter()
            loss = float(variants[name].step(batches[i], i, generator)[0])
            if i >= args.warmup:
                times[name].append(time.perf_counter() - begin)
                losses[name].append(loss)
        print(f"step {i + 1}/{total}", file=sys.stderr)
    medians = {name: statistics.median(t) * 1e3 for name, t in times.items()}
    result = {
        "ms_per_step": {name: round(ms, 1) for name, ms in medians.items()},
        "fast_over_plain": round(medians["plain"] / medians["fast"], 3),
        "fast_groupnorm_cl_over_plain": round(medians["plain"] / medians["fast_groupnorm_cl"], 3),
        "fast_groupnorm_cl_over_fast": round(medians["fast"] / medians["fast_groupnorm_cl"], 3),
        "max_loss_diff": max(abs(a - b) for a, b in zip(losses["fast"], losses["fast_groupnorm_cl"], strict=True)),
        "steps": args.steps,
        "threads": args.threads,
        "load_average": round(os.getloadavg()[0], 2),
    }
    print_figures(result, args.json)


if __name__ == "__main__":
    main()
