"""MinMax normalisation of state, motion and force to [-1, 1], and images to [-1, 1]; saved inside checkpoints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from contact_policy.config import FORCE_DIM, MOTION_DIM, STATE_DIM
from contact_policy.errors import CheckpointError

# A dimension whose demonstrations never vary (say, a gripper that stays closed) maps to 0 going in and
# back to its constant coming out: the network has nothing to learn there, and passing its output
# through at unit scale would turn a small error in normalised units into metres or newtons.
_MIN_RANGE = 1e-6


@dataclass(frozen=True)
class MinMax:
    """Per-dimension affine map of [low, high] onto [-1, 1]."""

    low: np.ndarray
    high: np.ndarray

    @staticmethod
    def fit(values: np.ndarray) -> MinMax:
        values = np.asarray(values, dtype=np.float64).reshape(-1, np.shape(values)[-1])
        return MinMax(values.min(axis=0), values.max(axis=0))

    def _affine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scale, half_span, center): y = (x - center) * scale and x = y * half_span + center."""
        span = self.high - self.low
        wide = span > _MIN_RANGE
        scale = np.where(wide, 2.0 / np.where(wide, span, 1.0), 0.0)
        return scale, np.where(wide, span / 2.0, 0.0), (self.high + self.low) / 2.0

    def normalize(self, x):
        scale, _, center = self._affine()
        if isinstance(x, torch.Tensor):
            scale_t = torch.as_tensor(scale, dtype=x.dtype, device=x.device)
            center_t = torch.as_tensor(center, dtype=x.dtype, device=x.device)
            return (x - center_t) * scale_t
        return (np.asarray(x) - center) * scale

    def unnormalize(self, y):
        _, half_span, center = self._affine()
        if isinstance(y, torch.Tensor):
            half_t = torch.as_tensor(half_span, dtype=y.dtype, device=y.device)
            center_t = torch.as_tensor(center, dtype=y.dtype, device=y.device)
            return y * half_t + center_t
        return np.asarray(y) * half_span + center

    def to_dict(self) -> dict:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @staticmethod
    def from_dict(values: dict) -> MinMax:
        return MinMax(np.asarray(values["low"], dtype=np.float64), np.asarray(values["high"], dtype=np.float64))


@dataclass(frozen=True)
class Normalizer:
    """The statistics a trained policy needs besides its weights.

    `state` covers the 7-D proprioception, `motion` the 7-D motion action, `force` both the force history
    input and the predicted next-step wrench (one physical quantity, one scale). `reference_quat` is the
    fixed orientation (w, x, y, z) that full-mode rotation vectors are measured from; interaction mode
    measures from the handover pose instead and stores the identity here.
    """

    state: MinMax
    motion: MinMax
    force: MinMax
    reference_quat: np.ndarray

    @staticmethod
    def fit(state: np.ndarray, motion: np.ndarray, force: np.ndarray, reference_quat=(1.0, 0.0, 0.0, 0.0)):
        return Normalizer(
            MinMax.fit(state), MinMax.fit(motion), MinMax.fit(force), np.asarray(reference_quat, dtype=np.float64)
        )

    def normalize_action(self, motion, force=None):
        """Motion (..., 7) and optional next-step wrench (..., 6) -> the normalised action (..., 7 or 13)."""
        parts = [self.motion.normalize(motion)]
        if force is not None:
            parts.append(self.force.normalize(force))
        if isinstance(parts[0], torch.Tensor):
            return torch.cat(parts, dim=-1)
        return np.concatenate(parts, axis=-1)

    def unnormalize_action(self, action):
        """Normalised action (..., 7 or 13) -> (motion (..., 7), wrench (..., 6) or None)."""
        motion = self.motion.unnormalize(action[..., :MOTION_DIM])
        force = self.force.unnormalize(action[..., MOTION_DIM:]) if action.shape[-1] > MOTION_DIM else None
        return motion, force

    def to_dict(self) -> dict:
        return {
            "state": self.state.to_dict(),
            "motion": self.motion.to_dict(),
            "force": self.force.to_dict(),
            "reference_quat": self.reference_quat.tolist(),
        }

    @staticmethod
    def from_dict(values: dict) -> Normalizer:
        try:
            normalizer = Normalizer(
                MinMax.from_dict(values["state"]),
                MinMax.from_dict(values["motion"]),
                MinMax.from_dict(values["force"]),
                np.asarray(values["reference_quat"], dtype=np.float64),
            )
        except (KeyError, TypeError) as error:
            raise CheckpointError(f"the checkpoint's normaliser is incomplete ({error!r})") from error
        sizes = (normalizer.state.low.size, normalizer.motion.low.size, normalizer.force.low.size)
        if sizes != (STATE_DIM, MOTION_DIM, FORCE_DIM):
            raise CheckpointError(f"the checkpoint's normaliser has sizes {sizes}, expected (7, 7, 6)")
        return normalizer


def images_to_unit_range(images: torch.Tensor) -> torch.Tensor:
    """uint8 images (any layout) -> float in [-1, 1] (mean 0.5, std 0.5 in [0, 1] units, as the paper)."""
    return images.float() * (2.0 / 255.0) - 1.0
