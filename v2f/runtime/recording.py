"""Rerun recording of a V2F episode: cameras, depth and point cloud, waypoint, paths, forces, stages.

Everything lives on one `step` timeline (control steps) plus `time` (simulated seconds). Entity
paths are fixed (tests read them back): `world/...` is 3D in the base frame, `camera/...` the 2D
streams, `force/...` the time series, `stages` the text log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pointing.deprojection import depth_to_points
from v2f.runtime.robot import Observation

FORCE_AXES = ("fx", "fy", "fz")
ENTITIES = (
    "camera/fixed/image",
    "camera/fixed/pointed",
    "camera/wrist/image",
    "camera/fixed/depth",
    "world/fixed_camera",
    "world/point_cloud",
    "world/waypoint",
    "world/waypoint_normal",
    "world/planned_path",
    "world/executed_path",
    "force/measured",
    "force/predicted",
    "stages",
)


def default_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera/fixed", name="fixed camera"),
                rrb.Spatial2DView(origin="camera/wrist", name="wrist camera"),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="scene"),
                rrb.Horizontal(
                    rrb.TimeSeriesView(origin="force", name="force (N)"),
                    rrb.TextLogView(origin="stages", name="stages"),
                ),
            ),
        ),
        collapse_panels=True,
    )


class EpisodeRecorder:
    """Writes one episode to an .rrd file as it happens (nothing is lost if the episode fails)."""

    def __init__(self, path: str | Path, application_id: str = "v2f_run") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream(application_id=application_id)
        self.stream.save(self.path, default_blueprint=default_blueprint())
        self._executed: list[np.ndarray] = []
        self._step = 0

    def set_step(self, step: int, time_s: float) -> None:
        self._step = step
        self.stream.set_time("step", sequence=step)
        self.stream.set_time("time", duration=time_s)

    def stage(self, text: str, level: str = "INFO") -> None:
        self.stream.log("stages", rr.TextLog(text, level=level))

    def scene(self, obs: Observation) -> None:
        """The first fixed-camera frame in 3D: pinhole, depth and its point cloud."""
        camera = obs.fixed_camera
        pose = camera.base_from_camera
        self.stream.log(
            "world/fixed_camera",
            rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
            rr.Pinhole(image_from_camera=camera.intrinsics, width=camera.width, height=camera.height),
        )
        self.stream.log("camera/fixed/depth", rr.DepthImage(obs.depth_fixed, meter=1.0))
        cloud = depth_to_points(obs.depth_fixed, camera.intrinsics, pose)
        valid = np.isfinite(cloud[..., 2])
        points, colours = cloud[valid], obs.rgb_fixed[valid]
        keep = slice(None, None, 2)
        self.stream.log("world/point_cloud", rr.Points3D(points[keep], colors=colours[keep], radii=0.002))

    def pointing(self, pixel: tuple[float, float], waypoint: np.ndarray, normal: np.ndarray) -> None:
        self.stream.log("camera/fixed/pointed", rr.Points2D([pixel], radii=4.0, colors=[(255, 40, 40)]))
        self.stream.log("world/waypoint", rr.Points3D([waypoint], radii=0.008, colors=[(255, 40, 40)]))
        self.stream.log("world/waypoint_normal", rr.Arrows3D(origins=[waypoint], vectors=[0.08 * normal]))

    def planned_path(self, tcp_points: np.ndarray) -> None:
        self.stream.log("world/planned_path", rr.LineStrips3D([tcp_points], colors=[(60, 160, 255)]))

    def observation(self, obs: Observation, predicted_force: np.ndarray | None = None) -> None:
        self.stream.log("camera/fixed/image", rr.Image(obs.rgb_fixed).compress(jpeg_quality=85))
        self.stream.log("camera/wrist/image", rr.Image(obs.rgb_wrist).compress(jpeg_quality=85))
        self._executed.append(obs.tcp_pose.position.copy())
        self.stream.log("world/executed_path", rr.LineStrips3D([np.array(self._executed)], colors=[(40, 200, 90)]))
        force_base = obs.tcp_pose.rotation @ obs.wrench_tcp[:3]
        for axis, value in zip(FORCE_AXES, force_base, strict=True):
            self.stream.log(f"force/measured/{axis}", rr.Scalars(float(value)))
        if predicted_force is not None:
            predicted_base = obs.tcp_pose.rotation @ predicted_force[:3]
            for axis, value in zip(FORCE_AXES, predicted_base, strict=True):
                self.stream.log(f"force/predicted/{axis}", rr.Scalars(float(value)))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
