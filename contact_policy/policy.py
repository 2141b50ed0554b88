"""The ForceFlow policy at run time: observation buffers, normalisation, frames, and chunk prediction.

    policy = ForceFlowPolicy.from_checkpoint("runs/press", device="cpu")
    policy.reset()                       # at the handover: the next observation's pose becomes the frame
    for each control step:
        obs = PolicyObservation(rgb_fixed, rgb_wrist, tcp_pose, gripper, wrench)
        if re-planning:
            chunk = policy.predict_chunk(obs)    # .actions (64, 7) base-frame commands, .forces (64, 6) or None
        else:
            policy.observe(obs)          # keeps the force history and the last frames current

Every control step must reach the policy (`observe` or `predict_chunk`): the force history is the last
H steps, not the last H calls. `actions[i]` has the layout of the dataset's `data/action`: target minus
base position (3, m, base frame), rotation vector from base to target (3, rad, base frame), gripper
command. The base pose is `chunk.base_pose(measured)`: with `action_anchor="step"` the pose measured at
step i, as the expert's commands were; with `"chunk"` the pose measured when the chunk was predicted.
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from contact_policy import flow, frames
from contact_policy.checkpoint import load_model
from contact_policy.config import FORCE_DIM, MOTION_DIM, STATE_DIM, ForceFlowConfig
from contact_policy.errors import ObservationError
from contact_policy.fast import FastSampler, PlainSampler
from contact_policy.flow import Guide
from contact_policy.images import prepare_frames
from contact_policy.model import ForceFlow
from contact_policy.normalizer import Normalizer


@dataclass(frozen=True)
class PolicyObservation:
    """What the policy reads at one control step (the fields of `v2f.runtime.robot.Observation` it needs)."""

    rgb_fixed: np.ndarray  # (240, 320, 3) uint8, fixed (global) camera
    rgb_wrist: np.ndarray  # (240, 320, 3) uint8, wrist camera
    tcp_pose: np.ndarray  # (7,) position (m) then quaternion w, x, y, z; tcp in the base frame
    gripper: float  # measured closure, 0 open .. 1 closed
    wrench: np.ndarray  # (6,) force (N) then torque (N m) on the tool, tcp frame, tared


class Chunk(NamedTuple):
    actions: np.ndarray  # (Ha, 7) base-frame commands, layout of data/action
    forces: np.ndarray | None  # (Ha, 6) predicted next-step wrench (tcp frame), None without force prediction
    # The pose (7,) every row applies to (action_anchor "chunk": the pose measured when the chunk was
    # predicted); None: row i applies to the pose measured at step i (action_anchor "step").
    anchor: np.ndarray | None = None
    normalized: np.ndarray | None = None  # (Ha, A) the chunk as sampled, in the network's units

    def base_pose(self, measured: np.ndarray) -> np.ndarray:
        """The pose (7,) the next row applies to, given the pose measured now."""
        return measured if self.anchor is None else self.anchor


@dataclass(frozen=True)
class ChunkPrefix:
    """The previous chunk's plan that a new chunk continues (real-time chunking, Black et al. 2025).

    `start` is the previous chunk's row that coincides with the new chunk's row 0 (the step of the
    observation the new chunk is predicted from); `frozen` new rows will have run from the previous
    chunk by the time the new one arrives (the inference delay in steps). The new chunk is inpainted
    to agree with them and blends into the rest of the previous plan.
    """

    chunk: Chunk
    start: int
    frozen: int
    max_guidance: float = 5.0
    jacobian: bool = True  # False: the identity for the field's Jacobian (no backward pass; compiled steps)


@dataclass
class _Frame:
    images: torch.Tensor  # (2, 3, h, w) uint8 at the encoder size
    state: np.ndarray  # (7,) pose in the policy frame + gripper
    token: torch.Tensor | None = None  # the frame's visual token, once encoded


class ForceFlowPolicy:
    """Closed-loop ForceFlow: `reset()` at the handover, then `observe` / `predict_chunk` every control step."""

    def __init__(
        self,
        model: ForceFlow,
        normalizer: Normalizer,
        *,
        device: str | torch.device = "cpu",
        fast: bool = True,
        dtype: str = "bf16",
        compile: bool = True,
        euler_steps: int | None = None,
        seed: int = 0,
    ) -> None:
        self.config: ForceFlowConfig = model.config
        self.normalizer = normalizer
        self.device = torch.device(device)
        self.euler_steps = euler_steps or self.config.euler_steps
        model = model.to(self.device).eval()
        self.sampler = (
            FastSampler(model, self.euler_steps, dtype=dtype, compile=compile)
            if fast
            else PlainSampler(model, self.euler_steps)
        )
        self._seed = seed
        self.last_normalized: np.ndarray | None = None  # the last chunk in normalised units, for diagnostics
        self._warmed_at: int | None = None  # the intra-op thread count `warm_up` last ran at
        self.reset()

    @staticmethod
    def from_checkpoint(
        directory: str | os.PathLike,
        device: str | torch.device = "cpu",
        expected: ForceFlowConfig | None = None,
        **options,
    ) -> ForceFlowPolicy:
        """Load the EMA weights, config and normaliser of `directory/checkpoint.pt`; `options` as the constructor."""
        model, checkpoint = load_model(directory, expected, device)
        return ForceFlowPolicy(model, checkpoint.normalizer, device=device, **options)

    def reset(self, handover_pose: np.ndarray | None = None, seed: int | None = None) -> None:
        """Forget all history. In interaction mode the frame is `handover_pose` (7,) or else the next observed pose."""
        self._frames: deque[_Frame] = deque(maxlen=self.config.obs_horizon)
        self._wrenches: deque[np.ndarray] = deque(maxlen=self.config.force_history)
        self._generator = torch.Generator(self.device).manual_seed(self._seed if seed is None else seed)
        self._reference: tuple[np.ndarray, np.ndarray] | None = None
        if self.config.mode == "full":
            self._reference = (np.zeros(3), frames.quat_to_matrix(self.normalizer.reference_quat))
        elif handover_pose is not None:
            pose = _vector(handover_pose, (7,), "handover_pose")
            self._reference = (pose[:3], frames.quat_to_matrix(pose[3:]))

    def warm_up(self) -> None:
        """Run the sampler once on blank inputs of every shape a closed loop gives it, leaving the policy's
        state alone. A compiled sampler compiles at its first call (a minute or more); warmed up before the
        episode, that call is not the first chunk, whose time would otherwise be charged to the arm. A
        compiled graph is specialised to the intra-op thread count: warm up after setting it."""
        if self._warmed_at == torch.get_num_threads():
            return
        c = self.config
        blank = torch.zeros((c.obs_horizon, 2, 3, c.image_height, c.image_width), dtype=torch.uint8, device=self.device)
        for count in range(1, c.obs_horizon + 1):  # frames are encoded once each: 1 to To new ones per chunk
            tokens = self.sampler.encode_images(blank[:count])
        state = torch.zeros((1, c.obs_horizon, STATE_DIM), device=self.device)
        force = torch.zeros((1, c.force_history, FORCE_DIM), device=self.device)
        noise = torch.zeros((1, c.action_horizon, c.action_dim), device=self.device)
        self.sampler.sample(tokens[None], state, force, noise)
        self._warmed_at = torch.get_num_threads()

    def observe(self, observation: PolicyObservation) -> None:
        """Append one control step to the observation and force-history buffers."""
        pose = _vector(observation.tcp_pose, (7,), "tcp_pose")
        wrench = _vector(observation.wrench, (FORCE_DIM,), "wrench")
        gripper = float(observation.gripper)
        if not np.isfinite(gripper):
            raise ObservationError(f"gripper is {gripper}; expected a closure in 0..1")
        images = [self._image(getattr(observation, name), name) for name in ("rgb_fixed", "rgb_wrist")]
        if self._reference is None:
            self._reference = (pose[:3], frames.quat_to_matrix(pose[3:]))
        position, rotation = self._reference
        state = np.concatenate([frames.pose_in_frame(pose, position, rotation), [gripper]])
        prepared = prepare_frames(np.stack(images), self.config.image_height, self.config.image_width)
        self._frames.append(_Frame(prepared, state))
        self._wrenches.append(wrench)
        self._last_pose = pose

    @torch.inference_mode()
    def predict_chunk(self, observation: PolicyObservation | None = None, prefix: ChunkPrefix | None = None) -> Chunk:
        """Observe `observation` (when given), then sample a chunk of `action_horizon` steps; with a `prefix`,
        one that continues the previous chunk's plan (real-time chunking)."""
        if observation is not None:
            self.observe(observation)
        if not self._frames:
            raise ObservationError("predict_chunk before any observation; pass one or call observe() first")
        c = self.config
        frames_ = [self._frames[0]] * (c.obs_horizon - len(self._frames)) + list(self._frames)
        wrenches = [self._wrenches[0]] * (c.force_history - len(self._wrenches)) + list(self._wrenches)
        todo: list[_Frame] = []
        for frame in frames_:  # encode each frame once: a frame stays in the buffer for To calls
            if frame.token is None and all(frame is not seen for seen in todo):
                todo.append(frame)
        if todo:
            tokens = self.sampler.encode_images(torch.stack([f.images for f in todo]).to(self.device))
            for frame, token in zip(todo, tokens, strict=True):
                frame.token = token
        tokens = torch.stack([f.token for f in frames_])[None]
        state = self.normalizer.state.normalize(
            torch.as_tensor(np.stack([f.state for f in frames_]), dtype=torch.float32)
        )
        force = self.normalizer.force.normalize(torch.as_tensor(np.stack(wrenches), dtype=torch.float32))
        noise = torch.randn((1, c.action_horizon, c.action_dim), generator=self._generator, device=self.device)
        guide = self._guide(prefix) if prefix is not None else None
        normalized = self.sampler.sample(
            tokens, state[None].to(self.device), force[None].to(self.device), noise, guide=guide
        )[0]
        normalized = normalized.float().cpu().numpy()
        self.last_normalized = normalized
        motion, force_pred = self.normalizer.unnormalize_action(normalized.astype(np.float64))
        actions = frames.motion_to_base(motion, self._reference[1])
        return Chunk(actions, force_pred, self._last_pose if c.action_anchor == "chunk" else None, normalized)

    def _guide(self, prefix: ChunkPrefix) -> Guide:
        """The previous chunk's rows from `prefix.start` on, in this chunk's frame and units, and their weights."""
        c = self.config
        horizon = c.action_horizon
        if not 0 <= prefix.start < horizon:
            raise ValueError(f"prefix start must be 0 to {horizon - 1}, got {prefix.start}")
        overlap = horizon - prefix.start
        frozen = min(max(prefix.frozen, 0), overlap)
        old = prefix.chunk
        if c.action_anchor == "chunk":  # rows relative to the old anchor: re-express them from the new one
            motion = _reanchor(old.actions[prefix.start :], old.anchor, self._last_pose)
            rows = self.normalizer.motion.normalize(frames.motion_to_frame(motion, self._reference[1]))
        elif old.normalized is not None:  # rows relative to the pose measured at each step: as they are
            rows = old.normalized[prefix.start :, :MOTION_DIM]
        else:
            rows = self.normalizer.motion.normalize(
                frames.motion_to_frame(old.actions[prefix.start :], self._reference[1])
            )
        target = np.zeros((horizon, c.action_dim), dtype=np.float32)
        target[:overlap, :MOTION_DIM] = rows
        weights = torch.zeros(horizon, c.action_dim)
        weights[:, :MOTION_DIM] = flow.prefix_weights(horizon, overlap, frozen)[:, None]  # predicted forces stay free
        return Guide(
            torch.as_tensor(target)[None].to(self.device), weights.to(self.device), prefix.max_guidance, prefix.jacobian
        )

    def _image(self, image: np.ndarray, name: str) -> np.ndarray:
        expected = (self.config.camera_height, self.config.camera_width, 3)
        image = np.asarray(image)
        if image.shape != expected or image.dtype != np.uint8:
            raise ObservationError(
                f"{name} is {image.dtype} {image.shape}; the policy reads uint8 RGB {expected} (height, width, 3)"
            )
        return image


def _reanchor(actions: np.ndarray, old_anchor: np.ndarray, new_anchor: np.ndarray) -> np.ndarray:
    """Rows (n, 7) relative to `old_anchor` (position delta, rotation vector from it, gripper), relative to
    `new_anchor` instead: the same targets."""
    old_rotation, new_rotation = frames.quat_to_matrix(old_anchor[3:]), frames.quat_to_matrix(new_anchor[3:])
    position = old_anchor[:3] + actions[:, :3] - new_anchor[:3]
    rotation = frames.rotvec_to_matrix(actions[:, 3:6]) @ old_rotation @ new_rotation.T
    return np.concatenate([position, frames.matrix_to_rotvec(rotation), actions[:, 6:7]], axis=-1)


def _vector(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ObservationError(f"{name} has shape {array.shape}, expected {shape}")
    if not np.isfinite(array).all():
        raise ObservationError(f"{name} holds non-finite values {array.tolist()}; check the sensor (tare, cable)")
    return array
