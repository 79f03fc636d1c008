"""Shared fixtures: a small synthetic actor and history, so unit tests need no shipped artefact."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from policies.actor import NumpyActor
from policies.history import History


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook, which reads the groups into the test ids
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """``scripts/test.sh`` runs the suite on two pytest-xdist workers, ``--dist loadgroup``: a file's tests stay on one
    worker (its module fixtures, a trained task or a served platform, are built once), and the browser tests share one
    group, so that two Chromiums never render in software side by side while their latency is measured (pytest-xdist
    3.9: 3.8 ignores the groups under pytest 9)."""
    for item in items:
        group = "browser" if item.path.parent.name == "e2e" else str(item.path)
        item.add_marker(pytest.mark.xdist_group(group))
    # The browser group first: it is the longest (two full study walks on real clocks, ~11 min), so one worker
    # starts on it at once while the other takes every other file; last, it would hold the run up alone.
    items.sort(key=lambda item: item.path.parent.name != "e2e")


def random_actor(state_dim: int = 4, hidden: int = 16, seed: int = 0) -> NumpyActor:
    rng = np.random.default_rng(seed)
    dims = [state_dim, hidden, hidden, 2]
    ws = tuple(rng.normal(0, 0.5, (a, b)) for a, b in pairwise(dims))
    bs = tuple(rng.normal(0, 0.1, b) for b in dims[1:])
    return NumpyActor(ws, bs)


@pytest.fixture
def actor() -> NumpyActor:
    return random_actor()


@pytest.fixture
def history() -> History:
    """500 states inside the workspace in 50 'episodes'."""
    rng = np.random.default_rng(1)
    states = rng.uniform(-0.9, 0.9, size=(500, 4))
    actions = rng.uniform(-1, 1, size=(500, 2))
    return History(states, actions, states + 0.01, np.repeat(np.arange(50), 10))
