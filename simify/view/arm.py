"""The Panda for the viewer: its collision meshes per link and forward kinematics from its URDF.

The URDF and meshes are mani-skill's (``assets/robots/panda/panda_v2.urdf``, shipped in the
installed package, found without importing it). The collision meshes are drawn, a few hundred
triangles per link, so that a recording of the arm stays small.
"""

from __future__ import annotations

import functools
import importlib.util
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simify.view.errors import ViewError

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
TCP_LINK = "panda_hand_tcp"


@dataclass(frozen=True)
class Joint:
    """A URDF joint: ``origin`` places the child in the parent's frame at zero."""

    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class LinkMesh:
    """A link's drawn geometry in the link's frame."""

    link: str
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class Arm:
    """The Panda's joints (parents before children) and its drawn link meshes."""

    joints: tuple[Joint, ...]
    meshes: tuple[LinkMesh, ...]
    root: str

    def link_matrices(self, qpos, gripper: float | None, base: np.ndarray) -> dict[str, np.ndarray]:
        """World ``(4, 4)`` of every link at the joint positions.

        Args:
            qpos: ``(7,)`` the arm's joints (rad).
            gripper: The hand's opening (m; each finger moves half of it), None: closed.
            base: ``(4, 4)`` world pose of the arm's root link.
        """
        values = dict(zip(ARM_JOINTS, np.asarray(qpos, dtype=np.float64)))
        half = 0.0 if gripper is None else float(np.clip(gripper, 0.0, 0.08)) / 2
        values.update(dict.fromkeys(FINGER_JOINTS, half))
        frames = {self.root: np.asarray(base, dtype=np.float64)}
        for joint in self.joints:
            motion = np.eye(4)
            value = values.get(joint.name, 0.0)
            if joint.kind in ("revolute", "continuous"):
                motion[:3, :3] = _axis_angle(joint.axis, value)
            elif joint.kind == "prismatic":
                motion[:3, 3] = joint.axis * value
            frames[joint.child] = frames[joint.parent] @ joint.origin @ motion
        return frames


def _package_folder(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise ViewError(name, "package not installed: the arm cannot be drawn")
    return Path(next(iter(spec.submodule_search_locations)))


@functools.cache
def panda() -> Arm:
    """The Panda of mani-skill's ``panda_v2.urdf`` (read once)."""
    urdf = _package_folder("mani_skill") / "assets" / "robots" / "panda" / "panda_v2.urdf"
    try:
        robot = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ViewError(urdf, f"cannot be read: {exc}") from None
    joints = _ordered([_joint(j) for j in robot.iter("joint")])
    meshes = tuple(m for link in robot.iter("link") for m in _link_meshes(link, urdf.parent))
    children = {j.child for j in joints}
    root = next(j.parent for j in joints if j.parent not in children)
    return Arm(joints, meshes, root)


def _joint(element: ET.Element) -> Joint:
    axis = element.find("axis")
    return Joint(
        name=element.get("name", ""),
        kind=element.get("type", "fixed"),
        parent=element.find("parent").get("link"),
        child=element.find("child").get("link"),
        origin=_origin(element.find("origin")),
        axis=np.array(
            [float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()]
        ),
    )


def _ordered(joints: list[Joint]) -> tuple[Joint, ...]:
    """The joints with every parent link placed before its children."""
    placed = {j.parent for j in joints} - {j.child for j in joints}
    out: list[Joint] = []
    pending = list(joints)
    while pending:
        ready = [j for j in pending if j.parent in placed]
        if not ready:
            raise ViewError("panda_v2.urdf", "the joints do not form a tree")
        for j in ready:
            out.append(j)
            placed.add(j.child)
            pending.remove(j)
    return tuple(out)


def _link_meshes(link: ET.Element, folder: Path) -> list[LinkMesh]:
    """A link's collision geometry (meshes and boxes) in the link's frame."""
    import trimesh

    out = []
    for collision in link.findall("collision"):
        geometry = collision.find("geometry")
        mesh, box = geometry.find("mesh"), geometry.find("box")
        if mesh is not None:
            shape = trimesh.load(folder / mesh.get("filename"), force="mesh")
        elif box is not None:
            shape = trimesh.creation.box([float(v) for v in box.get("size").split()])
        else:
            continue
        shape.apply_transform(_origin(collision.find("origin")))
        out.append(
            LinkMesh(
                link.get("name"),
                np.asarray(shape.vertices, dtype=np.float32),
                np.asarray(shape.faces, dtype=np.uint32),
            )
        )
    return out


def _origin(element: ET.Element | None) -> np.ndarray:
    """An URDF ``<origin xyz rpy>`` as ``(4, 4)``."""
    out = np.eye(4)
    if element is None:
        return out
    roll, pitch, yaw = (float(v) for v in element.get("rpy", "0 0 0").split())
    out[:3, :3] = (
        _axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
        @ _axis_angle(np.array([0.0, 1.0, 0.0]), pitch)
        @ _axis_angle(np.array([1.0, 0.0, 0.0]), roll)
    )
    out[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
    return out


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)
