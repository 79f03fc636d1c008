from __future__ import annotations

import numpy as np
import pytest

from policies.actor import NumpyActor
from policies.controllers import CONDITIONS, make_controller
from policies.history import History
from policies.ood import KNNDetector
from policies.partition import Partition
from policies.projection import Projector
from tests.conftest import random_actor


def _setup(history: History) -> tuple[Projector, KNNDetector]:
    projector = Projector(history.states, episode=history.episode)
    train, held = history.split(0.2, seed=0)
    detector = KNNDetector(Projector(train.states)).fit_threshold(held.states, 0.99)
    return projector, detector


@pytest.mark.parametrize("shared_index", [True, False])
def test_ioda_leaves_familiar_states_alone_and_imagines_members_of_d(
    actor: NumpyActor, history: History, shared_index: bool
) -> None:
    projector, detector = _setup(history)
    if shared_index:  # the detector reads the projector's own tree: one query answers both
        detector = KNNDetector(projector, threshold=detector.threshold)
    ioda = make_controller("ioda", actor, detector, projector)
    familiar = history.states[:20] + 1e-4
    d = ioda.decide(familiar)
    assert not d.imagined.any()
    np.testing.assert_array_equal(d.acted_on, familiar)
    np.testing.assert_allclose(d.action, actor(familiar))

    ood = np.array([[1.6, 0.0, 0.2, 0.3], [-1.7, 0.5, -0.2, 0.1]])
    d = ioda.decide(ood)
    assert d.ood.all() and d.imagined.all()
    for s in d.acted_on:
        assert (history.states == s).all(axis=1).any()
    np.testing.assert_allclose(d.action, actor(d.acted_on))
    assert d.imagined_state(0) is not None


def test_naive_never_imagines_but_still_reports_the_ood_flag(actor: NumpyActor, history: History) -> None:
    projector, detector = _setup(history)
    d = make_controller("naive", actor, detector, projector).decide(np.array([[1.6, 0.0, 0.2, 0.3]]))
    assert d.ood.all() and not d.imagined.any() and d.imagined_state(0) is None


def test_always_project_imagines_every_state(actor: NumpyActor, history: History) -> None:
    projector, detector = _setup(history)
    states = np.vstack([history.states[:3] + 1e-3, [[1.6, 0.0, 0.2, 0.3]]])
    d = make_controller("always-project", actor, detector, projector).decide(states)
    assert d.imagined.all()
    assert d.ood.tolist() == [False, False, False, True]


def test_every_condition_has_a_controller(actor: NumpyActor, history: History) -> None:
    projector, detector = _setup(history)
    for condition in CONDITIONS:
        assert make_controller(condition, actor, detector, projector).condition == condition
    with pytest.raises(ValueError, match="unknown condition 'telepathy'"):
        make_controller("telepathy", actor, detector, projector)


def test_dimension_mismatch_is_named(history: History) -> None:
    projector, detector = _setup(history)
    with pytest.raises(ValueError, match="does not match the policy's 3"):
        make_controller("ioda", random_actor(state_dim=3), detector, projector)


@pytest.mark.parametrize(("axes", "expected"), [(("x",), [0.5, -0.9]), (("y",), [0.3, 0.7])])
def test_partitioned_combination_is_disjoint(axes: tuple[str, ...], expected: list[float]) -> None:
    user, policy = np.array([0.5, 0.7]), np.array([0.3, -0.9])
    np.testing.assert_allclose(Partition(axes).combine(user, policy), expected)
    batch = Partition(axes).combine(np.tile(user, (4, 1)), np.tile(policy, (4, 1)))
    np.testing.assert_allclose(batch, np.tile(expected, (4, 1)))


@pytest.mark.parametrize("axes", [(), ("x", "y"), ("z",)])
def test_partition_must_be_a_proper_subset(axes: tuple[str, ...]) -> None:
    with pytest.raises(ValueError, match="proper subset"):
        Partition(axes)
