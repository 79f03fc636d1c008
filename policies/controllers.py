"""The study's conditions behind one controller interface (the paper's Algorithm 1 and baselines).

Every controller returns the policy's action and what it did: the OOD flag and score of the real
state, and the state the policy acted on. The score is computed in every condition, so the
analysis can compare how often each condition was out of distribution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from policies.actor import NumpyActor
from policies.ood.base import OODDetector
from policies.ood.knn import KNNDetector
from policies.projection import Projector

Condition = Literal["naive", "ioda", "always-project"]
CONDITIONS: tuple[Condition, ...] = ("naive", "ioda", "always-project")


@dataclass(frozen=True)
class Decision:
    """A batch of decisions; rows line up with the input states."""

    action: np.ndarray
    ood: np.ndarray
    score: np.ndarray
    acted_on: np.ndarray
    """The state the policy saw: the real one, or the imagined member of D."""
    imagined: np.ndarray
    """Which rows acted on an imagined state."""

    def imagined_state(self, row: int = 0) -> np.ndarray | None:
        return self.acted_on[row] if self.imagined[row] else None


class Controller(Protocol):
    condition: Condition

    def decide(self, states: np.ndarray) -> Decision:
        """Decide for states of shape (n, d)."""
        ...


class _Base:
    condition: Condition

    def __init__(self, actor: NumpyActor, detector: OODDetector, projector: Projector) -> None:
        for name, dim in (("detector", detector.state_dim), ("history", projector.state_dim)):
            if dim != actor.state_dim:
                raise ValueError(f"{name} state dimension {dim} does not match the policy's {actor.state_dim}")
        self.actor = actor
        self.detector = detector
        self.projector = projector
        # A kNN detector on the projector's own tree answers both questions with one query.
        self._shared = isinstance(detector, KNNDetector) and detector.projector is projector

    def _score(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if self._shared:
            dist, idx = self.projector.nearest(states)
            return np.asarray(dist), np.asarray(idx)
        return np.asarray(self.detector.score(states)), None

    def _finish(self, states: np.ndarray, score: np.ndarray, mask: np.ndarray, idx: np.ndarray | None) -> Decision:
        acted_on = states
        if mask.all():
            acted_on = self.projector.states[idx if idx is not None else self.projector.nearest(states)[1]]
        elif mask.any():
            acted_on = states.copy()
            rows = np.flatnonzero(mask)
            nn = idx[rows] if idx is not None else self.projector.nearest(states[rows])[1]
            acted_on[rows] = self.projector.states[nn]
        return Decision(self.actor(acted_on), score > self.detector.threshold, score, acted_on, mask)


class NaiveController(_Base):
    """The policy on the real state, whatever it is."""

    condition: Condition = "naive"

    def decide(self, states: np.ndarray) -> Decision:
        states = np.asarray(states, dtype=np.float64)
        score, _ = self._score(states)
        return self._finish(states, score, np.zeros(len(states), dtype=bool), None)


class IODAController(_Base):
    """Algorithm 1: if s is OOD, act on argmin_{s' in D} d(s, s'); otherwise on s."""

    condition: Condition = "ioda"

    def decide(self, states: np.ndarray) -> Decision:
        states = np.asarray(states, dtype=np.float64)
        score, idx = self._score(states)
        return self._finish(states, score, score > self.detector.threshold, idx)


class AlwaysProjectController(_Base):
    """Ablation without the OOD gate: every state is replaced by its nearest state of D."""

    condition: Condition = "always-project"

    def decide(self, states: np.ndarray) -> Decision:
        states = np.asarray(states, dtype=np.float64)
        score, idx = self._score(states)
        return self._finish(states, score, np.ones(len(states), dtype=bool), idx)


_CLASSES: dict[str, type[_Base]] = {
    "naive": NaiveController,
    "ioda": IODAController,
    "always-project": AlwaysProjectController,
}


def make_controller(condition: str, actor: NumpyActor, detector: OODDetector, projector: Projector) -> Controller:
    if condition not in _CLASSES:
        raise ValueError(f"unknown condition {condition!r}; expected one of {', '.join(CONDITIONS)}")
    return _CLASSES[condition](actor, detector, projector)
