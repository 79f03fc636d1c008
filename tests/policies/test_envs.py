from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from policies.envs import ENV_ID, REGISTERED_IDS, SPEC, VARIANTS, GoalNav2DEnv, GoalNav2DVec


@pytest.mark.parametrize("env_id", REGISTERED_IDS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_registered_envs_pass_both_checkers(env_id: str, variant: str) -> None:
    env = gym.make(env_id, variant=variant)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    assert env.spec is not None and env.spec.max_episode_steps == SPEC.max_episode_steps


def test_unknown_variant_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown variant 'sideways'"):
        GoalNav2DEnv(variant="sideways")  # type: ignore[arg-type]


@pytest.mark.parametrize("variant", VARIANTS)
def test_seeded_resets_are_reproducible(variant: str) -> None:
    a, b = gym.make(ENV_ID, variant=variant), gym.make(ENV_ID, variant=variant)
    for seed in range(5):
        np.testing.assert_array_equal(a.reset(seed=seed)[0], b.reset(seed=seed)[0])
    assert not np.array_equal(a.reset(seed=1)[0], a.reset(seed=2)[0])


def test_goal_is_sampled_inside_the_workspace() -> None:
    env = gym.make(ENV_ID)
    goals = np.array([env.reset(seed=s)[0][2:] for s in range(200)])
    assert np.all(goals >= SPEC.low) and np.all(goals <= SPEC.high)


def test_reward_is_negative_distance_and_goal_ends_the_episode() -> None:
    env = GoalNav2DEnv("exit-penalty")
    env.reset(seed=0, options={"start": [0.0, 0.0], "goal": [0.3, 0.0]})
    _, r, terminated, _, _ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert r == pytest.approx(-(0.3 - SPEC.max_step))
    assert not terminated
    for _ in range(10):
        _, _, terminated, _, _ = env.step(np.array([1.0, 0.0], dtype=np.float32))
        if terminated:
            break
    assert terminated


def test_exit_penalty_ends_training_episodes_but_not_novel_tasks() -> None:
    env = GoalNav2DEnv("exit-penalty")
    env.reset(seed=0, options={"start": [0.98, 0.0], "goal": [0.0, 0.0]})
    _, r, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert terminated and not info["inside"] and r < -SPEC.exit_penalty + 0
    env.reset(seed=0, options={"start": [0.98, 0.0], "goal": [0.0, 0.0], "subgoals": [[1.3, 0.0]]})
    _, _, terminated, _, _ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert not terminated


def test_return_first_penalises_y_motion_outside() -> None:
    env = GoalNav2DEnv("return-first")
    env.reset(seed=0, options={"start": [1.5, 0.0], "goal": [0.0, 0.0]})
    _, r_still, *_ = env.step(np.array([0.0, 0.0], dtype=np.float32))
    env.reset(seed=0, options={"start": [1.5, 0.0], "goal": [0.0, 0.0]})
    _, r_move, *_ = env.step(np.array([0.0, 1.0], dtype=np.float32))
    assert r_move < r_still - SPEC.y_move_penalty * 0.9


def test_subgoals_are_tracked_and_success_needs_all_of_them() -> None:
    env = GoalNav2DEnv("exit-penalty")
    env.reset(seed=0, options={"start": [0.9, 0.0], "goal": [0.5, 0.0], "subgoals": [[1.2, 0.0]]})
    info: dict = {}
    for _ in range(6):
        *_, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert info["subgoals_reached"].tolist() == [True]
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
    assert info["success"]


def test_reset_options_are_validated() -> None:
    env = GoalNav2DEnv()
    with pytest.raises(ValueError, match="'start'"):
        env.reset(options={"start": [0.0, float("nan")]})


@pytest.mark.parametrize("variant", VARIANTS)
def test_vector_env_matches_the_single_env(variant: str) -> None:
    rng = np.random.default_rng(3)
    n = 8
    starts, goals = rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(-0.9, 0.9, (n, 2))
    subgoals = rng.uniform(-1.5, 1.5, (n, 1, 2))
    actions = rng.uniform(-1, 1, (30, n, 2))
    vec = GoalNav2DVec(variant)
    vec.reset(starts, goals, subgoals)
    singles = [GoalNav2DEnv(variant) for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(options={"start": starts[i], "goal": goals[i], "subgoals": subgoals[i]})
    done = np.zeros(n, dtype=bool)
    for t in range(30):
        res = vec.step(actions[t])
        for i, env in enumerate(singles):
            if done[i]:
                continue
            obs, r, term, _, info = env.step(actions[t, i].astype(np.float32))
            np.testing.assert_allclose(res.obs[i], obs, atol=1e-6)
            assert res.reward[i] == pytest.approx(r)
            assert bool(res.terminated[i]) == term
            assert vec.reached[i].tolist() == info["subgoals_reached"].tolist()
            done[i] = term
