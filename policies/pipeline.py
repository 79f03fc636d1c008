"""The artefact pipeline behind ``ioda train``, ``ioda rollouts`` and ``ioda fit-ood``.

Each step writes its file beside the checkpoint and records it, hashed, in the manifest, so a
shipped artefact always says how it was made and can be made again by the same command.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from policies.artefacts import ARTEFACTS_DIR, Manifest, check_variant, library_versions
from policies.bundle import load_actor
from policies.history import History, record
from policies.ood import DEFAULT_QUANTILE, KNNDetector, SVDDConfig, fit_deep_svdd
from policies.projection import Projector
from policies.tasks import Task, task_of
from policies.training import TrainConfig, autonomous_success, train

HELDOUT_EPISODES = 1000
HISTORY_EPISODES = 1000


def train_policy(
    variant: str, config: TrainConfig, root: Path = ARTEFACTS_DIR, *, progress_bar: bool = True
) -> dict[str, Any]:
    """Train, keep the best evaluated checkpoint, measure it on held-out episodes, record it.

    The training seed is the policy's identity: seed 0 is the study's, every other one lands in its own folder.
    """
    v = check_variant(variant)
    manifest = Manifest(root)
    result = train(v, manifest.file(v, "policy", config.seed), config, progress_bar=progress_bar)
    actor = load_actor(result.model_path)
    rate = autonomous_success(actor, v, n=HELDOUT_EPISODES, seed=config.seed)
    info = {
        "variant": v,
        "task": task_of(v).name,
        "algorithm": "SAC",
        "seed": config.seed,
        "hyperparameters": config.as_dict(),
        "libraries": library_versions(),
        "train_seconds": round(result.seconds, 1),
        "best_eval_mean_reward": round(result.best_mean_reward, 3),
        "autonomous_success_rate": rate,
        "heldout_episodes": HELDOUT_EPISODES,
        "heldout": "the task's autonomous starts and goals (inside the workspace; upright cans), seeds disjoint "
        "from training",
    }
    manifest.record(v, "policy", info, config.seed)
    return info


def record_rollouts(
    variant: str, episodes: int = HISTORY_EPISODES, seed: int = 1, root: Path = ARTEFACTS_DIR, policy_seed: int = 0
) -> dict[str, Any]:
    """Record D: ``episodes`` autonomous rollouts of one trained policy, compressed beside it.

    Every rollout is kept, those that miss the goal too (``failed_episodes`` counts them): D is what the
    user watched, and a user watching this policy sees it stall beside its goal now and then.
    """
    v = check_variant(variant)
    manifest = Manifest(root)
    actor = load_actor(manifest.verified(v, "policy", policy_seed))
    history = record(actor, v, episodes, seed)
    history.save(manifest.file(v, "history", policy_seed))
    info = {
        "episodes": episodes,
        "states": len(history.states),
        "failed_episodes": int((~history.reached_goal(task_of(v))).sum()),
        "seed": seed,
        "policy_seed": policy_seed,
        "policy_sha256": manifest.entry(v, "policy", policy_seed)["sha256"],
    }
    manifest.record(v, "history", info, policy_seed)
    return info


def knn_thresholds(
    history: History, quantile: float, holdout_fraction: float, seed: int, task: Task
) -> dict[str, float]:
    """The kNN detector's threshold in each of the task's named projections' metric, from held-out episodes of D."""
    fit_part, held = history.split(holdout_fraction, seed=seed)
    return {
        name: KNNDetector(Projector(fit_part.states, config)).fit_threshold(held.states, quantile).threshold
        for name, config in task.projections.items()
    }


def fit_ood(
    variant: str,
    config: SVDDConfig = SVDDConfig(),
    quantile: float = DEFAULT_QUANTILE,
    holdout_fraction: float = 0.1,
    root: Path = ARTEFACTS_DIR,
    policy_seed: int = 0,
) -> dict[str, Any]:
    """Fit Deep SVDD on D's states; thresholds (Deep SVDD and kNN) from held-out episodes of D."""
    v = check_variant(variant)
    manifest = Manifest(root)
    history = History.load(manifest.verified(v, "history", policy_seed))
    fit_part, held = history.split(holdout_fraction, seed=config.seed)
    started = time.perf_counter()
    svdd = fit_deep_svdd(fit_part.states, config).fit_threshold(held.states, quantile)
    seconds = time.perf_counter() - started
    task = task_of(v)
    knn = knn_thresholds(history, quantile, holdout_fraction, config.seed, task)
    path = manifest.file(v, "detector", policy_seed)
    svdd.save(path)
    info = {
        "kind": "deep-svdd",
        "config": dataclasses.asdict(config),
        "quantile": quantile,
        "threshold": svdd.threshold,
        "knn_threshold": knn[task.default_projection],
        "knn_thresholds": knn,
        "projection": dataclasses.asdict(task.projections[task.default_projection]),
        "heldout_episodes": held.n_episodes,
        "fit_seconds": round(seconds, 1),
        "heldout_flag_rate": float(np.mean(svdd.score(held.states) > svdd.threshold)),
        "history_sha256": manifest.entry(v, "history", policy_seed)["sha256"],
    }
    manifest.record(v, "detector", info, policy_seed)
    return info
