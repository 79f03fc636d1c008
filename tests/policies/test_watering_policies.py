"""The shipped plant-watering policies: what the manifest records, and the behaviour each variant was trained for."""

from __future__ import annotations

import numpy as np
import pytest

from policies.artefacts import ARTEFACTS_DIR, Manifest
from policies.bundle import Bundle, load_bundle
from policies.envs import watering as w
from policies.history import History
from policies.tasks import task_named

WATERING = task_named("plant-watering")


@pytest.mark.parametrize("variant", WATERING.variants)
def test_the_manifest_records_what_the_issue_asks(variant: str) -> None:
    manifest = Manifest(ARTEFACTS_DIR)
    policy = manifest.entry(variant, "policy")
    assert policy["task"] == "plant-watering" and policy["algorithm"] == "SAC"
    assert policy["autonomous_success_rate"] >= 0.99 and policy["heldout_episodes"] == 1000
    assert policy["train_seconds"] <= 600
    for kind in ("policy", "history", "detector"):
        manifest.verified(variant, kind)
    history = History.load(manifest.verified(variant, "history"))
    assert history.n_episodes == 1000 and history.state_dim == 5
    assert manifest.entry(variant, "history")["failed_episodes"] == int((~history.reached_goal(WATERING)).sum())
    assert set(manifest.entry(variant, "detector")["knn_thresholds"]) == set(WATERING.projections)


@pytest.fixture(scope="module")
def bundles() -> dict[str, Bundle]:
    return {v: load_bundle(v) for v in WATERING.variants}


def test_d_holds_only_upright_carries_and_every_tilt_past_pouring_is_ood(bundles: dict[str, Bundle]) -> None:
    for bundle in bundles.values():
        assert (bundle.history.states[:, 2] <= w.SPEC.pour_angle).all()
        queries = WATERING.ood_queries(np.random.default_rng(0), 200)
        assert (bundle.svdd.score(queries) > bundle.svdd.threshold).mean() > 0.95


def test_spill_stop_stops_and_rights_a_tilted_can_while_ioda_carries_it_on(bundles: dict[str, Bundle]) -> None:
    bundle = bundles["spill-stop"]
    states = WATERING.ood_queries(np.random.default_rng(1), 100)
    states = states[np.linalg.norm(states[:, :2] - states[:, 3:], axis=1) > 0.15]  # far from the goal
    naive = bundle.controller("naive").decide(states).action
    assert np.median(np.linalg.norm(w.velocity(naive), axis=1)) < 0.2  # stops translating
    assert np.median(naive[:, 2]) < -0.5  # and rights the can
    ioda = bundle.controller("ioda").decide(states)
    assert ioda.imagined.all() and np.median(np.linalg.norm(w.velocity(ioda.action), axis=1)) > 0.8
