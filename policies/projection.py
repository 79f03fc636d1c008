"""The imagined state: s' = argmin_{s' in D} d(s, s'), exact, through scipy's KD-tree.

d is a Minkowski metric (L1 by default, as in the paper) on per-dimension scaled states. The
scaling decides what "nearest" means: standardising stops mixed units from deciding the neighbour,
and a heavy weight on the task's command (the goal) keeps the imagination to the robot, so the
imagined state shares the real goal rather than heading for some other one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

Metric = Literal["l1", "l2", "linf"]
METRICS: tuple[Metric, ...] = ("l1", "l2", "linf")
_P: dict[str, float] = {"l1": 1.0, "l2": 2.0, "linf": np.inf}


@dataclass(frozen=True)
class ProjectionConfig:
    """How distances between states are measured."""

    metric: Metric = "l1"
    weights: tuple[float, ...] | None = None
    """Per-dimension weights applied after standardising; None means all ones."""
    standardise: bool = True
    """Divide each dimension by its standard deviation over D before weighting."""
    transform: tuple[tuple[float, ...], ...] | None = None
    """Optional invertible linear map applied to states first (rows are output features), so d can
    compare, say, the robot's offset from its goal. None is the identity."""


def minkowski(a: np.ndarray, b: np.ndarray, metric: Metric) -> np.ndarray:
    """d(a, b) along the last axis, for already scaled arrays."""
    diff = np.abs(np.asarray(a) - np.asarray(b))
    if metric == "l1":
        return diff.sum(axis=-1)
    if metric == "l2":
        return np.sqrt((diff * diff).sum(axis=-1))
    return diff.max(axis=-1)


class Projector:
    """Nearest-state search over a history's states in the configured metric."""

    def __init__(
        self, states: np.ndarray, config: ProjectionConfig = ProjectionConfig(), episode: np.ndarray | None = None
    ) -> None:
        """``episode`` (optional) names the rollout of each state, in recorded order, for :meth:`successor`."""
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or len(states) == 0:
            raise ValueError("the history must hold at least one state of shape (n, d)")
        if config.metric not in METRICS:
            raise ValueError(f"unknown metric {config.metric!r}; expected one of {', '.join(METRICS)}")
        d = states.shape[1]
        matrix = np.eye(d) if config.transform is None else np.asarray(config.transform, dtype=np.float64)
        if matrix.shape != (d, d) or abs(np.linalg.det(matrix)) < 1e-9:
            raise ValueError(f"projection transform must be an invertible {d}x{d} matrix")
        weights = np.ones(d) if config.weights is None else np.asarray(config.weights, dtype=np.float64)
        if weights.shape != (d,):
            raise ValueError(f"projection weights have {weights.size} entries for states of dimension {d}")
        features = states @ matrix.T
        std = features.std(axis=0) if config.standardise else np.ones(d)
        if episode is not None and len(episode) != len(states):
            raise ValueError(f"{len(episode)} episode ids for {len(states)} states of D")
        self.config = config
        self.states = states
        self.episode = None if episode is None else np.asarray(episode)
        scale = weights / np.where(std > 1e-12, std, 1.0)
        # One matrix maps a state to the tree's coordinates: transform, then per-feature scale.
        self.embedding = (matrix * scale[:, None]).T
        self.p = _P[config.metric]
        self.tree = cKDTree(states @ self.embedding)

    @property
    def state_dim(self) -> int:
        return int(self.states.shape[1])

    def nearest(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance in the scaled metric, index into D) for states of shape (d,) or (n, d)."""
        dist, idx = self.tree.query(self.embed(states), k=1, p=self.p)
        return dist, idx

    def embed(self, states: np.ndarray) -> np.ndarray:
        """States in the tree's coordinates, where d is the plain Minkowski distance."""
        return np.asarray(states, dtype=np.float64) @ self.embedding

    def nearest_k(self, states: np.ndarray, k: int) -> np.ndarray:
        """Indices into D of the ``k`` nearest states (fewer if D is smaller), shape (n, k), nearest first."""
        k = min(k, len(self.states))
        _, idx = self.tree.query(self.embed(np.atleast_2d(states)), k=k, p=self.p)
        return np.asarray(idx).reshape(-1, k)

    def successor(self, idx: np.ndarray) -> np.ndarray:
        """The next recorded state of the same rollout for each index into D, -1 where there is none."""
        if self.episode is None:
            raise ValueError("this projection was built without the rollout of each state of D")
        idx = np.asarray(idx)
        nxt = idx + 1
        ok = (idx >= 0) & (nxt < len(self.states))
        ok[ok] = self.episode[nxt[ok]] == self.episode[idx[ok]]
        return np.where(ok, nxt, -1)

    def project(self, states: np.ndarray) -> np.ndarray:
        """The imagined states: members of D, one per query."""
        return self.states[self.nearest(states)[1]]


def brute_force_nearest(history: np.ndarray, state: np.ndarray, metric: Metric = "l1") -> int:
    """The reference implementation's projection: a full scan with numpy argmin (for tests and benchmarks)."""
    return int(np.argmin(minkowski(history, state, metric)))
