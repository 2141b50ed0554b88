"""Rewrites a robot MJCF so Pinocchio reads it as MuJoCo does: frames inlined, classes and names resolved.

MuJoCo's `MjSpec.attach` (how the simulator mounts a tool on the arm) writes the attached tree
inside a `<frame>` element. Pinocchio 4.1 ignores `<frame>` and everything in it, so without this
step the tool's bodies, joints, geoms and its `tool/tcp` site would silently be missing from the
planner's model (the arm alone loads with nq=6 even for the gripper). Inlining composes each
frame's pose into its children, which is exact. Two smaller mismatches are fixed on the way: the
root default class is named "main" (MuJoCo's implicit name, which `attach` refers to), and a body
that shares its name with a joint (the gripper's fingers) is renamed `<name>_body`, because
Pinocchio's model reduction looks frames up by name and refuses ambiguous ones.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.errors import ModelError

# Elements that may sit in a frame and carry their own pose (pos + quat) in the frame's coordinates.
_POSED = ("body", "geom", "site", "camera", "light", "frame")
_ORIENTATION_ALIASES = ("axisangle", "euler", "xyaxes", "zaxis")


def flattened_mjcf(path: Path) -> str:
    """The MJCF text of `path` with every `<frame>` replaced by its (re-posed) children."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"robot MJCF {path} does not exist; write it with v2f.sim.model.write_robot_mjcf")
    try:
        tree = ET.parse(path)
    except ET.ParseError as error:
        raise ModelError(f"robot MJCF {path} is not valid XML: {error}") from error
    root = tree.getroot()
    if root.tag != "mujoco":
        raise ModelError(f"{path} is not an MJCF file (root element <{root.tag}>, expected <mujoco>)")
    worldbody = root.find("worldbody")
    if worldbody is None:
        raise ModelError(f"robot MJCF {path} has no <worldbody>")
    _inline_frames(worldbody, path)
    _name_root_default(root)
    _rename_bodies_named_like_joints(worldbody)
    _absolute_asset_dirs(root, path.parent)
    return ET.tostring(root, encoding="unicode")


def _name_root_default(root: ET.Element) -> None:
    # MuJoCo calls the outermost default class "main" (MjSpec.attach writes childclass="main" to
    # reset an attached tree to it); Pinocchio only knows classes that are named in the file.
    default = root.find("default")
    if default is None:
        default = ET.Element("default")
        root.insert(0, default)
    default.attrib.setdefault("class", "main")


def _rename_bodies_named_like_joints(worldbody: ET.Element) -> None:
    joint_names = {joint.get("name") for joint in worldbody.iter("joint")}
    for body in worldbody.iter("body"):
        if body.get("name") in joint_names:
            body.set("name", body.get("name") + "_body")


def _absolute_asset_dirs(root: ET.Element, directory: Path) -> None:
    # The inlined text is parsed from a temporary file, so relative asset paths must be anchored.
    for compiler in root.iter("compiler"):
        for key in ("assetdir", "meshdir", "texturedir"):
            compiler.set(key, str((directory / compiler.get(key, "")).resolve()))


def _inline_frames(parent: ET.Element, path: Path) -> None:
    index = 0
    while index < len(parent):
        child = parent[index]
        if child.tag != "frame":
            _inline_frames(child, path)
            index += 1
            continue
        _inline_frames(child, path)  # innermost first, so nested frames compose
        frame_pose = _pose_of(child, path)
        childclass = child.get("childclass")
        parent.remove(child)
        for offset, grandchild in enumerate(list(child)):
            if grandchild.tag in _POSED:
                _set_pose(grandchild, frame_pose * _pose_of(grandchild, path))
            if childclass is not None:
                key = "childclass" if grandchild.tag == "body" else "class"
                grandchild.attrib.setdefault(key, childclass)
            parent.insert(index + offset, grandchild)
        index += len(child)


def _pose_of(element: ET.Element, path: Path) -> pin.SE3:
    for alias in _ORIENTATION_ALIASES:
        if alias in element.attrib:
            raise ModelError(
                f"{path}: <{element.tag} name={element.get('name')!r}> inside a <frame> gives its orientation as "
                f"{alias!r}; only 'quat' is supported there: rewrite the model with MjSpec.to_xml, which writes quats"
            )
    if "fromto" in element.attrib:
        raise ModelError(
            f"{path}: <{element.tag} name={element.get('name')!r}> inside a <frame> uses 'fromto'; "
            "rewrite the model with MjSpec.to_xml, which writes pos and quat"
        )
    position = np.array([float(v) for v in element.get("pos", "0 0 0").split()])
    w, x, y, z = (float(v) for v in element.get("quat", "1 0 0 0").split())
    quat = pin.Quaternion(w, x, y, z)  # Eigen's constructor takes w first
    quat.normalize()
    return pin.SE3(quat.matrix(), position)


def _set_pose(element: ET.Element, pose: pin.SE3) -> None:
    x, y, z, w = pin.Quaternion(pose.rotation).coeffs()  # coeffs() are x, y, z, w
    element.set("pos", " ".join(f"{v:.17g}" for v in pose.translation))
    element.set("quat", " ".join(f"{v:.17g}" for v in (w, x, y, z)))
