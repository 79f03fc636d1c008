"""The plant-watering arm: a Franka Panda (the URDF and meshes ``pybullet_data`` ships), posed from the task's state.

The task's dynamics are planar (:mod:`policies.envs.watering`); the arm is for drawing it and for checking that the
table area the task clips to is one the arm reaches with every tilt. Joint angles come from pybullet's inverse
kinematics in DIRECT mode (no window, no physics stepping), never from a hand-written solver. The end effector
(``panda_grasptarget``) holds the can at a fixed height, pointing down; the wrist tilts it about the table's y
axis, fingers forward, so the spout (behind the end effector, towards the base) dips as the can pours.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from policies.envs import watering as w
from policies.envs.watering import SPEC, WateringSpec

EE_HEIGHT = 0.35
"""Metres above the table (the arm's base stands on it) at which the end effector carries the can."""
EE_LINK = "panda_grasptarget"
ARM_JOINTS = 7
REST = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8)
"""A pose above the table to start from (the gripper's fingers, 0.02 m each, follow)."""
TILT_STEP = 0.25
"""From upright, the tilt is approached in steps of this (radians): pybullet's damped least squares converges
from a nearby pose, not from any."""
ROUNDS = 30
"""pybullet's IK answers from the joints it starts at; it is re-seeded with its own answer (and pulled towards it in
the null space, so no rest pose biases the answer) until forward kinematics is within ``TOLERANCE``."""
TOLERANCE = 2e-4


def urdf_path() -> Path:
    """The Panda's URDF inside the installed ``pybullet_data`` package (its meshes lie beside it)."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


@dataclass(frozen=True)
class ArmPose:
    joints: np.ndarray
    """The 7 arm joint angles (radians) from the base up, within the URDF's limits."""
    position: np.ndarray
    """Where forward kinematics puts the end effector (x, y, z), metres."""
    orientation: np.ndarray
    """Its quaternion (x, y, z, w)."""
    target: np.ndarray
    """Where it was asked to be, after clipping to the reachable table area."""

    @property
    def error(self) -> float:
        """Metres between the end effector and its target."""
        return float(np.linalg.norm(self.position - self.target))


class Arm:
    """One pybullet DIRECT client holding the Panda; :meth:`pose` answers one state at a time (thread-safe)."""

    def __init__(self, spec: WateringSpec = SPEC) -> None:
        import pybullet

        self.spec = spec
        self._p: Any = pybullet
        self._lock = threading.Lock()
        self._client = pybullet.connect(pybullet.DIRECT)
        self._robot = pybullet.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=self._client)
        joints = [self._call("getJointInfo", self._robot, j) for j in range(self._call("getNumJoints", self._robot))]
        self._ee = next(i for i, info in enumerate(joints) if info[12].decode() == EE_LINK)
        self._movable = [i for i, info in enumerate(joints) if info[2] != pybullet.JOINT_FIXED]
        self.lower = np.array([joints[j][8] for j in self._movable], float)
        self.upper = np.array([joints[j][9] for j in self._movable], float)
        self._rest = np.array([*REST, *([0.02] * (len(self._movable) - ARM_JOINTS))])

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return getattr(self._p, name)(*args, physicsClientId=self._client, **kwargs)

    def close(self) -> None:
        self._p.disconnect(self._client)

    def orientation(self, theta: float) -> tuple[float, float, float, float]:
        """The end effector's quaternion (x, y, z, w): pointing down, its fingers tilted forward by ``theta``."""
        down = self._p.getQuaternionFromEuler((np.pi, 0.0, 0.0))
        tilt = self._p.getQuaternionFromEuler((0.0, -float(theta), 0.0))
        return tuple(self._p.multiplyTransforms((0, 0, 0), tilt, (0, 0, 0), down)[1])  # type: ignore[return-value]

    def _set(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        for j, q in zip(self._movable, joints, strict=True):
            self._call("resetJointState", self._robot, j, float(q))
        state = self._call("getLinkState", self._robot, self._ee, computeForwardKinematics=True)
        return np.array(state[4]), np.array(state[5])

    def forward(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: the end effector's position and quaternion (x, y, z, w) for 7 arm joint angles."""
        with self._lock:
            return self._set(np.concatenate([np.asarray(joints, float), self._rest[ARM_JOINTS:]]))

    def pose(self, xy: np.ndarray, theta: float, seed: np.ndarray | None = None) -> ArmPose:
        """The joints that put the end effector at ``xy`` (clipped to the reachable table area) with tilt ``theta``.

        ``seed``: the previous frame's joints, when poses follow one another (a drawn trial): it starts there,
        which is near, instead of approaching the tilt from upright.
        """
        target = np.array([*w.clip_to_table(np.asarray(xy, float), self.spec), EE_HEIGHT])
        theta = float(np.clip(theta, 0.0, self.spec.max_tilt))
        ranges = (self.upper - self.lower).tolist()
        with self._lock:
            if seed is None:
                q = self._rest.copy()
                tilts = [*np.arange(0.0, theta, TILT_STEP)[1:], theta]
            else:
                q = np.concatenate([np.asarray(seed, float), self._rest[ARM_JOINTS:]])
                tilts = [theta]
            self._set(q)
            for tilt in tilts:
                orientation = self.orientation(tilt)
                for _ in range(ROUNDS if tilt == theta else 4):
                    q = np.array(
                        self._call(
                            "calculateInverseKinematics",
                            self._robot,
                            self._ee,
                            target.tolist(),
                            orientation,
                            lowerLimits=self.lower.tolist(),
                            upperLimits=self.upper.tolist(),
                            jointRanges=ranges,
                            restPoses=q.tolist(),
                            maxNumIterations=200,
                            residualThreshold=1e-8,
                        )
                    )
                    position, _ = self._set(q)
                    if tilt == theta and np.linalg.norm(position - target) < TOLERANCE:
                        break
            q = np.clip(q, self.lower, self.upper)  # pybullet's limits are soft: the drawn arm keeps the real ones
            position, quaternion = self._set(q)
        return ArmPose(q[:ARM_JOINTS].copy(), position, quaternion, target)


GRID_STEP = 0.025
"""Metres between the pose table's points on the table area (x and y)."""
TILT_GRID = 0.1
"""Radians between its tilts."""
MAX_TABLE_ERROR = 1e-3
"""Metres: a grid pose whose forward kinematics lands farther from its target is solved again from upright."""
BRANCH_GAP = 0.5
"""Radians: grid neighbours whose joints differ more than this in one joint are on different branches."""
"""Metres: a grid pose whose forward kinematics lands farther from its target is solved again from upright."""


class PoseTable:
    """The arm's joints on a grid of (x, y, tilt) over the reachable table area, interpolated between grid points.

    A drawn frame needs the joints of one state; pybullet's IK costs about 1.2 ms a pose even when seeded, which at
    50 participants and 20 Hz is more than a core. The table is solved once (row by row, each pose seeded by its
    neighbour, so the joints vary smoothly and interpolate well) and answers in microseconds; forward kinematics of
    an interpolated answer stays within millimetres of the target (``tests/policies/test_kinematics.py``).
    """

    def __init__(self, spec: WateringSpec = SPEC, arm: Arm | None = None) -> None:
        own = arm is None
        arm = arm or Arm(spec)
        self.spec = spec
        self.xs, self.ys, self.tilts = self.grid(spec)
        self.joints = np.zeros((len(self.xs), len(self.ys), len(self.tilts), ARM_JOINTS))
        try:
            for i, x in enumerate(self.xs):
                for j, y in enumerate(self.ys):
                    # Upright from the rest pose at every point (one branch of solutions across the table), then
                    # each tilt from the one before, as `Arm.pose` approaches a tilt; a miss is solved cold.
                    seed: np.ndarray | None = None
                    for k, theta in enumerate(self.tilts):
                        pose = arm.pose(np.array([x, y]), float(theta), seed=seed)
                        if pose.error > MAX_TABLE_ERROR:
                            pose = arm.pose(np.array([x, y]), float(theta))
                        self.joints[i, j, k] = seed = pose.joints
        finally:
            if own:
                arm.close()

    @staticmethod
    def grid(spec: WateringSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid's x, y and tilt values."""

        def axis(lo: float, hi: float, step: float) -> np.ndarray:
            return np.linspace(lo, hi, round((hi - lo) / step) + 1)

        return (
            axis(spec.low[0], spec.high[0], GRID_STEP),
            axis(spec.low[1], spec.high[1], GRID_STEP),
            axis(0.0, spec.max_tilt, TILT_GRID),
        )

    def __call__(self, xy: Sequence[float], theta: float) -> np.ndarray:
        """The 7 joint angles for the end effector at ``xy`` (clipped to the table area) tilted ``theta``.

        Trilinear between the 8 grid poses around it, leaving out those on another branch of solutions than the
        nearest one (past 0.9 rad the IK's answers switch branches between neighbours): a blend of two branches is
        no pose at all, while the nearest branch's poses are off by at most a grid cell.
        """
        # The grid is uniform: the cell is arithmetic (a frame's lookup is on the 20 Hz path of every participant).
        cells = []
        for axis, v in ((self.xs, float(xy[0])), (self.ys, float(xy[1])), (self.tilts, float(theta))):
            lo, n = float(axis[0]), len(axis)
            step = (float(axis[-1]) - lo) / (n - 1)
            f = min(max((v - lo) / step, 0.0), n - 1.0)
            i = min(int(f), n - 2)
            cells.append((i, f - i))
        (i, fx), (j, fy), (k, ft) = cells
        corners = self.joints[i : i + 2, j : j + 2, k : k + 2].reshape(8, ARM_JOINTS)
        gx, gy, gt = 1.0 - fx, 1.0 - fy, 1.0 - ft
        weights = np.array([a * b * c for a in (gx, fx) for b in (gy, fy) for c in (gt, ft)])
        nearest = corners[int(weights.argmax())]
        weights[np.abs(corners - nearest).max(axis=1) > BRANCH_GAP] = 0.0
        return (weights @ corners) / weights.sum()  # type: ignore[no-any-return]

    def save(self, path: Path) -> None:
        np.savez_compressed(path, xs=self.xs, ys=self.ys, tilts=self.tilts, joints=self.joints)

    @classmethod
    def load(cls, path: Path, spec: WateringSpec = SPEC) -> PoseTable | None:
        """The table saved at ``path``, or None when it is missing or solved for another grid."""
        if not path.exists():
            return None
        table = cls.__new__(cls)
        with np.load(path) as saved:
            table.xs, table.ys, table.tilts, table.joints = (saved[k] for k in ("xs", "ys", "tilts", "joints"))
        table.spec = spec
        fresh = cls.grid(spec)
        saved_grid = (table.xs, table.ys, table.tilts)
        if any(a.shape != b.shape or not np.allclose(a, b) for a, b in zip(fresh, saved_grid, strict=True)):
            return None
        return table


SHIPPED_TABLE = Path(__file__).resolve().parent / "artefacts" / "plant-watering" / "arm_poses.npz"
"""The default table area's poses, solved by ``python -m policies.kinematics`` (a test solves it again and compares)."""
_TABLES: dict[WateringSpec, PoseTable] = {}
_TABLES_LOCK = threading.Lock()


def pose_table(spec: WateringSpec = SPEC) -> PoseTable:
    """The process's pose table of the task's table area: the shipped one, else solved on first use (about 10 s).

    The geometry only (table area, tilt range) matters, so every pace of the task shares one table.
    """
    key = replace(SPEC, table_low=spec.table_low, table_high=spec.table_high, max_tilt=spec.max_tilt)
    with _TABLES_LOCK:
        if key not in _TABLES:
            _TABLES[key] = (PoseTable.load(SHIPPED_TABLE, key) if key == SPEC else None) or PoseTable(key)
        return _TABLES[key]


if __name__ == "__main__":
    SHIPPED_TABLE.parent.mkdir(parents=True, exist_ok=True)
    PoseTable().save(SHIPPED_TABLE)
    print(SHIPPED_TABLE)
