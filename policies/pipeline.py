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
from policies.bundle import DEFAULT_PROJECTION, load_actor
from policies.history import History, record
from policies.ood import DEFAULT_QUANTILE, KNNDetector, SVDDConfig, fit_deep_svdd
from policies.projection import Projector
from policies.training import TrainConfig, autonomous_success, train

HELDOUT_EPISODES = 1000
HISTORY_EPISODES = 1000


def train_policy(
    variant: str, config: TrainConfig, root: Path = ARTEFACTS_DIR, *, progress_bar: bool = True
) -> dict[str, Any]:
    """Train, keep the best evaluated checkpoint, measure it on held-out episodes, record it."""
    v = check_variant(variant)
    manifest = Manifest(root)
    result = train(v, manifest.file(v, "policy"), config, progress_bar=progress_bar)
    actor = load_actor(result.model_path)
    rate = autonomous_success(actor, v, n=HELDOUT_EPISODES, seed=config.seed)
    info = {
        "variant": v,
        "algorithm": "SAC",
        "seed": config.seed,
        "hyperparameters": config.as_dict(),
        "libraries": library_versions(),
        "train_seconds": round(result.seconds, 1),
        "best_eval_mean_reward": round(result.best_mean_reward, 3),
        "autonomous_success_rate": rate,
        "heldout_episodes": HELDOUT_EPISODES,
        "heldout": "starts and goals uniform inside the workspace, seeds disjoint from training",
    }
    manifest.record(v, "policy", info)
    return info


def record_rollouts(
    variant: str, episodes: int = HISTORY_EPISODES, seed: int = 1, root: Path = ARTEFACTS_DIR
) -> dict[str, Any]:
    """Record D: ``episodes`` autonomous rollouts of the shipped policy, compressed beside it."""
    v = check_variant(variant)
    manifest = Manifest(root)
    actor = load_actor(manifest.verified(v, "policy"))
    history = record(actor, v, episodes, seed)
    history.save(manifest.file(v, "history"))
    info = {
        "episodes": episodes,
        "states": len(history.states),
        "seed": seed,
        "policy_sha256": manifest.entry(v, "policy")["sha256"],
    }
    manifest.record(v, "history", info)
    return info


def fit_ood(
    variant: str,
    config: SVDDConfig = SVDDConfig(),
    quantile: float = DEFAULT_QUANTILE,
    holdout_fraction: float = 0.1,
    root: Path = ARTEFACTS_DIR,
) -> dict[str, Any]:
    """Fit Deep SVDD on D's states; thresholds (Deep SVDD and kNN) from held-out episodes of D."""
    v = check_variant(variant)
    manifest = Manifest(root)
    history = History.load(manifest.verified(v, "history"))
    fit_part, held = history.split(holdout_fraction, seed=config.seed)
    started = time.perf_counter()
    svdd = fit_deep_svdd(fit_part.states, config).fit_threshold(held.states, quantile)
    seconds = time.perf_counter() - started
    knn = KNNDetector(Projector(fit_part.states, DEFAULT_PROJECTION)).fit_threshold(held.states, quantile)
    path = manifest.file(v, "detector")
    svdd.save(path)
    info = {
        "kind": "deep-svdd",
        "config": dataclasses.asdict(config),
        "quantile": quantile,
        "threshold": svdd.threshold,
        "knn_threshold": knn.threshold,
        "projection": dataclasses.asdict(DEFAULT_PROJECTION),
        "heldout_episodes": held.n_episodes,
        "fit_seconds": round(seconds, 1),
        "heldout_flag_rate": float(np.mean(svdd.score(held.states) > svdd.threshold)),
        "history_sha256": manifest.entry(v, "history")["sha256"],
    }
    manifest.record(v, "detector", info)
    return info
