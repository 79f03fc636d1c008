from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from policies.history import History
from policies.ood import DeepSVDD, KNNDetector, SVDDConfig, calibrate, fit_deep_svdd, is_ood
from policies.projection import Projector


@pytest.mark.parametrize("quantile", [0.9, 0.95, 0.99])
def test_threshold_is_the_stated_quantile_of_heldout_scores(quantile: float) -> None:
    rng = np.random.default_rng(0)
    train, held = rng.normal(size=(4000, 4)), rng.normal(size=(2000, 4))
    det = KNNDetector(Projector(train)).fit_threshold(held, quantile)
    assert det.threshold == pytest.approx(np.quantile(det.score(held), quantile))
    assert np.mean(is_ood(det, held)) == pytest.approx(1 - quantile, abs=1.5 / len(held) + 1e-9)
    # A fresh in-distribution sample flags at about the same rate; far states always flag.
    assert np.mean(is_ood(det, rng.normal(size=(4000, 4)))) == pytest.approx(1 - quantile, abs=0.03)
    assert is_ood(det, np.full((10, 4), 6.0)).all()


def test_scores_exactly_at_the_threshold_are_in_distribution() -> None:
    det = KNNDetector(
        Projector(
            np.zeros((1, 2)),
        ),
        threshold=1.0,
    )
    assert not is_ood(det, np.array([[1.0, 0.0]]))[0]
    assert is_ood(det, np.array([[1.01, 0.0]]))[0]


@pytest.mark.parametrize("quantile", [0.0, 1.0, 1.5])
def test_quantile_outside_the_open_unit_interval_is_refused(quantile: float) -> None:
    with pytest.raises(ValueError, match="quantile"):
        calibrate(np.arange(10.0), quantile)


def test_deep_svdd_is_bias_free_with_a_fixed_nonzero_centre_and_flags_far_states(
    history: History, tmp_path: Path
) -> None:
    config = SVDDConfig(epochs=30, seed=0)
    train, held = history.split(0.2, seed=0)
    det = fit_deep_svdd(train.states, config).fit_threshold(held.states, 0.95)
    assert [w.shape for w in det.weights] == [(4, 128), (128, 2)]  # weights only: no bias vectors
    assert np.all(np.abs(det.center) >= config.eps - 1e-12)
    far = np.array([[1.8, 0.0, 0.0, 0.0], [0.0, -1.8, 0.0, 0.0], [1.8, 1.8, 0.5, 0.5]])
    assert is_ood(det, far).all()
    det.save(tmp_path / "svdd.npz")
    again = DeepSVDD.load(tmp_path / "svdd.npz")
    np.testing.assert_allclose(again.score(history.states), det.score(history.states))
    assert again.threshold == det.threshold and again.quantile == 0.95


def test_a_component_d_never_varies_is_checked_directly(tmp_path: Path) -> None:
    # An upright-only D: the tilt (column 2) is always 0, so the network's weights on it decay to zero and
    # would score a tilted can as familiar.
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(0.4, 0.65, 2000), rng.uniform(-0.35, 0.35, 2000), np.zeros(2000)])
    det = fit_deep_svdd(states[:1600], SVDDConfig(seed=0)).fit_threshold(states[1600:], 0.99)
    assert det.fixed is not None and det.fixed.tolist() == [False, False, True]
    assert np.abs(det.weights[0][2]).max() < 1e-4  # decayed: no gradient ever reached them
    tilted = states[1600:1700].copy()
    tilted[:, 2] = rng.uniform(0.05, 1.0, 100)
    assert is_ood(det, tilted).all()
    # Decayed all the way (as on the shipped upright-only D, 2e-37), the network alone misses every one:
    zeroed = [det.weights[0].copy(), *det.weights[1:]]
    zeroed[0][2] = 0.0
    assert is_ood(dataclasses.replace(det, weights=zeroed, fixed=None), tilted).mean() < 0.05
    assert is_ood(dataclasses.replace(det, weights=zeroed), tilted).all()
    assert not is_ood(det, states[1600:]).mean() > 0.011  # D's own states as before: only the calibrated 1%
    det.save(tmp_path / "svdd.npz")
    again = DeepSVDD.load(tmp_path / "svdd.npz")
    assert again.fixed is not None and again.fixed.tolist() == [False, False, True]
    np.testing.assert_allclose(again.score(tilted), det.score(tilted))
