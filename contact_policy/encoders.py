"""Condition encoders: per-view image encoders (ResNet-18 or a light convnet), the low-dim and force MLPs."""

from __future__ import annotations

import torch
import torch.nn as nn
import torchvision

from contact_policy.config import FORCE_DIM, STATE_DIM, VIEWS, ForceFlowConfig


def resnet18_encoder(embed_dim: int) -> nn.Module:
    """torchvision ResNet-18, classifier replaced by 512 -> embed_dim; random init (no weights are downloaded)."""
    net = torchvision.models.resnet18(weights=None)
    net.fc = nn.Linear(net.fc.in_features, embed_dim)
    return net


class ConvNetEncoder(nn.Module):
    """A light encoder for CPU training: stride-2 conv stages, GroupNorm, SiLU, then the flattened map -> embed_dim.

    Flattening (instead of global pooling) keeps where things are in the image, which a contact policy
    that must centre a tool over a button depends on.
    """

    def __init__(self, channels: tuple[int, ...], embed_dim: int, height: int, width: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for i, out_ch in enumerate(channels):
            kernel = 5 if i == 0 else 3
            layers += [
                nn.Conv2d(in_ch, out_ch, kernel, stride=2, padding=kernel // 2, bias=False),
                nn.GroupNorm(min(8, out_ch), out_ch),
                nn.SiLU(),
            ]
            in_ch = out_ch
        self.features = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.features(torch.zeros(1, 3, height, width)).numel()
        self.head = nn.Linear(flat, embed_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(images).flatten(1))


def build_image_encoder(config: ForceFlowConfig) -> nn.Module:
    if config.image_encoder == "resnet18":
        return resnet18_encoder(config.image_embed_dim)
    return ConvNetEncoder(config.convnet_channels, config.image_embed_dim, config.image_height, config.image_width)


class ImageEncoders(nn.Module):
    """Encodes (B, T, V, 3, h, w) images in [-1, 1] to (B, T, V * embed): one token per frame, views concatenated."""

    def __init__(self, config: ForceFlowConfig) -> None:
        super().__init__()
        count = 1 if config.share_image_encoder else len(VIEWS)
        self.views = nn.ModuleList(build_image_encoder(config) for _ in range(count))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, t = images.shape[:2]
        if len(self.views) == 1:
            flat = self.views[0](images.flatten(0, 2))
            return flat.view(b, t, -1)
        per_view = [enc(images[:, :, i].flatten(0, 1)).view(b, t, -1) for i, enc in enumerate(self.views)]
        return torch.cat(per_view, dim=-1)


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """The paper's 2-layer condition MLPs (SiLU)."""
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.SiLU(), nn.Linear(hidden, out_dim))


class VectorEncoder(nn.Module):
    """c_vec: the low-dim MLP per frame (7 -> 64, x To), then the force MLP over the history (H x 6 -> 128)."""

    def __init__(self, config: ForceFlowConfig) -> None:
        super().__init__()
        self.state = mlp(STATE_DIM, config.state_hidden, config.state_embed_dim)
        self.force = (
            mlp(config.force_history * FORCE_DIM, config.force_hidden, config.force_embed_dim)
            if config.use_force
            else None
        )

    def forward(self, state: torch.Tensor, force_history: torch.Tensor | None) -> torch.Tensor:
        parts = [self.state(state).flatten(1)]
        if self.force is not None:
            parts.append(self.force(force_history.flatten(1)))
        return torch.cat(parts, dim=-1)
