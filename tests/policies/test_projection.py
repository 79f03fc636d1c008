from __future__ import annotations

import numpy as np
import pytest

from policies.bundle import GOAL_RELATIVE
from policies.projection import METRICS, ProjectionConfig, Projector, brute_force_nearest, minkowski


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.parametrize("standardise", [True, False])
@pytest.mark.parametrize("weights", [None, (1.0, 1.0, 4.0, 4.0), (0.5, 2.0, 1.0, 3.0)])
@pytest.mark.parametrize("transform", [None, GOAL_RELATIVE])
def test_kd_tree_projection_equals_brute_force(
    metric: str, standardise: bool, weights: tuple | None, transform: tuple | None
) -> None:
    rng = np.random.default_rng(0)
    states = rng.normal(size=(3000, 4)) * np.array([1.0, 3.0, 0.2, 1.0])
    queries = rng.normal(size=(200, 4)) * 2.0
    config = ProjectionConfig(metric=metric, weights=weights, standardise=standardise, transform=transform)  # type: ignore[arg-type]
    proj = Projector(states, config)
    dist, idx = proj.nearest(queries)
    embedded = proj.embed(states)
    for q, d, i in zip(queries, dist, idx, strict=True):
        j = brute_force_nearest(embedded, proj.embed(q), metric)  # type: ignore[arg-type]
        # Equal distances, not indices: ties may resolve to different members of D.
        assert d == pytest.approx(minkowski(embedded[j], proj.embed(q), metric))  # type: ignore[arg-type]
        assert minkowski(embedded[i], proj.embed(q), metric) == pytest.approx(d)  # type: ignore[arg-type]


def test_projection_returns_members_of_d() -> None:
    rng = np.random.default_rng(1)
    states = rng.uniform(size=(100, 4))
    imagined = Projector(states).project(rng.uniform(-3, 3, size=(20, 4)))
    assert all(any(np.array_equal(s, d) for d in states) for s in imagined)


def test_standardising_stops_units_deciding_the_neighbour() -> None:
    # Dimension 1 is in millimetres: unscaled L1 would pick the neighbour by it alone.
    states = np.array([[0.0, 0.0], [1.0, 900.0]])
    query = np.array([0.9, 400.0])
    assert Projector(states, ProjectionConfig(standardise=False)).nearest(query)[1] == 0
    assert Projector(states, ProjectionConfig(standardise=True)).nearest(query)[1] == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"metric": "cosine"}, "unknown metric"),
        ({"weights": (1.0, 2.0)}, "2 entries for states of dimension 4"),
        ({"transform": ((1.0, 0, 0, 0),) * 4}, "invertible 4x4"),
    ],
)
def test_bad_configs_are_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Projector(np.zeros((5, 4)), ProjectionConfig(**kwargs))


@pytest.mark.parametrize("k", [1, 5, 40])
def test_k_nearest_states_are_the_brute_force_k_nearest(k: int) -> None:
    rng = np.random.default_rng(2)
    states, queries = rng.normal(size=(400, 4)), rng.normal(size=(30, 4)) * 2
    proj = Projector(states, ProjectionConfig(transform=GOAL_RELATIVE))
    near = proj.nearest_k(queries, k)
    assert near.shape == (30, k)
    for q, idx in zip(queries, near, strict=True):
        dist = minkowski(proj.embed(states), proj.embed(q), "l1")
        np.testing.assert_allclose(dist[idx], np.sort(dist)[:k])
    assert proj.nearest_k(queries[0], 1000).shape == (1, 400)  # never more than D holds


def test_successor_stays_within_a_rollout() -> None:
    episode = np.array([0, 0, 0, 1, 1, 2])
    proj = Projector(np.arange(24.0).reshape(6, 4), episode=episode)
    assert proj.successor(np.array([0, 1, 2, 3, 4, 5, -1])).tolist() == [1, 2, -1, 4, -1, -1, -1]
    with pytest.raises(ValueError, match="without the rollout"):
        Projector(np.zeros((3, 4))).successor(np.array([0]))
    with pytest.raises(ValueError, match="2 episode ids for 3 states"):
        Projector(np.zeros((3, 4)), episode=np.array([0, 0]))
