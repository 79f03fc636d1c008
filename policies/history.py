"""The rollout history D: autonomous rollouts of a policy, as the user has watched them."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np

from policies.actor import NumpyActor
from policies.tasks import Task, default_task, task_of


@dataclass(frozen=True)
class History:
    """Flat arrays over every recorded step: ``states[i]`` was seen, then ``actions[i]`` was taken."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    episode: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.states)
        if not (len(self.actions) == len(self.next_states) == len(self.episode) == n):
            raise ValueError("history arrays must have one row per step")

    @property
    def state_dim(self) -> int:
        return int(self.states.shape[1])

    @property
    def n_episodes(self) -> int:
        return len(np.unique(self.episode))

    def select(self, episodes: np.ndarray) -> History:
        """The sub-history of the given episode ids (for example what one participant watched)."""
        keep = np.isin(self.episode, episodes)
        return History(self.states[keep], self.actions[keep], self.next_states[keep], self.episode[keep])

    def split(self, holdout_fraction: float, seed: int) -> tuple[History, History]:
        """Split by whole episodes, so held-out states are not neighbours of their own trajectory."""
        ids = np.unique(self.episode)
        rng = np.random.default_rng(seed)
        held = rng.choice(ids, size=max(1, round(len(ids) * holdout_fraction)), replace=False)
        return self.select(np.setdiff1d(ids, held)), self.select(held)

    def episode_slices(self) -> list[slice]:
        """Contiguous slices, one per episode, in recorded order."""
        bounds = np.flatnonzero(np.diff(self.episode)) + 1
        edges = np.concatenate([[0], bounds, [len(self.episode)]])
        return [slice(int(a), int(b)) for a, b in pairwise(edges)]

    def reached_goal(self, task: Task | None = None) -> np.ndarray:
        """Per episode, in recorded order: did its last step end within the task's goal tolerance (default: the
        default task's, goal navigation)?

        D keeps the rollouts that did not (the policy stalled beside its goal until the time limit):
        the user watched those too.
        """
        task = task or default_task()
        return task.at_goal(self.next_states[[s.stop - 1 for s in self.episode_slices()]])

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            states=self.states.astype(np.float32),
            actions=self.actions.astype(np.float32),
            next_states=self.next_states.astype(np.float32),
            episode=self.episode.astype(np.int32),
        )

    @classmethod
    def load(cls, path: Path) -> History:
        with np.load(path) as z:
            return cls(z["states"], z["actions"], z["next_states"], z["episode"])


def record(actor: NumpyActor, variant: str, n_episodes: int, seed: int) -> History:
    """Run ``n_episodes`` autonomous episodes (start and goal in the familiar area) in lock-step."""
    rng = np.random.default_rng(seed)
    task = task_of(variant)
    env = task.vector_env(variant)
    obs = env.reset(*task.autonomous_tasks(rng, n_episodes))
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    while not env.done.all():
        act = actor(obs)
        res = env.step(act)
        idx = np.flatnonzero(res.active)
        rows.append((obs[idx], act[idx], res.obs[idx], idx))
        obs = res.obs
    states, actions, nxt, ep = (np.concatenate(c) for c in zip(*rows, strict=True))
    order = np.argsort(ep, kind="stable")  # episode-major, time order kept within each episode
    return History(states[order], actions[order], nxt[order], ep[order])

