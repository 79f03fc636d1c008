"""Tiny-budget training smoke run and checkpoint round trip, as stable-baselines3 tests itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from policies.actor import NumpyActor
from policies.bundle import load_actor
from policies.training import TrainConfig, autonomous_success, train


def test_tiny_training_run_saves_a_checkpoint_that_round_trips(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    config = TrainConfig(timesteps=300, learning_starts=100, batch_size=32, eval_freq=150, eval_episodes=2)
    result = train("exit-penalty", tmp_path / "policy.zip", config, progress_bar=False)
    assert result.model_path.exists()

    model = SAC.load(result.model_path, device="cpu")
    actor = load_actor(result.model_path)
    states = np.random.default_rng(0).uniform(-1, 1, size=(64, 4)).astype(np.float32)
    expected, _ = model.predict(states, deterministic=True)
    np.testing.assert_allclose(actor(states), expected, atol=1e-5)

    model.save(tmp_path / "again.zip")
    np.testing.assert_allclose(load_actor(tmp_path / "again.zip")(states), actor(states))
    assert 0.0 <= autonomous_success(actor, "exit-penalty", n=20) <= 1.0


def test_numpy_actor_handles_one_state_and_batches(tmp_path: Path) -> None:
    from tests.conftest import random_actor

    actor: NumpyActor = random_actor()
    s = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(actor(s), actor(s[None])[0])
    assert np.all(np.abs(actor(np.random.default_rng(1).normal(size=(10, 4)) * 50)) <= 1.0)
