"""DiT-1D velocity network: action tokens, AdaLN-Zero self-attention and MLP, gated cross-attention to vision.

Each block sees the vector condition (flow time + force/proprioception) through AdaLN modulation and the
visual sequence condition through cross-attention; every residual branch has a gate, and the gates,
the modulation linears and the output head start at zero (the network starts as the zero field).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


class FourierTimeEmbedding(nn.Module):
    """Untrainable random Fourier features of the flow time k: [cos(2 pi f k), sin(2 pi f k)], f ~ N(0, scale^2)."""

    def __init__(self, dim: int, scale: float) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.randn(dim // 2) * scale)

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        angles = 2 * math.pi * k.float()[:, None] * self.freqs[None, :]
        return torch.cat([angles.cos(), angles.sin()], dim=-1)


def sinusoidal_positions(length: int, dim: int) -> torch.Tensor:
    position = torch.arange(length, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)
    table[:, 0::2] = torch.sin(position * div)
    table[:, 1::2] = torch.cos(position * div)
    return table


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class CrossAttention(nn.Module):
    """Action tokens (queries) attend to the visual tokens: Q = h W_Q, K = c_seq W_K, V = c_seq W_V."""

    def __init__(self, dim: int, cond_dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(cond_dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        h = self.heads
        q = self.q(x).view(b, n, h, d // h).transpose(1, 2)
        k, v = self.kv(cond).view(b, cond.shape[1], 2, h, d // h).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class DiTBlock(nn.Module):
    """AdaLN-modulated self-attention, cross-attention, AdaLN-modulated MLP; each branch gated by the condition."""

    MODULATIONS = 7  # shift, scale, gate (self-attn); gate (cross-attn); shift, scale, gate (MLP)

    def __init__(self, dim: int, cond_dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        hidden = int(dim * mlp_ratio)
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = SelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.cross = CrossAttention(dim, cond_dim, heads)
        self.norm3 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.SiLU(), nn.Linear(hidden, dim))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, self.MODULATIONS * dim))

    def forward(self, x: torch.Tensor, emb: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, gate2, shift3, scale3, gate3 = self.modulation(emb)[:, None].chunk(self.MODULATIONS, -1)
        x = x + gate1 * self.attn(modulate(self.norm1(x), shift1, scale1))
        x = x + gate2 * self.cross(self.norm2(x), cond)
        return x + gate3 * self.mlp(modulate(self.norm3(x), shift3, scale3))


class FinalLayer(nn.Module):
    """AdaLN-modulated LayerNorm, then the MLP head to the action dimension."""

    def __init__(self, dim: int, out_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))
        self.head = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, out_dim))

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        shift, scale = self.modulation(emb)[:, None].chunk(2, -1)
        return self.head(modulate(self.norm(x), shift, scale))


class DiT1D(nn.Module):
    """v_theta(a^k, k, c_vec, c_seq) over an action chunk of `horizon` tokens."""

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        vector_dim: int,
        sequence_dim: int,
        sequence_length: int,
        d_model: int,
        depth: int,
        heads: int,
        mlp_ratio: float,
        time_scale: float,
    ) -> None:
        super().__init__()
        self.time_embed = FourierTimeEmbedding(vector_dim, time_scale)
        self.cond_embed = nn.Sequential(nn.Linear(vector_dim, d_model), nn.SiLU(), nn.Linear(d_model, d_model))
        self.x_proj = nn.Linear(action_dim, d_model)
        self.register_buffer("positions", sinusoidal_positions(horizon, d_model))
        # Cross-attention alone is blind to token order; a learned embedding per observation frame keeps
        # the visual sequence's temporal order.
        self.sequence_positions = nn.Parameter(torch.randn(sequence_length, sequence_dim) * 0.02)
        self.blocks = nn.ModuleList(DiTBlock(d_model, sequence_dim, heads, mlp_ratio) for _ in range(depth))
        self.final = FinalLayer(d_model, action_dim)
        self._init_weights()

    def _init_weights(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for block in self.blocks:
            nn.init.zeros_(block.modulation[-1].weight)
            nn.init.zeros_(block.modulation[-1].bias)
        nn.init.zeros_(self.final.modulation[-1].weight)
        nn.init.zeros_(self.final.modulation[-1].bias)
        nn.init.zeros_(self.final.head[-1].weight)
        nn.init.zeros_(self.final.head[-1].bias)

    def condition(self, k: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """The per-sample AdaLN input: embed(Fourier(k) + c_vec)."""
        return self.cond_embed(self.time_embed(k).to(vector.dtype) + vector)

    def forward(self, x: torch.Tensor, k: torch.Tensor, vector: torch.Tensor, sequence: torch.Tensor) -> torch.Tensor:
        emb = self.condition(k, vector)
        cond = sequence + self.sequence_positions
        h = self.x_proj(x) + self.positions
        for block in self.blocks:
            h = block(h, emb, cond)
        return self.final(h, emb)
