"""The plant-watering arm in a viser scene: the Panda's own URDF and meshes (``pybullet_data``), parsed by yourdfpy,
drawn as one frame per joint with the link's mesh under it, and posed by assigning the 7 arm joints' rotations.

Why not ``viser.extras.ViserUrdf``: its ``update_cfg`` recomputes every link's transform through yourdfpy's scene
graph, 3.3 ms a frame measured here, and a served study poses 50 participants' arms 20 times a second. Here the
joints' fixed origins are read once and a frame costs 7 quaternion products (microseconds), of which viser sends
only the joints that turned. The meshes are the URDF's collision meshes: 10 k vertices (the visual ones have
130 k, 4 MB a participant on every new scene, too heavy for a software renderer and a crowd study's uplink).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh
import viser
import yourdfpy
from viser import _messages  # the fast orientation update, as render.place does for positions

from policies.kinematics import ARM_JOINTS, urdf_path

ROOT = "/arm"
LINK_COLOR = (236, 236, 240)
"""The Panda's white, a touch cooler than the table so its edges show."""
HAND_COLOR = (70, 70, 78)
FINGER_OPENING = 0.02
"""Metres each finger stands open (the pose the IK holds them at)."""


@dataclass(frozen=True)
class JointFrame:
    name: str
    """The viser node's name (nested under its parent joint's, so viser composes the chain)."""
    position: tuple[float, float, float]
    origin_wxyz: tuple[float, float, float, float]
    axis: tuple[float, float, float]
    actuated: bool


@dataclass(frozen=True)
class LinkMesh:
    frame: str
    vertices: np.ndarray
    faces: np.ndarray
    color: tuple[int, int, int]


def _wxyz(rotation: np.ndarray) -> tuple[float, float, float, float]:
    w, x, y, z = (float(v) for v in viser.transforms.SO3.from_matrix(rotation).wxyz)
    return w, x, y, z


def _multiply(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """The quaternion product a * b (w, x, y, z), in plain floats: seven of them a frame, for every participant."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@lru_cache(maxsize=1)
def panda() -> tuple[tuple[JointFrame, ...], tuple[LinkMesh, ...]]:
    """The arm's joint frames, from the base up, and each link's mesh in its joint's frame (read once a process)."""
    path = urdf_path()
    urdf = yourdfpy.URDF.load(
        path, build_scene_graph=False, load_meshes=False, build_collision_scene_graph=False, load_collision_meshes=False
    )
    children = {j.child for j in urdf.robot.joints}
    base = next(link.name for link in urdf.robot.links if link.name not in children)
    node_of = {base: ROOT}
    frames: list[JointFrame] = []
    pending = list(urdf.robot.joints)
    while pending:  # parents before children, whatever the file's order
        joint = next(j for j in pending if j.parent in node_of)
        pending.remove(joint)
        origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)
        position = origin[:3, 3].copy()
        if joint.type == "prismatic":  # the fingers: held open, never moved
            position += origin[:3, :3] @ np.asarray(joint.axis, float) * FINGER_OPENING
        name = f"{node_of[joint.parent]}/{joint.name}"
        node_of[joint.child] = name
        frames.append(
            JointFrame(
                name,
                (float(position[0]), float(position[1]), float(position[2])),
                _wxyz(origin[:3, :3]),
                (float(joint.axis[0]), float(joint.axis[1]), float(joint.axis[2])),
                joint.type == "revolute",
            )
        )
    meshes: list[LinkMesh] = []
    for link in urdf.robot.links:
        for i, collision in enumerate(link.collisions):
            if collision.geometry.mesh is None:
                continue
            mesh = trimesh.load(path.parent / collision.geometry.mesh.filename.removeprefix("package://"), force="mesh")
            if collision.origin is not None:
                mesh.apply_transform(np.asarray(collision.origin, float))
            dark = link.name in ("panda_hand", "panda_leftfinger", "panda_rightfinger")
            meshes.append(
                LinkMesh(
                    f"{node_of[link.name]}/mesh_{i}",
                    np.asarray(mesh.vertices, np.float32),
                    np.asarray(mesh.faces, np.uint32),
                    HAND_COLOR if dark else LINK_COLOR,
                )
            )
    actuated = [f for f in frames if f.actuated]
    assert len(actuated) == ARM_JOINTS, f"expected {ARM_JOINTS} revolute joints in {path}, got {len(actuated)}"
    return tuple(frames), tuple(meshes)


def orient(handle: viser.SceneNodeHandle, wxyz: Sequence[float]) -> None:
    """``handle.wxyz = wxyz``, the same state and message, without viser's ``np.allclose`` per assignment (as
    ``render.place`` does for positions); a turn the eye cannot see (1e-4 of a quaternion) is not sent."""
    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"Cannot assign to 'wxyz' on a removed {type(handle).__name__}.")
    current = impl.wxyz
    w, x, y, z = (float(v) for v in wxyz)
    if max(abs(current[0] - w), abs(current[1] - x), abs(current[2] - y), abs(current[3] - z)) < 1e-4:
        return
    current[:] = (w, x, y, z)
    impl.api._queue_scene_message(_messages.SetOrientationMessage(impl.name, (w, x, y, z)))


class ArmNodes:
    """One client's arm: its frames and meshes, added once and then posed frame by frame."""

    def __init__(self, client: viser.ClientHandle) -> None:
        frames, meshes = panda()
        scene = client.scene
        self.root = scene.add_frame(ROOT, show_axes=False)
        self._joints: list[tuple[viser.FrameHandle, JointFrame]] = []
        for frame in frames:
            handle = scene.add_frame(frame.name, show_axes=False, position=frame.position, wxyz=frame.origin_wxyz)
            if frame.actuated:
                self._joints.append((handle, frame))
        for mesh in meshes:
            scene.add_mesh_simple(
                mesh.frame, mesh.vertices, mesh.faces, color=mesh.color, flat_shading=False, cast_shadow=False,
                receive_shadow=False,
            )

    @property
    def alive(self) -> bool:
        """False once the scene was reset (a page between scene steps): the next scene adds the arm again."""
        return not self.root._impl.removed

    def pose(self, joints: np.ndarray) -> None:
        """The 7 arm joints (radians, base up): each joint frame turned about its axis from its fixed origin."""
        for (handle, frame), q in zip(self._joints, joints.tolist(), strict=True):
            s = math.sin(0.5 * q)
            ax, ay, az = frame.axis
            orient(handle, _multiply(frame.origin_wxyz, (math.cos(0.5 * q), ax * s, ay * s, az * s)))


_ARM_KEY = "_ioda_arm"
_ARMS_LOCK = threading.Lock()


def arm_of(client: viser.ClientHandle) -> ArmNodes:
    """The client's arm, added to its scene on first use and kept across scenes (its meshes are sent once).

    Kept on the client object itself, so it goes with the client (a study day's disconnected clients keep nothing).
    """
    with _ARMS_LOCK:
        found = vars(client).get(_ARM_KEY)
        if found is None or not found.alive:
            found = vars(client)[_ARM_KEY] = ArmNodes(client)
        return found  # type: ignore[no-any-return]
