"""One pointing query from files (`v2f point`): image and instruction to pixels, and with depth
and a camera file to base-frame waypoints with surface normals.

Depth files: `.npy` holds metres (float) or raw sensor units (integers, times `depth_scale`);
16-bit PNG holds sensor units, millimetres by default (`depth_scale` 0.001 m, RealSense style).
Camera files are JSON with `intrinsics` (3x3 K) and `base_from_camera` (4x4 camera-to-base),
the keys `CameraInfo.to_json()` writes.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pointing.deprojection import Waypoint, deproject_waypoint
from pointing.errors import PointingError
from pointing.pointer import Pointer
from pointing.records import Pixel, check_inside, load_rgb


@dataclass(frozen=True)
class Camera:
    intrinsics: np.ndarray  # (3, 3) K, pixels
    base_from_camera: np.ndarray  # (4, 4) camera-to-base, metres


@dataclass(frozen=True)
class PointAnswer:
    pixels: list[Pixel]
    waypoints: list[Waypoint]  # one per pixel when depth and camera were given, else empty

    def to_json(self) -> dict:
        payload: dict = {"pixels": [p.to_json() for p in self.pixels]}
        if self.waypoints:
            payload["waypoints"] = [
                {
                    "pixel": w.pixel.to_json(),
                    "position_m": w.position.tolist(),
                    "normal": w.normal.tolist(),
                    "depth_m": w.depth_m,
                }
                for w in self.waypoints
            ]
        return payload


def load_depth(path: str | os.PathLike, depth_scale: float | None = None) -> np.ndarray:
    """A depth image as (H, W) float32 metres, 0 where the sensor had no return."""
    path = Path(path)
    if not path.is_file():
        raise PointingError(f"{path}: no such depth file")
    if path.suffix == ".npy":
        raw = np.load(path)
        scale = depth_scale if depth_scale is not None else (1.0 if raw.dtype.kind == "f" else 0.001)
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise PointingError(f"{path}: not a readable depth image (use .npy metres or 16-bit PNG millimetres)")
        scale = depth_scale if depth_scale is not None else 0.001
    if raw.ndim != 2:
        raise PointingError(f"{path}: depth must be one channel (H, W), got shape {raw.shape}")
    depth = raw.astype(np.float32) * np.float32(scale)
    depth[~np.isfinite(depth)] = 0.0
    return depth


def load_camera(path: str | os.PathLike) -> Camera:
    path = Path(path)
    try:
        payload = json.loads(path.read_text())
        intrinsics = np.asarray(payload["intrinsics"], dtype=float)
        base_from_camera = np.asarray(payload["base_from_camera"], dtype=float)
    except FileNotFoundError as error:
        raise PointingError(f"{path}: no such camera file") from error
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise PointingError(
            f"{path}: a camera file is JSON with 'intrinsics' (3x3) and 'base_from_camera' (4x4) ({error})"
        ) from error
    if intrinsics.shape != (3, 3) or base_from_camera.shape != (4, 4):
        raise PointingError(
            f"{path}: intrinsics must be 3x3 and base_from_camera 4x4, "
            f"got {intrinsics.shape} and {base_from_camera.shape}"
        )
    return Camera(intrinsics, base_from_camera)


def point_and_deproject(
    pointer: Pointer,
    image: np.ndarray,
    instruction: str,
    depth: np.ndarray | None = None,
    camera: Camera | None = None,
) -> PointAnswer:
    """The pointer's pixels and, given depth and camera, their waypoints."""
    if (depth is None) != (camera is None):
        raise PointingError("deprojection needs both the depth and the camera; give both or neither")
    height, width = image.shape[:2]
    pixels = [check_inside(p, width, height, what="the pointer's pixel") for p in pointer.point(image, instruction)]
    if depth is None:
        return PointAnswer(pixels, [])
    if depth.shape != (height, width):
        raise PointingError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but the image is {width}x{height}; align them first"
        )
    waypoints = [deproject_waypoint(p, depth, camera.intrinsics, camera.base_from_camera) for p in pixels]
    return PointAnswer(pixels, waypoints)


def point_from_files(
    pointer: Pointer,
    image_file: str | os.PathLike,
    instruction: str,
    depth_file: str | os.PathLike | None = None,
    camera_file: str | os.PathLike | None = None,
    depth_scale: float | None = None,
) -> PointAnswer:
    image = load_rgb(image_file)
    depth = load_depth(depth_file, depth_scale) if depth_file is not None else None
    camera = load_camera(camera_file) if camera_file is not None else None
    return point_and_deproject(pointer, image, instruction, depth, camera)
