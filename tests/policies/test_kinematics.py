"""The plant-watering arm: pybullet's IK of every pose the task can reach, checked by forward kinematics, and the
shipped pose table the scene draws from (solved again here and compared)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from policies.envs.watering import SPEC
from policies.kinematics import EE_HEIGHT, SHIPPED_TABLE, Arm, PoseTable, pose_table, urdf_path

TOLERANCE = 0.005
"""Metres: forward kinematics of the IK solution lands within 5 mm of the target."""


@pytest.fixture(scope="module")
def arm() -> Iterator[Arm]:
    a = Arm()
    yield a
    a.close()


def test_the_arm_ships_in_the_pybullet_package() -> None:
    path = urdf_path()
    assert path.exists() and (path.parent / "meshes" / "visual" / "link1.obj").exists()


@pytest.mark.parametrize("theta", np.linspace(0.0, SPEC.max_tilt, 4))
def test_fk_of_the_ik_solution_lands_on_the_target_over_the_whole_table(arm: Arm, theta: float) -> None:
    for x in np.linspace(SPEC.low[0], SPEC.high[0], 4):
        for y in np.linspace(SPEC.low[1], SPEC.high[1], 5):
            pose = arm.pose(np.array([x, y]), theta)
            position, quaternion = arm.forward(pose.joints)
            assert np.linalg.norm(position - [x, y, EE_HEIGHT]) <= TOLERANCE, (x, y, theta)
            turned = 2 * np.arccos(min(1.0, abs(float(np.dot(quaternion, arm.orientation(theta))))))
            assert turned < 0.02, (x, y, theta)  # radians: the can is tilted as asked
            assert ((pose.joints >= arm.lower[:7] - 1e-9) & (pose.joints <= arm.upper[:7] + 1e-9)).all()


def test_an_unreachable_pose_is_clipped_to_the_reachable_table_area(arm: Arm) -> None:
    pose = arm.pose(np.array([1.5, -0.9]), 3.0)
    np.testing.assert_allclose(pose.target, [SPEC.high[0], SPEC.low[1], EE_HEIGHT])
    assert pose.error <= TOLERANCE


def test_a_seeded_pose_follows_the_previous_frame(arm: Arm) -> None:
    first = arm.pose(np.array([0.5, 0.0]), 0.3)
    nxt = arm.pose(np.array([0.51, 0.01]), 0.4, seed=first.joints)
    assert nxt.error <= TOLERANCE and np.abs(nxt.joints - first.joints).max() < 0.5


def test_the_shipped_pose_table_is_what_its_command_solves(arm: Arm) -> None:
    shipped = PoseTable.load(SHIPPED_TABLE)
    assert shipped is not None, f"{SHIPPED_TABLE} is missing or solved for another grid: python -m policies.kinematics"
    np.testing.assert_allclose(PoseTable(arm=arm).joints, shipped.joints, atol=1e-6)


def test_a_drawn_pose_from_the_table_holds_the_can_where_the_state_says(arm: Arm) -> None:
    table, rng = pose_table(), np.random.default_rng(0)
    off, turned = [], []
    for _ in range(500):
        xy, theta = rng.uniform(SPEC.low, SPEC.high), rng.uniform(0.0, SPEC.max_tilt)
        position, quaternion = arm.forward(table(xy, theta))
        off.append(np.linalg.norm(position - [*xy, EE_HEIGHT]))
        turned.append(2 * np.arccos(min(1.0, abs(float(np.dot(quaternion, arm.orientation(theta)))))))
    # Between grid points on one branch: a millimetre; beside a branch switch, at most a grid cell's error.
    assert np.median(off) < 0.002 and max(off) < 0.015, (np.median(off), max(off))
    assert np.median(turned) < 0.01 and max(turned) < 0.07, (np.median(turned), max(turned))
