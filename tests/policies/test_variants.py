"""The IODA variants beyond the paper (ioda-mean, ioda-follow), against brute force and the paper's ioda."""

from __future__ import annotations

import numpy as np
import pytest

from policies.actor import NumpyActor
from policies.controllers import CONDITIONS, MEAN_K, IODAMeanController, decide_each, make_controller
from policies.history import History
from policies.ood import KNNDetector
from policies.projection import Projector, minkowski

OOD = np.array([[1.6, 0.0, 0.2, 0.3], [-1.7, 0.5, -0.2, 0.1], [0.0, 1.8, 0.4, -0.4]])


def _parts(history: History) -> tuple[Projector, KNNDetector]:
    projector = Projector(history.states, episode=history.episode)
    train, held = history.split(0.2, seed=0)
    return projector, KNNDetector(Projector(train.states)).fit_threshold(held.states, 0.99)


def test_ioda_mean_acts_on_the_mean_of_the_k_nearest_states(actor: NumpyActor, history: History) -> None:
    projector, detector = _parts(history)
    d = make_controller("ioda-mean", actor, detector, projector).decide(OOD)
    assert d.imagined.all()
    for row, s in enumerate(OOD):
        dist = minkowski(projector.embed(history.states), projector.embed(s), "l1")
        nearest = np.argsort(dist)[:MEAN_K]  # brute force, not the tree
        np.testing.assert_allclose(d.action[row], actor(history.states[nearest]).mean(axis=0))
        np.testing.assert_array_equal(d.acted_on[row], history.states[nearest[0]])


def test_ioda_mean_with_one_neighbour_is_the_papers_ioda(actor: NumpyActor, history: History) -> None:
    projector, detector = _parts(history)
    states = np.vstack([OOD, history.states[:5] + 1e-4])
    paper = make_controller("ioda", actor, detector, projector).decide(states)
    one = IODAMeanController(actor, detector, projector, k=1).decide(states)
    np.testing.assert_allclose(one.action, paper.action)
    np.testing.assert_array_equal(one.imagined, paper.imagined)
    with pytest.raises(ValueError, match="k >= 1"):
        IODAMeanController(actor, detector, projector, k=0)


def test_ioda_follow_walks_along_the_imagined_rollout(actor: NumpyActor, history: History) -> None:
    projector, detector = _parts(history)
    follow = make_controller("ioda-follow", actor, detector, projector)
    held = OOD[:1]  # the user holds x far out: Algorithm 1 would imagine the same state every tick
    first = int(projector.nearest(held)[1][0])
    rollout = np.flatnonzero(history.episode == history.episode[first])
    expected = [*range(first, rollout[-1] + 1), first]  # to the rollout's end, then projected afresh
    for index in expected:
        d = follow.decide(held)
        np.testing.assert_array_equal(d.acted_on[0], history.states[index])
        np.testing.assert_allclose(d.action, actor(history.states[index][None]))
    paper = make_controller("ioda", actor, detector, projector)
    assert all(np.array_equal(paper.decide(held).acted_on[0], history.states[first]) for _ in range(3))


def test_ioda_follow_lets_go_in_distribution_and_starts_again(actor: NumpyActor, history: History) -> None:
    projector, detector = _parts(history)
    follow = make_controller("ioda-follow", actor, detector, projector)
    familiar = history.states[3:4] + 1e-4
    first = follow.decide(OOD[:1]).acted_on[0].copy()
    follow.decide(OOD[:1])
    d = follow.decide(familiar)
    assert not d.imagined.any()
    np.testing.assert_array_equal(d.acted_on, familiar)
    np.testing.assert_array_equal(follow.decide(OOD[:1]).acted_on[0], first)  # anchored afresh
    follow.decide(OOD)  # another batch size starts again too
    np.testing.assert_array_equal(follow.decide(OOD[:1]).acted_on[0], first)


def test_ioda_follow_needs_the_rollouts_of_d(actor: NumpyActor, history: History) -> None:
    _, detector = _parts(history)
    with pytest.raises(ValueError, match="rollout of each state"):
        make_controller("ioda-follow", actor, detector, Projector(history.states))


def test_decide_each_gives_every_condition_its_own_decision(actor: NumpyActor, history: History) -> None:
    projector, detector = _parts(history)
    states = np.vstack([OOD, history.states[:2] + 1e-4])
    conditions = [CONDITIONS[i % len(CONDITIONS)] for i in range(len(states))]
    batched = decide_each([make_controller(c, actor, detector, projector) for c in conditions], states)
    for row, condition in enumerate(conditions):
        alone = make_controller(condition, actor, detector, projector).decide(states[row : row + 1])
        np.testing.assert_allclose(batched[row].action, alone.action)
        np.testing.assert_array_equal(batched[row].acted_on, alone.acted_on)
