"""The shipped policies, history and detectors on the paper's Figure 1 task."""

from __future__ import annotations

import numpy as np
import pytest

from policies.artefacts import ARTEFACTS_DIR, Manifest
from policies.bundle import Bundle, load_bundle
from policies.envs import SPEC
from policies.evaluate import Run, Seeds, run_seed
from policies.history import History
from policies.layouts import figure1_layouts
from policies.ood import is_ood
from policies.partition import Partition
from policies.simulate import Expectation, simulate
from policies.training import autonomous_success
from policies.users import ScriptedUser, UserConfig


@pytest.fixture(scope="module")
def exit_penalty() -> Bundle:
    return load_bundle("exit-penalty")


def _run(bundle: Bundle, condition: str, n: int = 200, seed: int = 11, **user: float) -> dict[str, float]:
    return simulate(
        bundle.controller(condition),
        bundle.variant,
        figure1_layouts(n, seed=seed),
        ScriptedUser(UserConfig(seed=seed, **user)),  # type: ignore[arg-type]
        Partition(),
        Expectation(bundle.history, bundle.projector),
    ).summary()


def test_ioda_lets_the_scripted_user_do_the_figure1_task(exit_penalty: Bundle) -> None:
    assert _run(exit_penalty, "ioda")["success_rate"] >= 0.95


def test_ioda_meets_expectations_better_than_the_naive_policy(exit_penalty: Bundle) -> None:
    ioda, naive, always = (_run(exit_penalty, c) for c in ("ioda", "naive", "always-project"))
    assert ioda["expectation_error"] < 0.85 * naive["expectation_error"]
    assert ioda["success_rate"] >= naive["success_rate"]
    assert always["expectation_error"] < 1e-6  # it always does exactly what it did in D: W's own model


def test_return_first_policy_cannot_follow_the_user_outside_but_ioda_can() -> None:
    bundle = load_bundle("return-first")
    assert _run(bundle, "naive")["success_rate"] <= 0.1
    assert _run(bundle, "ioda")["success_rate"] >= 0.9


def test_ioda_survives_a_noisy_and_delayed_user(exit_penalty: Bundle) -> None:
    assert _run(exit_penalty, "ioda", tremor_std=0.2, lag_steps=3)["success_rate"] >= 0.8


@pytest.mark.parametrize("variant", ["exit-penalty", "return-first"])
def test_detector_flags_states_beside_the_workspace_and_not_inside(variant: str) -> None:
    bundle = load_bundle(variant)
    rng = np.random.default_rng(0)
    goals = rng.uniform(-0.8, 0.8, (500, 2))
    outside = np.column_stack([rng.choice([-1, 1], 500) * rng.uniform(1.25, 1.6, 500), rng.uniform(-0.8, 0.8, 500)])
    assert is_ood(bundle.svdd, np.hstack([outside, goals])).mean() >= 0.95
    assert is_ood(bundle.svdd, bundle.history.states).mean() <= 0.03


@pytest.mark.parametrize("variant", ["exit-penalty", "return-first"])
def test_shipped_policy_reaches_the_goal_autonomously(variant: str) -> None:
    # A different held-out seed from the manifest's measurement.
    assert autonomous_success(load_bundle(variant).actor, variant, n=500, seed=123) >= 0.98


def test_history_stays_inside_the_workspace() -> None:
    states = load_bundle("exit-penalty").history.states
    assert np.all(np.abs(states[:, :2]) <= SPEC.high[0] + 1e-6)


@pytest.mark.parametrize("variant", ["exit-penalty", "return-first"])
def test_every_variant_ships_five_seeds_trained_alike_each_with_its_own_d_and_detector(variant: str) -> None:
    manifest = Manifest(ARTEFACTS_DIR)
    seeds = manifest.seeds(variant)
    assert len(seeds) >= 5 and seeds[0] == 0
    assert manifest.file(variant, "policy", 0) == ARTEFACTS_DIR / variant / "policy.zip"  # the study's, unmoved
    hyper = {seed: manifest.entry(variant, "policy", seed)["hyperparameters"] for seed in seeds}
    for seed in seeds:
        policy, history, detector = (manifest.entry(variant, kind, seed) for kind in ("policy", "history", "detector"))
        assert hyper[seed]["seed"] == policy["seed"] == seed
        assert {k: v for k, v in hyper[seed].items() if k not in ("seed", "extra")} == {
            k: v for k, v in hyper[0].items() if k not in ("seed", "extra")
        }
        assert history["policy_sha256"] == policy["sha256"] and detector["history_sha256"] == history["sha256"]
        assert history["episodes"] == 1000 and history["seed"] == 1  # the same rollout tasks for every seed
        assert set(detector["knn_thresholds"]) == {"raw-l1", "goal-relative"}
        for kind in ("policy", "history", "detector"):
            manifest.verified(variant, kind, seed)


def test_d_keeps_the_failed_rollouts_of_every_seed() -> None:
    manifest = Manifest(ARTEFACTS_DIR)
    for variant in ("exit-penalty", "return-first"):
        for seed in manifest.seeds(variant):
            history = History.load(manifest.verified(variant, "history", seed))
            failed = int((~history.reached_goal()).sum())
            assert history.n_episodes == 1000 and manifest.entry(variant, "history", seed)["failed_episodes"] == failed


@pytest.fixture(scope="module")
def seeds() -> Seeds:
    return Seeds()


def _rates(seeds: Seeds, variant: str, condition: str, beyond: tuple[float, float]) -> list[float]:
    """Success on every shipped seed, on layouts (seed 11) the README's numbers were not measured on."""
    layouts = figure1_layouts(200, seed=11, beyond=beyond)
    return [
        float(run_seed(seeds, Run(variant, condition), s, layouts, UserConfig(seed=11)).success.mean())
        for s in seeds.shipped(variant)
    ]


def test_ioda_is_never_worse_than_naive_on_any_seed_and_return_first_needs_it(seeds: Seeds) -> None:
    ioda, naive = (_rates(seeds, "exit-penalty", c, (0.2, 0.4)) for c in ("ioda", "naive"))
    assert all(i >= n - 0.02 for i, n in zip(ioda, naive, strict=True)), (ioda, naive)
    ioda, naive = (_rates(seeds, "return-first", c, (0.2, 0.4)) for c in ("ioda", "naive"))
    assert min(ioda) >= 0.9 and max(naive) <= 0.4, (ioda, naive)


def test_ioda_follow_gets_past_the_stuck_state_on_every_seed(seeds: Seeds) -> None:
    far = (0.8, 0.95)
    follow, ioda = (_rates(seeds, "exit-penalty", c, far) for c in ("ioda-follow", "ioda"))
    assert min(follow) >= 0.95 and min(ioda) < 0.8, (follow, ioda)  # some seed gets stuck under Algorithm 1
    assert all(f >= i for f, i in zip(follow, ioda, strict=True))
    assert min(_rates(seeds, "return-first", "ioda-follow", far)) >= 0.95


def test_ioda_stuck_failures_chatter_on_few_states_where_the_users_axis_dominates(seeds: Seeds) -> None:
    layouts = figure1_layouts(200, seed=11, beyond=(0.8, 0.95))
    failures = run_seed(seeds, Run("exit-penalty", "ioda"), 2, layouts, UserConfig(seed=11)).summary()["failures"]
    assert isinstance(failures, dict) and failures["failed"] >= 50
    assert failures["frozen"] >= 0.9 * failures["failed"] and failures["subgoal_missed"] >= 0.9 * failures["failed"]
    assert failures["user_axis_dominates"] >= 0.8 * failures["tail_imagined_steps"]
