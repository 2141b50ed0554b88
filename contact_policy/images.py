"""Camera frames to encoder input: HWC uint8 at the camera size -> CHW uint8 at the encoder size.

Training (when the store is loaded) and inference (each observation) both go through `prepare_frames`,
so the policy sees at run time exactly the pixels it was trained on.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def visible_views(images: torch.Tensor, use_fixed_view: bool) -> torch.Tensor:
    """(..., 2, 3, h, w) uint8 views in `VIEWS` order; without the fixed view its frames become mid-grey."""
    if use_fixed_view:
        return images
    blanked = images.clone()
    blanked[..., 0, :, :, :] = 128
    return blanked


def prepare_frames(frames: np.ndarray | torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, height, width) uint8, shrunk with antialiased bilinear filtering."""
    x = torch.as_tensor(np.ascontiguousarray(frames) if isinstance(frames, np.ndarray) else frames)
    x = x.permute(0, 3, 1, 2)
    if x.shape[-2:] == (height, width):
        return x.contiguous()
    y = F.interpolate(x.float(), size=(height, width), mode="bilinear", antialias=True, align_corners=False)
    return y.round_().clamp_(0, 255).to(torch.uint8)
