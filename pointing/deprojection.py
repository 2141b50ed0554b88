"""Pinhole projection and deprojection between base-frame points and pixels (OpenCV convention).

Plain numpy on purpose: the camera arrives as K (3, 3) and the camera-to-base transform (4, 4),
so this works the same for the simulator's cameras and a calibrated RealSense.
"""

from __future__ import annotations

import numpy as np


class DeprojectionError(ValueError):
    """A pixel outside the image, or no valid depth where one is needed."""


def project_points(points_base: np.ndarray, intrinsics: np.ndarray, base_from_camera: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) as (u, v) of base-frame points (N, 3); points behind the camera give NaN."""
    points = np.atleast_2d(np.asarray(points_base, dtype=float))
    camera_from_base = np.linalg.inv(base_from_camera)
    in_camera = points @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    z = in_camera[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (in_camera @ intrinsics.T)[:, :2] / z[:, None]
    uv[z <= 0] = np.nan
    return uv


def deproject_pixel(
    u: float, v: float, depth_m: float, intrinsics: np.ndarray, base_from_camera: np.ndarray
) -> np.ndarray:
    """Base-frame point (3,) seen at pixel (u, v) at `depth_m` along the optical axis."""
    if not np.isfinite(depth_m) or depth_m <= 0:
        raise DeprojectionError(
            f"depth at pixel ({u:.1f}, {v:.1f}) is {depth_m}: a hole; pick another pixel or fill the depth"
        )
    ray = np.linalg.solve(intrinsics, np.array([u, v, 1.0]))
    point_camera = ray * depth_m
    return base_from_camera[:3, :3] @ point_camera + base_from_camera[:3, 3]


def pixel_depth(depth: np.ndarray, u: float, v: float) -> float:
    """Depth (m) of the pixel nearest to (u, v); raises if (u, v) is outside the image."""
    height, width = depth.shape
    col, row = int(round(u)), int(round(v))
    if not (0 <= col < width and 0 <= row < height):
        raise DeprojectionError(f"pixel ({u:.1f}, {v:.1f}) is outside the {width}x{height} image")
    return float(depth[row, col])
