"""Offscreen RGB-D rendering of the model's cameras with OpenCV-convention intrinsics/extrinsics."""

from __future__ import annotations

import importlib.util

import mujoco
import numpy as np
from mujoco import gl_context

# Triton (pulled in by torch and torchvision) bundles its own LLVM, which segfaults when it is
# loaded after Mesa's llvmpipe has started; so load it first when it is installed (a small one-off cost).
if importlib.util.find_spec("triton") is not None:
    import triton  # noqa: F401

from v2f.geometry import MUJOCO_TO_OPENCV_CAMERA
from v2f.runtime.robot import CameraInfo


def camera_intrinsics(model: mujoco.MjModel, camera_id: int, width: int, height: int) -> np.ndarray:
    """K (3, 3) of a MuJoCo camera at `width` x `height`, from its sensor or its fovy."""
    if model.cam_sensorsize[camera_id].any():
        sensor_w, sensor_h = model.cam_sensorsize[camera_id]
        focal_x, focal_y, principal_x, principal_y = model.cam_intrinsic[camera_id]
        fx, fy = focal_x / sensor_w * width, focal_y / sensor_h * height
        # OpenCV puts pixel centres at integers, so the image centre is at (W - 1) / 2. MuJoCo's
        # horizontal principal offset has the opposite sign to OpenCV's (found by ray casting;
        # tests/test_cameras.py pins it).
        cx = (width - 1) / 2 - principal_x / sensor_w * width
        cy = (height - 1) / 2 + principal_y / sensor_h * height
    else:
        fy = (height / 2) / np.tan(np.deg2rad(model.cam_fovy[camera_id]) / 2)
        fx, cx, cy = fy, (width - 1) / 2, (height - 1) / 2
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def camera_pose(data: mujoco.MjData, camera_id: int) -> np.ndarray:
    """Camera-to-base transform (4, 4), OpenCV axes; the MuJoCo world frame is the base frame."""
    transform = np.eye(4)
    transform[:3, :3] = data.cam_xmat[camera_id].reshape(3, 3) @ MUJOCO_TO_OPENCV_CAMERA
    transform[:3, 3] = data.cam_xpos[camera_id]
    return transform


class CameraRig:
    """Renders named cameras of one model, colour and depth from a single pass.

    Hand-rolled on MuJoCo's low-level API instead of `mujoco.Renderer` because that class reads
    either colour or depth per render, and an RGB-D frame is most of the simulation's cost on a
    CPU (llvmpipe). Two render contexts share one GL context: RGB-D frames use 4x multisampling,
    because without it Mesa's depth values are off (measured against ray casts), and colour-only
    frames skip it, which makes them cheaper. Shadows and reflections are off: much cheaper and not
    needed here (the figures: docs/results.md).
    """

    DEPTH_SAMPLES = 4

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self.model, self.width, self.height = model, width, height
        if gl_context.GLContext is None:
            raise RuntimeError("no OpenGL backend for offscreen rendering: set MUJOCO_GL=egl (Mesa) or osmesa")
        self._gl = gl_context.GLContext(width, height)
        self._gl.make_current()
        configured = model.vis.quality.offsamples
        self._contexts = {}
        for samples in (0, self.DEPTH_SAMPLES):
            model.vis.quality.offsamples = samples
            context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
            context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z, as Renderer
            self._contexts[samples] = context
        model.vis.quality.offsamples = configured
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._options = mujoco.MjvOption()
        self._options.sitegroup[:] = 0  # no site markers in the images
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._zbuffer = np.empty((height, width), np.float32)
        extent = model.stat.extent
        self._near, self._far = model.vis.map.znear * extent, model.vis.map.zfar * extent

    def info(self, data: mujoco.MjData, name: str) -> CameraInfo:
        camera_id = self.model.camera(name).id
        return CameraInfo(
            name=name,
            width=self.width,
            height=self.height,
            intrinsics=camera_intrinsics(self.model, camera_id, self.width, self.height),
            base_from_camera=camera_pose(data, camera_id),
        )

    def render(self, data: mujoco.MjData, name: str, depth: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """RGB (H, W, 3) uint8 and, if asked, metric depth (H, W) float32 (0 = no return)."""
        self._camera.fixedcamid = self.model.camera(name).id
        mujoco.mjv_updateScene(
            self.model, data, self._options, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        self._gl.make_current()
        context = self._contexts[self.DEPTH_SAMPLES if depth else 0]
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
        mujoco.mjr_render(self._rect, self._scene, context)
        mujoco.mjr_readPixels(self._rgb, self._zbuffer if depth else None, self._rect, context)
        rgb = np.flipud(self._rgb).copy()  # OpenGL rows start at the bottom
        return rgb, (self._metric_depth(np.flipud(self._zbuffer)) if depth else None)

    def segmentation(self, data: mujoco.MjData, name: str) -> np.ndarray:
        """Geom id seen at each pixel (H, W) int32, -1 for background."""
        self._camera.fixedcamid = self.model.camera(name).id
        mujoco.mjv_updateScene(
            self.model, data, self._options, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            self._gl.make_current()
            context = self._contexts[0]  # ids must not be blended across samples
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
            mujoco.mjr_render(self._rect, self._scene, context)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, context)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        colour = np.flipud(self._rgb).astype(np.int64)
        segment = colour[..., 0] + (colour[..., 1] << 8) + (colour[..., 2] << 16)  # scene geom index + 1
        geom_of_segment = np.full(self._scene.ngeom + 1, -1, np.int32)
        for index in range(self._scene.ngeom):
            scene_geom = self._scene.geoms[index]
            if scene_geom.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                geom_of_segment[scene_geom.segid + 1] = scene_geom.objid
        return geom_of_segment[np.clip(segment, 0, self._scene.ngeom)]

    def _metric_depth(self, zbuffer: np.ndarray) -> np.ndarray:
        # MuJoCo renders with reversed Z (1 at the near plane, 0 at infinity-ish far plane), the
        # same mapping that mujoco.Renderer undoes.
        near, far = np.float32(self._near), np.float32(self._far)
        c_coef = -0.5 * (-(far + near) / (far - near)) - 0.5
        d_coef = -0.5 * (-(2 * far * near) / (far - near))
        depth = (d_coef / (zbuffer.astype(np.float64) + c_coef)).astype(np.float32)
        depth[depth >= 0.999 * far] = 0.0
        return depth

    def close(self) -> None:
        self._gl.make_current()
        for context in self._contexts.values():
            context.free()
        self._gl.free()
