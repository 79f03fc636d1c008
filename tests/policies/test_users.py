from __future__ import annotations

import numpy as np
import pytest

from policies.envs import GoalNav2DVec
from policies.layouts import figure1_layouts, reachable
from policies.partition import Partition
from policies.users import ScriptedUser, UserConfig, current_targets


def test_targets_go_through_subgoals_in_order_then_the_goal() -> None:
    pos = np.zeros((3, 2))
    goal = np.array([[0.0, 0.8]] * 3)
    subs = np.array([[[1.3, 0.0], [-1.3, 0.2]]] * 3)
    reached = np.array([[False, False], [True, False], [True, True]])
    np.testing.assert_allclose(current_targets(pos, goal, subs, reached), [[1.3, 0.0], [-1.3, 0.2], [0.0, 0.8]])


def test_x_user_with_a_y_oracle_completes_reachable_layouts() -> None:
    # The user drives x; a perfect "policy" drives y straight to the goal: every layout must succeed.
    layouts = figure1_layouts(200, seed=0)
    env = GoalNav2DVec("exit-penalty")
    env.reset(layouts.starts, layouts.goals, layouts.subgoals)
    user, part = ScriptedUser(), Partition()
    while not env.done.all():
        u = user.command(env.pos, env.goal, env.subgoals, env.reached)
        a = np.column_stack([np.zeros(env.n), np.clip((env.goal[:, 1] - env.pos[:, 1]) / 0.05, -1, 1)])
        env.step(part.combine(u, a))
    assert env.success.all()


def test_layouts_are_reachable_and_subgoals_outside_the_workspace() -> None:
    layouts = figure1_layouts(300, seed=1)
    assert np.all(np.abs(layouts.subgoals[:, 0, 0]) > 1.0)
    assert all(reachable(s, g[0], 0.15) for s, g in zip(layouts.starts, layouts.subgoals, strict=True))
    np.testing.assert_array_equal(figure1_layouts(20, seed=5).starts, figure1_layouts(20, seed=5).starts)


def test_tremor_is_seeded_and_lag_delays_the_command() -> None:
    pos, goal = np.zeros((1, 2)), np.array([[0.5, 0.5]])
    subs, reached = np.zeros((1, 0, 2)), np.zeros((1, 0), dtype=bool)
    a = ScriptedUser(UserConfig(tremor_std=0.3, seed=4)).command(pos, goal, subs, reached)
    b = ScriptedUser(UserConfig(tremor_std=0.3, seed=4)).command(pos, goal, subs, reached)
    np.testing.assert_array_equal(a, b)
    lagged = ScriptedUser(UserConfig(lag_steps=2))
    first = lagged.command(pos, goal, subs, reached)
    moved = np.array([[0.5, 0.5]])
    assert lagged.command(moved, goal, subs, reached) == pytest.approx(first)
    assert lagged.command(moved, goal, subs, reached) == pytest.approx(first)
    assert lagged.command(moved, goal, subs, reached) == pytest.approx(np.zeros((1, 2)))
