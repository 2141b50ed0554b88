"""Builds the MuJoCo world: the xArm6 model file, one tool after the F/T sensor, table and cameras.

`assets/xarm6.xml` is the one robot model; tools are separate MJCF files attached at the
`tool_mount` site with MjSpec, so the simulator and the planner (which is handed the path that
`write_robot_mjcf` writes) see exactly the same kinematics, geometry and inertias.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from v2f.errors import ConfigError
from v2f.geometry import MUJOCO_TO_OPENCV_CAMERA, look_at, quat_from_matrix

ASSETS = Path(__file__).parent / "assets"
ARM_MJCF = ASSETS / "xarm6.xml"
TOOLS = ("pusher", "eraser", "gripper")
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 7))
TOOL_PREFIX = "tool/"  # names from a tool file appear as tool/tcp, tool/face, tool/gripper, ...
TCP_SITE = TOOL_PREFIX + "tcp"
ARM_ROOT_BODY = "link_base"  # the arm's root body (assets/xarm6.xml): the tool and sensor hang below it

# Scene collision classes (see xarm6.xml): the scene touches the robot and itself.
SCENE_CONTYPE, SCENE_CONAFFINITY = 1, 3


@dataclass(frozen=True)
class PinholeSpec:
    """Camera intrinsics at the rendered resolution, in pixels (OpenCV convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def scaled(self, width: int, height: int) -> PinholeSpec:
        sx, sy = width / self.width, height / self.height
        return PinholeSpec(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


# RealSense L515 depth stream (640x480, ~70 x 55 deg) scaled to 320x240; principal point off
# centre as on a real unit. D435 colour stream (640x480, ~69 x 42 deg... ) scaled likewise.
L515_320x240 = PinholeSpec(320, 240, fx=228.7, fy=228.9, cx=160.6, cy=119.3)
D435_320x240 = PinholeSpec(320, 240, fx=307.2, fy=307.0, cx=159.8, cy=120.4)


@dataclass(frozen=True)
class SceneObject:
    """A rigid primitive in the scene, expressed in the base frame (the planner reads these too)."""

    name: str
    shape: str  # "box" | "cylinder" | "sphere" | "capsule"
    size: tuple[float, ...]  # MuJoCo half-sizes
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)
    friction: float = 0.8
    collide: bool = True  # False: visual only (marks, stems)


@dataclass(frozen=True)
class WorldConfig:
    tool: str = "pusher"
    physics_hz: float = 600.0
    image_width: int = 320
    image_height: int = 240
    fixed_camera_eye: tuple[float, float, float] = (1.15, 0.0, 0.85)
    fixed_camera_target: tuple[float, float, float] = (0.42, 0.0, 0.0)
    objects: tuple[SceneObject, ...] = field(default_factory=tuple)


TABLE = SceneObject("table", "box", (0.6, 0.6, 0.02), (0.35, 0.0, -0.02), rgba=(0.55, 0.45, 0.35, 1))


def build_robot_spec(tool: str) -> mujoco.MjSpec:
    """The arm with `tool` attached after the force/torque sensor."""
    if tool not in TOOLS:
        raise ConfigError(f"unknown tool {tool!r}; choose one of {', '.join(TOOLS)}")
    arm = mujoco.MjSpec.from_file(str(ARM_MJCF))
    tool_spec = mujoco.MjSpec.from_file(str(ASSETS / "tools" / f"{tool}.xml"))
    mount = arm.site("tool_mount")
    arm.attach(tool_spec, site=mount, prefix=TOOL_PREFIX)
    return arm


def write_robot_mjcf(tool: str, path: Path) -> Path:
    """Write the arm-plus-tool model as one MJCF file (what the planner loads)."""
    spec = build_robot_spec(tool)
    spec.compile()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(spec.to_xml())
    tmp.replace(path)
    return path


def build_world_spec(config: WorldConfig) -> mujoco.MjSpec:
    """The robot with its tool, standing at the base-frame origin on the table, plus the scene."""
    spec = build_robot_spec(config.tool)  # the world frame is the robot base frame
    spec.modelname = f"xarm6_{config.tool}"
    spec.option.timestep = 1.0 / config.physics_hz
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.global_.offwidth = max(640, config.image_width)
    spec.visual.global_.offheight = max(480, config.image_height)
    spec.visual.quality.shadowsize = 0
    # Coarser tessellation of round shapes (MuJoCo's default is 28 x 16): at 320x240 the
    # difference is invisible and CPU rendering gets faster (docs/results.md).
    spec.visual.quality.numslices = 16
    spec.visual.quality.numstacks = 8
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 10.0
    spec.stat.extent = 2.0
    spec.stat.center = [0.35, 0.0, 0.2]

    world = spec.worldbody
    world.add_light(pos=[0.4, -0.6, 2.0], dir=[0.0, 0.3, -1.0], diffuse=[0.7, 0.7, 0.7], castshadow=False)
    world.add_light(pos=[1.2, 0.8, 1.6], dir=[-0.5, -0.3, -1.0], diffuse=[0.4, 0.4, 0.4], castshadow=False)
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 3.0],
        pos=[0, 0, -0.76],  # one grid cell: cheap
        rgba=[0.35, 0.37, 0.4, 1],
        contype=SCENE_CONTYPE,
        conaffinity=SCENE_CONAFFINITY,
    )
    for obj in (TABLE, *config.objects):
        add_scene_object(world, obj)
    _add_fixed_camera(world, config)
    return spec


def add_scene_object(body: mujoco.MjsBody, obj: SceneObject) -> mujoco.MjsGeom:
    shapes = {
        "box": mujoco.mjtGeom.mjGEOM_BOX,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
        "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
        "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    }
    if obj.shape not in shapes:
        raise ConfigError(f"scene object {obj.name!r}: unknown shape {obj.shape!r}; use one of {sorted(shapes)}")
    size = list(obj.size) + [0.0] * (3 - len(obj.size))
    return body.add_geom(
        name=obj.name,
        type=shapes[obj.shape],
        size=size,
        pos=list(obj.position),
        quat=list(obj.quaternion),
        rgba=list(obj.rgba),
        friction=[obj.friction, 0.02, 0.001],
        contype=SCENE_CONTYPE if obj.collide else 0,
        conaffinity=SCENE_CONAFFINITY if obj.collide else 0,
    )


def _add_fixed_camera(world: mujoco.MjsBody, config: WorldConfig) -> None:
    pinhole = L515_320x240.scaled(config.image_width, config.image_height)
    rotation_cv = look_at(np.array(config.fixed_camera_eye), np.array(config.fixed_camera_target))
    camera = world.add_camera(
        name="fixed",
        pos=list(config.fixed_camera_eye),
        quat=list(quat_from_matrix(rotation_cv @ MUJOCO_TO_OPENCV_CAMERA)),
    )
    set_camera_intrinsics(camera, pinhole)


def set_camera_intrinsics(camera: mujoco.MjsCamera, pinhole: PinholeSpec) -> None:
    """Give a MuJoCo camera exact pinhole intrinsics (MuJoCo's principal point is an offset)."""
    pixel = 1e-5  # metres per pixel of the notional sensor; only ratios matter
    camera.resolution = [pinhole.width, pinhole.height]
    camera.sensor_size = [pinhole.width * pixel, pinhole.height * pixel]
    camera.focal_pixel = [pinhole.fx, pinhole.fy]
    # Sign of the horizontal offset: see v2f.sim.cameras.camera_intrinsics.
    camera.principal_pixel = [(pinhole.width - 1) / 2 - pinhole.cx, pinhole.cy - (pinhole.height - 1) / 2]
