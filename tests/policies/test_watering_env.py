"""``ioda/PlantWatering-v0``: both env checkers, the water, the variants' training rules, and the vector env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from policies.envs import WATERING_ENV_ID
from policies.envs import watering as w
from policies.envs.plant_watering import PlantWateringEnv
from policies.envs.watering_vector import PlantWateringVec
from policies.tasks import task_named

SPEC = w.SPEC
WATERING = task_named("plant-watering")


@pytest.mark.parametrize("variant", w.VARIANTS)
def test_registered_env_passes_both_checkers(variant: str) -> None:
    env = gym.make(WATERING_ENV_ID, variant=variant)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    assert env.spec is not None and env.spec.max_episode_steps == SPEC.max_episode_steps
    assert WATERING.env_id == WATERING_ENV_ID


def test_unknown_variant_and_bad_options_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown variant 'sideways'"):
        PlantWateringEnv(variant="sideways")  # type: ignore[arg-type]
    env = PlantWateringEnv()
    with pytest.raises(ValueError, match="'start'"):
        env.reset(options={"start": [0.5, float("nan")]})
    with pytest.raises(ValueError, match="'subgoals'"):
        env.reset(options={"start": [0.5, 0.0], "goal": [0.5, 0.2], "subgoals": [[0.4]]})


def test_the_can_pours_past_the_pouring_angle_more_the_more_it_is_tilted() -> None:
    thetas = np.linspace(0, SPEC.max_tilt, 50)
    f = w.flow(thetas)
    assert (f[thetas <= SPEC.pour_angle] == 0).all() and (f[thetas > SPEC.pour_angle] > 0).all()
    assert (np.diff(f[thetas > SPEC.pour_angle]) > 0).all() and f[-1] == pytest.approx(SPEC.max_flow)


def test_water_over_a_pot_is_delivered_and_elsewhere_spilled() -> None:
    env = PlantWateringVec("spill-stop")
    start = np.array([[0.5, -0.2, SPEC.max_tilt], [0.5, 0.3, SPEC.max_tilt]])
    pot = w.spout(np.array([0.5, -0.2])) + np.array([0.0, 0.01])
    env.reset(start, np.array([[0.5, 0.3], [0.5, -0.3]]), np.array([[[*pot, 0.2]], [[*pot, 0.2]]]))
    env.step(np.zeros((2, 3)))  # both hold still at full tilt: one over the pot, one far from it
    assert env.delivered[0, 0] == pytest.approx(SPEC.max_flow) and env.spilled[0] == 0
    assert env.delivered[1, 0] == 0 and env.spilled[1] == pytest.approx(SPEC.max_flow)


def test_success_is_every_pot_its_volume_then_the_goal() -> None:
    env = PlantWateringVec("spill-stop", max_steps=None)
    pot = w.spout(np.array([0.5, 0.0]))
    env.reset(np.array([[0.5, 0.0, SPEC.max_tilt]]), np.array([[0.5, 0.0]]), np.array([[[*pot, 0.2]]]), novel=True)
    env.step(np.zeros((1, 3)))
    assert env.at_goal[0] and not env.success[0] and not env.reached[0, 0]  # at the goal, the pot still dry
    env.reset(np.array([[0.5, 0.0, SPEC.max_tilt]]), np.array([[0.5, 0.2]]), np.array([[[*pot, 0.2]]]), novel=True)
    for _ in range(4):
        env.step(np.zeros((1, 3)))
    assert env.reached[0, 0] and env.delivered[0, 0] == pytest.approx(4 * SPEC.max_flow)
    while not env.done[0]:
        env.step(np.array([[0.0, 1.0, -1.0]]))
    assert env.success[0]


def test_upright_only_never_tilts_in_training_but_does_in_a_novel_task() -> None:
    env = PlantWateringVec("upright-only")
    env.reset(np.array([[0.5, 0.0, 0.8]]), np.array([[0.5, 0.3]]))
    assert env.theta[0] == 0
    env.step(np.array([[0.0, 1.0, 1.0]]))
    assert env.theta[0] == 0
    env.reset(np.array([[0.5, 0.0]]), np.array([[0.5, 0.3]]), np.zeros((1, 0, 3)), novel=True)
    env.step(np.array([[0.0, 1.0, 1.0]]))
    assert env.theta[0] == pytest.approx(SPEC.max_tilt_step)


def test_spill_stop_penalises_translation_while_tilted_past_the_pouring_angle() -> None:
    for theta, penalised in ((0.0, False), (SPEC.pour_angle - 0.05, False), (SPEC.pour_angle + 0.05, True)):
        env = PlantWateringVec("spill-stop")
        env.reset(np.array([[0.5, 0.0, theta]] * 2), np.array([[0.5, 0.3]] * 2))
        r = env.step(np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])).reward
        moved_closer = SPEC.max_step
        assert (r[1] - r[0] < moved_closer - 0.5) == penalised, theta


def test_the_arm_moves_as_fast_in_every_direction_and_stays_on_the_table() -> None:
    pos = np.array([[0.5, 0.0]] * 3)
    step = w.move(pos, np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])) - pos
    np.testing.assert_allclose(np.linalg.norm(step, axis=1), SPEC.max_step)
    far = w.move(np.array([[0.648, 0.348]]), np.array([[1.0, 1.0, 0.0]]))
    np.testing.assert_allclose(far, [SPEC.high])


def test_vector_env_matches_the_single_env() -> None:
    rng = np.random.default_rng(3)
    n = 6
    starts = np.column_stack([w.sample_positions(rng, n), rng.uniform(0, SPEC.max_tilt, n)])
    goals, pots = w.sample_positions(rng, n), np.concatenate([w.spout(w.sample_positions(rng, n))[:, None]] * 2, 1)
    actions = rng.uniform(-1, 1, (40, n, 3))
    vec = PlantWateringVec("spill-stop")
    vec.reset(starts, goals, pots)
    singles = [PlantWateringEnv("spill-stop") for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(options={"start": starts[i], "goal": goals[i], "subgoals": pots[i]})
    done = np.zeros(n, dtype=bool)
    for t in range(40):
        res = vec.step(actions[t])
        for i, env in enumerate(singles):
            if done[i]:
                continue
            obs, r, term, _, info = env.step(actions[t, i].astype(np.float32))
            np.testing.assert_allclose(res.obs[i], obs, atol=1e-6)
            assert res.reward[i] == pytest.approx(r) and bool(res.terminated[i]) == term
            np.testing.assert_allclose(vec.delivered[i], info["water"])
            done[i] = term


def test_resume_and_the_analysis_pour_the_logged_water_again() -> None:
    """A trial's water, recomputed from its logged states, is what the env poured (resume and the measures)."""
    rng = np.random.default_rng(1)
    layouts = WATERING.novel_layouts(3, seed=2)
    env = WATERING.vector_env("spill-stop", max_steps=None)
    env.reset(layouts.starts, layouts.goals, layouts.subgoals, novel=True)
    logged = []
    for _ in range(60):
        env.step(np.column_stack([rng.uniform(-1, 1, (3, 2)), rng.uniform(-0.3, 1, 3)]))
        logged.append(env.state())
    states = np.stack(logged, axis=1)
    for i in range(3):
        again = WATERING.vector_env("spill-stop", max_steps=None)
        again.reset(layouts.starts[i : i + 1], layouts.goals[i : i + 1], layouts.subgoals[i : i + 1], novel=True)
        again.resume(states[i])
        np.testing.assert_allclose(again.delivered[0], env.delivered[i])
        assert again.spilled[0] == pytest.approx(env.spilled[i])
        own = WATERING.trial_measures(states[i], layouts.subgoals[i])
        assert own["water_per_pot_l"] == pytest.approx(env.delivered[i].mean())
        assert own["spilled_l"] == pytest.approx(env.spilled[i])


def test_envs_of_both_tasks_never_join() -> None:
    a, b = WATERING.vector_env("spill-stop"), task_named("goal-nav-2d").vector_env("exit-penalty")
    a.reset(np.array([[0.5, 0.0]]), np.array([[0.5, 0.2]]))
    b.reset(np.zeros((1, 2)), np.ones((1, 2)))
    with pytest.raises(ValueError, match="variant"):
        PlantWateringVec.join([a, b])  # type: ignore[list-item]
