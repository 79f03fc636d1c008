"""The task interface and its registry: what a task module must declare, and the goal-navigation task moved onto it
with the very arithmetic it had."""

from __future__ import annotations

import subprocess
import sys
from typing import ClassVar

import numpy as np
import pytest

from policies.envs import SPEC, task
from policies.layouts import figure1_layouts
from policies.tasks import (
    DEFAULT_TASK,
    Task,
    TaskInterfaceError,
    all_variants,
    names,
    register,
    register_module,
    task_named,
    task_of,
)
from tests.cli import ROOT

GOAL_NAV = task_named("goal-nav-2d")
WATERING = task_named("plant-watering")


def test_the_shipped_tasks_and_their_variants_are_registered() -> None:
    assert {"goal-nav-2d", "plant-watering"} <= set(names()) and DEFAULT_TASK == "goal-nav-2d"
    assert len(all_variants()) == len(set(all_variants()))
    assert task_of("return-first") is GOAL_NAV and task_of("spill-stop") is WATERING
    for t in (GOAL_NAV, WATERING):
        assert len(t.state) == len(t.state_names) == len(set(t.state_names))
        assert set(t.default_user_axes) <= set(t.participant_axes) <= set(t.axis_names)
        assert t.default_projection in t.projections and len(t.projections) >= 2
        assert t.step_bounds[0] < t.trained_step < t.step_bounds[1]


def test_unknown_names_get_one_line() -> None:
    with pytest.raises(TaskInterfaceError, match="unknown task 'cooking'; expected one of goal-nav-2d"):
        task_named("cooking")
    with pytest.raises(TaskInterfaceError, match="unknown variant 'sideways'"):
        task_of("sideways")


def test_a_task_without_every_member_fails_when_it_is_defined_naming_what_is_missing() -> None:
    with pytest.raises(TaskInterfaceError) as info:

        class Partial(Task):
            name: ClassVar[str] = "partial"
            env_id: ClassVar[str] = "x"

    message = str(info.value)
    assert "\n" not in message and "does not satisfy the task interface" in message
    assert "variants" in message and "success_step" in message and "env_id" not in message.split("missing")[1]


def test_a_module_without_task_or_with_a_clash_is_refused() -> None:
    with pytest.raises(TaskInterfaceError, match="defines no TASK"):
        register_module("policies.layouts")
    with pytest.raises(TaskInterfaceError, match="already defined"):
        register(type(GOAL_NAV)(), "a copy")
    assert register(GOAL_NAV) is GOAL_NAV  # registering the same task again is a no-op


def test_a_broken_task_module_in_ioda_tasks_fails_at_import_with_one_line() -> None:
    env = {"IODA_TASKS": "tests.plugin.broken_task", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", "import policies.tasks"], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert proc.returncode != 0 and "missing env_id" in proc.stderr and "success_step" in proc.stderr


def test_goal_navigation_through_the_interface_is_the_old_arithmetic() -> None:
    rng = np.random.default_rng(0)
    pos, act = rng.uniform(-2, 2, (50, 2)), rng.uniform(-1.5, 1.5, (50, 2))
    np.testing.assert_array_equal(GOAL_NAV.move(pos, act), task.move(pos, act))
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    starts, goals = GOAL_NAV.autonomous_tasks(a, 30)
    np.testing.assert_array_equal(starts, task.sample_inside(b, 30))
    np.testing.assert_array_equal(goals, task.sample_inside(b, 30))
    ref, via = figure1_layouts(20, seed=3), GOAL_NAV.novel_layouts(20, seed=3)
    for name in ("starts", "subgoals", "goals"):
        np.testing.assert_array_equal(getattr(ref, name), getattr(via, name))
    assert GOAL_NAV.spec_at(SPEC.max_step) is SPEC and GOAL_NAV.spec_at(0.02).max_step == 0.02


@pytest.mark.parametrize(
    ("start", "goal", "subgoals", "practice", "expected"),
    [
        ([0.0, -0.8], [0.0, 0.7], [[-1.35, 0.4]], False, []),
        ([0.0], [0.0, 0.7], [], False, [("start",)]),
        ([2.5, 0.0], [0.0, 0.7], [], False, [("start", 0)]),
        ([0.0, 0.0], [1.5, 0.0], [], False, [("goal",)]),
        ([1.5, 0.0], [0.0, 0.7], [[1.4, 0.0]], True, [("start",), ("subgoals", 0)]),
    ],
)
def test_goal_navigation_layouts(start, goal, subgoals, practice, expected) -> None:  # type: ignore[no-untyped-def]
    assert [loc for loc, _ in GOAL_NAV.layout_problems(start, goal, subgoals, practice=practice)] == expected


@pytest.mark.parametrize(
    ("start", "goal", "subgoals", "practice", "expected"),
    [
        ([0.5, -0.3], [0.5, 0.3], [[0.38, 0.0], [0.38, 0.1, 0.3]], False, []),
        ([0.5, -0.3, 0.4], [0.5, 0.3], [], False, []),
        ([0.5, -0.3, 0.4], [0.5, 0.3], [], True, [("start", 2)]),
        ([0.9, -0.3], [0.5, 0.3], [], False, [("start", 0)]),
        ([0.5, -0.3, 2.0], [0.5, 0.3], [], False, [("start", 2)]),
        ([0.5, -0.3], [0.5, 0.3, 0.0], [], False, [("goal",)]),
        ([0.5, -0.3], [0.5, 0.3], [[0.6, 0.0]], False, [("subgoals", 0, 0)]),
        ([0.5, -0.3], [0.5, 0.3], [[0.4, 0.0, 3.0]], False, [("subgoals", 0, 2)]),
        ([0.5, -0.3], [0.5, 0.3], [[0.4]], False, [("subgoals", 0)]),
    ],
)
def test_watering_layouts(start, goal, subgoals, practice, expected) -> None:  # type: ignore[no-untyped-def]
    assert [loc for loc, _ in WATERING.layout_problems(start, goal, subgoals, practice=practice)] == expected


def test_which_axes_a_participant_may_own() -> None:
    assert GOAL_NAV.user_axis_problems(["x"]) == [] and GOAL_NAV.user_axis_problems(["y"]) == []
    assert [loc for loc, _ in GOAL_NAV.user_axis_problems(["x", "y"])] == [()]
    assert [loc for loc, _ in WATERING.user_axis_problems(["x", "tilt"])] == [(0,)]
    assert "unknown axis 'z'" in WATERING.user_axis_problems(["z"])[0][1]
    assert WATERING.partition().user_mask.tolist() == [False, False, True]


def test_the_state_a_layout_makes() -> None:
    np.testing.assert_array_equal(GOAL_NAV.state_of([0.1, 0.2], [0.3, 0.4]), [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(WATERING.state_of([0.5, 0.2], [0.4, 0.1]), [0.5, 0.2, 0.0, 0.4, 0.1])
    np.testing.assert_array_equal(WATERING.state_of([0.5, 0.2, 0.7], [0.4, 0.1]), [0.5, 0.2, 0.7, 0.4, 0.1])
