"""Rectified-flow training target and Euler sampler for action chunks (ForceFlow, eq. 1-2).

Path a^k = (1 - k) a^0 + k a^1 with a^0 the data and a^1 ~ N(0, I); the network regresses the constant
velocity a^1 - a^0 (MSE), and sampling integrates da/dk = v from k = 1 (noise) down to k = 0 (data).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

VelocityField = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (a^k, k of shape (B,)) -> velocity


def interpolate(data: torch.Tensor, noise: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """a^k for per-sample times k (B,)."""
    k = k.view(-1, *([1] * (data.dim() - 1))).to(data.dtype)
    return (1 - k) * data + k * noise


def flow_matching_loss(
    velocity: VelocityField, data: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """MSE between v(a^k, k) and a^1 - a^0, with k ~ U[0, 1] and a^1 ~ N(0, I) drawn per sample."""
    noise = torch.randn(data.shape, generator=generator, device=data.device, dtype=data.dtype)
    k = torch.rand(data.shape[0], generator=generator, device=data.device)
    predicted = velocity(interpolate(data, noise, k), k)
    return torch.mean((predicted.float() - (noise - data).float()) ** 2)


def euler_times(steps: int) -> torch.Tensor:
    """The flow times at which the Euler sampler evaluates the field: 1, 1 - 1/n, ..., 1/n."""
    return 1.0 - torch.arange(steps, dtype=torch.float32) / steps


def euler_sample(velocity: VelocityField, noise: torch.Tensor, steps: int) -> torch.Tensor:
    """Integrate from k = 1 to k = 0 in `steps` equal Euler steps: a <- a - (1/n) v(a, k)."""
    x = noise
    dk = 1.0 / steps
    for k in euler_times(steps).tolist():
        x = x - dk * velocity(x, torch.full((x.shape[0],), k, device=x.device))
    return x
