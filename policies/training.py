"""SAC training for every task's variants with stable-baselines3 (on the task's registered gymnasium env).

Training always runs on the plain env: IODA changes only what the policy *sees at deployment*,
so an imagining wrapper here would fill the replay buffer with imagined states.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from policies.actor import NumpyActor
from policies.tasks import task_of


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters; every field lands in the manifest."""

    timesteps: int = 60_000
    seed: int = 0
    net_arch: tuple[int, ...] = (64, 64)
    learning_rate: float = 1e-3
    buffer_size: int = 100_000
    learning_starts: int = 1_000
    batch_size: int = 256
    gamma: float = 0.95
    tau: float = 0.005
    ent_coef: str | float = "auto"
    target_entropy: str | float = "auto"
    eval_freq: int = 2_500
    eval_episodes: int = 100

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["net_arch"] = list(self.net_arch)
        return d


@dataclass(frozen=True)
class TrainResult:
    model_path: Path
    seconds: float
    best_mean_reward: float


HELDOUT_SEED_OFFSET = 1_000_003
"""Held-out evaluation seeds never overlap training or EvalCallback seeds."""


def train(
    variant: str, out_path: Path, config: TrainConfig, *, progress_bar: bool = True, verbose: int = 0
) -> TrainResult:
    """Train SAC, keep the best checkpoint by periodic evaluation, and save it to ``out_path``."""
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)  # tiny networks: more threads only add contention on 2 cores
    env_id = task_of(variant).env_id
    env = Monitor(gym.make(env_id, variant=variant))
    eval_env = Monitor(gym.make(env_id, variant=variant))
    eval_env.reset(seed=config.seed + 10_000)
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        tau=config.tau,
        ent_coef=config.ent_coef,
        target_entropy=config.target_entropy,
        policy_kwargs={"net_arch": list(config.net_arch)},
        seed=config.seed,
        device="cpu",
        verbose=0,
    )
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        callback = EvalCallback(
            eval_env,
            best_model_save_path=tmp,
            eval_freq=config.eval_freq,
            n_eval_episodes=config.eval_episodes,
            deterministic=True,
            verbose=verbose,
        )
        model.learn(total_timesteps=config.timesteps, callback=callback, progress_bar=progress_bar)
        best = Path(tmp) / "best_model.zip"
        chosen = SAC.load(best, device="cpu") if best.exists() else model
        out_path.parent.mkdir(parents=True, exist_ok=True)
        chosen.save(out_path)
    return TrainResult(out_path, time.perf_counter() - started, float(callback.best_mean_reward))


def heldout_tasks(n: int, seed: int, variant: str = "exit-penalty") -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals of the variant's task, in its familiar area, from a seed stream disjoint from training's."""
    rng = np.random.default_rng(seed + HELDOUT_SEED_OFFSET)
    return task_of(variant).autonomous_tasks(rng, n)


def autonomous_success(actor: NumpyActor, variant: str, n: int = 1000, seed: int = 0) -> float:
    """Share of held-out episodes, starting in the familiar area, in which the policy reaches the goal."""
    starts, goals = heldout_tasks(n, seed, variant)
    env = task_of(variant).vector_env(variant)
    obs = env.reset(starts, goals)
    while not env.done.all():
        obs = env.step(actor(obs)).obs
    return float(env.at_goal.mean())
