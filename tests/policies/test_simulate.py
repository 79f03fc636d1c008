"""The simulation's measures: both expectation errors, how each is averaged, and what failures were doing."""

from __future__ import annotations

import numpy as np
import pytest

from policies.actor import NumpyActor
from policies.bundle import DEFAULT_PROJECTION_NAME, PROJECTIONS, independent_of, load_bundle
from policies.controllers import make_controller
from policies.history import History
from policies.layouts import Layouts, figure1_layouts
from policies.ood import KNNDetector
from policies.partition import Partition
from policies.projection import Projector
from policies.simulate import Expectation, SimResult, simulate
from policies.users import ScriptedUser


def goal_seeker() -> NumpyActor:
    """a = tanh(10 (goal - position)) as a ReLU MLP: relu(z) - relu(-z) = z."""
    z = np.array([[-10.0, 0.0], [0.0, -10.0], [10.0, 0.0], [0.0, 10.0]])
    first = np.hstack([z, -z])
    return NumpyActor((first, np.eye(4), np.vstack([np.eye(2), -np.eye(2)])), (np.zeros(4), np.zeros(4), np.zeros(2)))


def _run(layouts: Layouts, history: History) -> SimResult:
    same = Expectation(history, Projector(history.states, PROJECTIONS["goal-relative"]))
    other = Expectation(history, Projector(history.states, PROJECTIONS["raw-l1"]))
    controller = make_controller("naive", goal_seeker(), KNNDetector(same.projector, threshold=0.5), same.projector)
    return simulate(controller, "exit-penalty", layouts, ScriptedUser(), Partition(), same, independent=other)


def test_independent_error_is_averaged_per_episode_and_todays_over_steps(history: History) -> None:
    layouts = figure1_layouts(6, seed=4)
    batched = _run(layouts, history).summary()
    singles = [
        _run(Layouts(layouts.starts[i : i + 1], layouts.subgoals[i : i + 1], layouts.goals[i : i + 1]), history)
        for i in range(len(layouts))
    ]
    steps = np.concatenate([s.step_errors for s in singles])
    assert batched["expectation_error"] == pytest.approx(steps.mean())
    per_episode = [float(s.episode_errors_independent[0]) for s in singles]  # type: ignore[index]
    assert batched["expectation_error_independent"] == pytest.approx(np.mean(per_episode))
    lengths = [len(s.step_errors) for s in singles]
    assert len(set(lengths)) > 1  # episodes of different lengths: the two averages really differ in kind


def test_always_project_is_perfect_only_by_its_own_w() -> None:
    bundle = load_bundle("exit-penalty")
    layouts = figure1_layouts(40, seed=2)
    other_d = PROJECTIONS[independent_of(DEFAULT_PROJECTION_NAME)]
    other = Expectation(bundle.history, Projector(bundle.history.states, other_d))
    result = simulate(
        bundle.controller("always-project"),
        bundle.variant,
        layouts,
        ScriptedUser(),
        Partition(),
        Expectation(bundle.history, bundle.projector),
        independent=other,
    ).summary()
    assert result["expectation_error"] < 1e-9  # circular: W is the projection it acts on
    assert result["expectation_error_independent"] > 1e-3


def test_failures_say_what_the_failed_episodes_were_doing() -> None:
    bundle = load_bundle("return-first")
    layouts = figure1_layouts(60, seed=3)
    result = simulate(
        bundle.controller("naive"),
        bundle.variant,
        layouts,
        ScriptedUser(),
        Partition(),
        Expectation(bundle.history, bundle.projector),
    ).summary()
    failures = result["failures"]
    assert isinstance(failures, dict)
    assert failures["failed"] == round((1 - result["success_rate"]) * 60) >= 50
    # The naive return-first policy holds still outside the workspace: stuck below the subgoal, never imagining.
    assert failures["not_imagined"] == failures["failed"] and failures["frozen"] == 0
    assert failures["stuck"] >= 0.9 * failures["failed"] and failures["subgoal_missed"] >= 0.9 * failures["failed"]
