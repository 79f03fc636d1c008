"""The study's conditions behind one controller interface (the paper's Algorithm 1 and baselines).

Every controller returns the policy's action and what it did: the OOD flag and score of the real
state, and the state the policy acted on. The score is computed in every condition, so the
analysis can compare how often each condition was out of distribution.
"""

from __future__ import annotations

from collections.abc import Sequence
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

    def gate(self, score: np.ndarray) -> np.ndarray:
        """Which rows act on their nearest state of D instead of the real one."""
        raise NotImplementedError

    def decide(self, states: np.ndarray) -> Decision:
        states = np.asarray(states, dtype=np.float64)
        score, idx = self._score(states)
        return self._finish(states, score, self.gate(score), idx)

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

    def gate(self, score: np.ndarray) -> np.ndarray:
        return np.zeros(len(score), dtype=bool)


class IODAController(_Base):
    """Algorithm 1: if s is OOD, act on argmin_{s' in D} d(s, s'); otherwise on s."""

    condition: Condition = "ioda"

    def gate(self, score: np.ndarray) -> np.ndarray:
        return score > self.detector.threshold


class AlwaysProjectController(_Base):
    """Ablation without the OOD gate: every state is replaced by its nearest state of D."""

    condition: Condition = "always-project"

    def gate(self, score: np.ndarray) -> np.ndarray:
        return np.ones(len(score), dtype=bool)


def decide_each(controllers: Sequence[Controller], states: np.ndarray) -> list[Decision]:
    """Row i of ``states`` decided by ``controllers[i]``: the same decisions as one ``decide`` per row.

    The served study runs one controller per participant (each with their own history D) but the same
    policy and detector: those run once for all the rows that share them, and only the projection
    onto D is per participant. That is what keeps dozens of participants within one 20 Hz tick.
    """
    states = np.asarray(states, dtype=np.float64)
    if len(controllers) == 1:
        return [controllers[0].decide(states)]
    out: list[Decision | None] = [None] * len(controllers)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, c in enumerate(controllers):
        if isinstance(c, _Base) and not c._shared:
            groups.setdefault((id(c.actor), id(c.detector)), []).append(i)
        else:  # a kNN detector on a participant's own tree has nothing to share
            out[i] = c.decide(states[i : i + 1])
    for rows in groups.values():
        first = controllers[rows[0]]
        assert isinstance(first, _Base)
        block = states[rows]
        score = np.asarray(first.detector.score(block))
        acted_on = block.copy()
        imagined = np.zeros(len(rows), dtype=bool)
        for j, i in enumerate(rows):
            c = controllers[i]
            assert isinstance(c, _Base)
            if c.gate(score[j : j + 1])[0]:
                imagined[j] = True
                acted_on[j] = c.projector.states[c.projector.nearest(block[j : j + 1])[1][0]]
        action = first.actor(acted_on)
        ood = score > first.detector.threshold
        for j, i in enumerate(rows):
            r = slice(j, j + 1)
            out[i] = Decision(action[r], ood[r], score[r], acted_on[r], imagined[r])
    return [d for d in out if d is not None]


_CLASSES: dict[str, type[_Base]] = {
    "naive": NaiveController,
    "ioda": IODAController,
    "always-project": AlwaysProjectController,
}


def make_controller(condition: str, actor: NumpyActor, detector: OODDetector, projector: Projector) -> Controller:
    if condition not in _CLASSES:
        raise ValueError(f"unknown condition {condition!r}; expected one of {', '.join(CONDITIONS)}")
    return _CLASSES[condition](actor, detector, projector)
