"""`v2f dataset import-forceflow`: convert the ForceFlow authors' recordings to this project's store.

Their layout (zarr v2, written by zarr-python 2): `data/rgb_arm`, `data/rgb_fix` (N, 3, 240, 320)
uint8, `data/pos` (xyz in mm + roll/pitch/yaw in rad), `data/force` (6), `data/action` (6),
`data/gripper_state`, `data/gripper_action`, `data/episode`, `meta/episode_ends`. The images are
JPEG-compressed one frame per chunk by a numcodecs codec of the authors' own library, registered
nowhere else, so those chunks are read here directly: each chunk file is one JPEG image.

Assumptions, stated because the recordings do not say: rpy is the xArm SDK's convention
(R = Rz(yaw) Ry(pitch) Rx(roll)); `action` is the absolute target pose in the same units as
`pos`; forces are already in the tool frame in N and N m; a gripper value above 1 is an xArm
gripper count (850 open, 0 closed). Joints, depth, masks and keypoints do not exist there and are
stored as zeros / -1, flagged in the episode metadata (`source`, `has_ground_truth`).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import zarr

from v2f.dataset.store import DatasetError, DemoWriter
from v2f.geometry import quat_from_matrix, rotation_error
from v2f.sim.published_kinematics import rpy_matrix as _rpy_matrix

REQUIRED = (
    "data/rgb_arm",
    "data/rgb_fix",
    "data/pos",
    "data/force",
    "data/action",
    "data/gripper_state",
    "data/gripper_action",
    "meta/episode_ends",
)
XARM_GRIPPER_OPEN = 850.0


def _array_meta(src: Path, key: str) -> dict:
    meta_path = src / key / ".zarray"
    if not meta_path.exists():
        raise DatasetError(f"{src}: missing array {key} (no {key}/.zarray); is this a ForceFlow zarr v2 recording?")
    return json.loads(meta_path.read_text())


def read_jpeg_array(src: Path, key: str) -> np.ndarray:
    """An (N, 3, H, W) uint8 image array stored one JPEG per chunk, decoded to (N, H, W, 3) RGB."""
    meta = _array_meta(src, key)
    shape, chunks = meta["shape"], meta["chunks"]
    if len(shape) != 4 or shape[1] != 3 or chunks[0] != 1:
        raise DatasetError(
            f"{src}/{key}: expected (N, 3, H, W) images one frame per chunk, got shape {shape} chunks {chunks}"
        )
    codec = (meta.get("compressor") or {}).get("id", "none")
    separator = meta.get("dimension_separator", ".")
    frames = np.empty((shape[0], shape[2], shape[3], 3), np.uint8)
    for index in range(shape[0]):
        chunk = src / key / separator.join([str(index), "0", "0", "0"])
        if not chunk.exists():
            raise DatasetError(f"{src}/{key}: chunk {chunk.name} (frame {index}) is missing")
        image = cv2.imdecode(np.frombuffer(chunk.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        if image is None or image.shape[:2] != (shape[2], shape[3]):
            raise DatasetError(
                f"{src}/{key}: chunk {chunk.name} (frame {index}) is not a JPEG image of "
                f"{shape[3]}x{shape[2]}; its codec id is {codec!r}, which only JPEG chunks can stand in for"
            )
        frames[index] = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return frames


def _numeric(src: Path, key: str) -> np.ndarray:
    _array_meta(src, key)
    try:
        return np.asarray(zarr.open_array(str(src / key), mode="r", zarr_format=2)[:])
    except Exception as error:
        raise DatasetError(f"{src}/{key}: cannot be read ({type(error).__name__}: {error})") from error


def _pose(pos: np.ndarray) -> np.ndarray:
    """(N, 6) mm + rpy -> (N, 7) m + quaternion (w, x, y, z)."""
    out = np.empty((len(pos), 7))
    out[:, :3] = pos[:, :3] / 1000.0
    for i, (roll, pitch, yaw) in enumerate(pos[:, 3:6]):
        out[i, 3:] = quat_from_matrix(_rpy_matrix(roll, pitch, yaw))
    return out


def _closure(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, float).reshape(len(values))
    return 1.0 - values / XARM_GRIPPER_OPEN if values.max(initial=0) > 1.0 else values


def import_forceflow(src: str | Path, out: str | Path, task: str = "unknown", instruction: str = "") -> dict:
    src = Path(src)
    if not src.is_dir():
        raise DatasetError(f"{src} is not a directory; point at the root of the ForceFlow zarr recording")
    for key in REQUIRED:
        _array_meta(src, key)
    ends = _numeric(src, "meta/episode_ends").astype(np.int64)
    rgb_fix = read_jpeg_array(src, "data/rgb_fix")
    rgb_arm = read_jpeg_array(src, "data/rgb_arm")
    pos, force, action = _numeric(src, "data/pos"), _numeric(src, "data/force"), _numeric(src, "data/action")
    gripper, gripper_action = (
        _closure(_numeric(src, "data/gripper_state")),
        _closure(_numeric(src, "data/gripper_action")),
    )
    n = len(pos)
    for name, array in (
        ("rgb_fix", rgb_fix),
        ("rgb_arm", rgb_arm),
        ("force", force),
        ("action", action),
        ("gripper_state", gripper),
    ):
        if len(array) != n:
            raise DatasetError(
                f"{src}: data/{name} has {len(array)} rows but data/pos has {n}: the recording is truncated"
            )
    if len(ends) == 0 or ends[-1] != n:
        raise DatasetError(
            f"{src}: meta/episode_ends ends at {ends[-1] if len(ends) else 'nothing'}, data has {n} rows"
        )
    pose, target = _pose(pos), _pose(action)
    writer = DemoWriter(out)
    start = 0
    for end in ends:
        window = slice(start, int(end))
        length = int(end) - start
        rotation = np.array(
            [
                rotation_error(_rpy_matrix(*a[3:6]), _rpy_matrix(*p[3:6]))
                for a, p in zip(action[window], pos[window], strict=True)
            ]
        )
        steps = {
            "rgb_fixed": rgb_fix[window],
            "rgb_wrist": rgb_arm[window],
            "tcp_pose": pose[window],
            "gripper": gripper[window],
            "wrench": force[window],
            "joints": np.zeros((length, 6)),
            "action": np.concatenate(
                [target[window, :3] - pose[window, :3], rotation, gripper_action[window, None]], axis=1
            ),
            "target_pose": target[window],
            "time": np.arange(length) / 30.0,
        }
        magnitude = np.linalg.norm(force[window, :3], axis=1)
        episode = {
            "handover_index": 0,
            "success": True,
            "expert_force": float(magnitude.max()),
            "seed": -1,
            "keypoint_pixel": np.full(2, -1.0),
            "keypoint_base": np.zeros(3),
            "target_mask": np.zeros((240, 320), bool),
            "first_depth": np.zeros((240, 320)),
            "fixed_intrinsics": np.zeros((3, 3)),
            "fixed_extrinsics": np.eye(4),
        }
        meta = {
            "task": task,
            "instruction": instruction,
            "region": "train",
            "variant": "seen",
            "physical": {},
            "tool": "unknown",
            "source": "forceflow",
            "has_ground_truth": False,
        }
        writer.append(steps, episode, meta)
        start = int(end)
    return {"episodes": len(ends), "steps": n, "out": str(out)}
