"""The shipped policies, history and detectors on the paper's Figure 1 task."""

from __future__ import annotations

import numpy as np
import pytest

from policies.bundle import Bundle, load_bundle
from policies.envs import SPEC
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
