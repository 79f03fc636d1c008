"""The study's conditions behind one controller interface (the paper's Algorithm 1 and baselines).

Every controller returns the policy's action and what it did: the OOD flag and score of the real
state, and the state the policy acted on. The score is computed in every condition, so the
analysis can compare how often each condition was out of distribution.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal, Protocol

import numpy as np

from policies.actor import NumpyActor
from policies.ood.base import OODDetector
from policies.ood.knn import KNNDetector
from policies.projection import Projector

Condition = Literal["naive", "ioda", "always-project", "ioda-mean", "ioda-follow"]
CONDITIONS: tuple[Condition, ...] = ("naive", "ioda", "always-project", "ioda-mean", "ioda-follow")
PAPER_CONDITIONS: tuple[Condition, ...] = ("naive", "ioda", "always-project")
"""The paper's Algorithm 1 and its baselines; the ``ioda-…`` variants beyond it follow."""
MEAN_K = 64
"""``ioda-mean``'s k: chosen on layouts of another seed than Figure 1's (see the README)."""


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
    batched: ClassVar[bool] = True
    """Acts on the one nearest state of D, statelessly: :func:`decide_each` may batch it with others."""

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
        """Which rows act on an imagined state instead of the real one."""
        raise NotImplementedError

    def decide(self, states: np.ndarray) -> Decision:
        states = np.asarray(states, dtype=np.float64)
        score, idx = self._score(states)
        mask = self.gate(score)
        action, acted_on = self._act(states, mask, idx)
        return Decision(action, score > self.detector.threshold, score, acted_on, mask)

    def _nearest(self, states: np.ndarray, rows: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        return idx[rows] if idx is not None else self.projector.nearest(states[rows])[1]

    def _act(self, states: np.ndarray, mask: np.ndarray, idx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(action, state acted on): the policy on the nearest state of D for the rows of ``mask``."""
        acted_on = states
        if mask.any():
            acted_on = states.copy()
            rows = np.flatnonzero(mask)
            acted_on[rows] = self.projector.states[self._nearest(states, rows, idx)]
        return self.actor(acted_on), acted_on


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


class IODAMeanController(IODAController):
    """Beyond the paper: when s is OOD, the mean of the policy's actions at the k nearest states of D.

    Far out on the user's axis the imagined states lie where the robot is far from its goal on that
    axis, and there the reward barely constrains the policy's own axis: one state's action on it is
    close to arbitrary and differs from seed to seed. The mean of k keeps what they share, the way
    to the goal. ``acted_on`` reports the nearest of the k.
    """

    condition: Condition = "ioda-mean"
    batched: ClassVar[bool] = False

    def __init__(self, actor: NumpyActor, detector: OODDetector, projector: Projector, k: int = MEAN_K) -> None:
        super().__init__(actor, detector, projector)
        if k < 1:
            raise ValueError(f"ioda-mean needs k >= 1 nearest states, got {k}")
        self.k = k
        self._on_d: np.ndarray | None = None

    def _act(self, states: np.ndarray, mask: np.ndarray, idx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        action, acted_on = self.actor(states), states
        if mask.any():
            if self._on_d is None:  # the policy on every state of D, once: k of them per OOD state add up
                self._on_d = self.actor(self.projector.states)
            rows = np.flatnonzero(mask)
            near = self.projector.nearest_k(states[rows], self.k)
            acted_on = states.copy()
            acted_on[rows] = self.projector.states[near[:, 0]]
            action[rows] = self._on_d[near].mean(axis=1)
        return action, acted_on


class IODAFollowController(IODAController):
    """Beyond the paper: while s stays OOD, the imagined state moves on along its rollout of D.

    Algorithm 1 imagines the nearest state afresh every tick; while the user holds their axis far
    out, that is the same state tick after tick, and so the same action. Here the first OOD tick
    imagines the nearest state, and each further one the next recorded state of the same rollout,
    so the robot goes on the way the user watched it go; it projects afresh when that rollout ends
    or s is back in distribution. Stateful: one controller per batch of episodes (a new batch size,
    or :meth:`reset`, starts again).
    """

    condition: Condition = "ioda-follow"
    batched: ClassVar[bool] = False

    def __init__(self, actor: NumpyActor, detector: OODDetector, projector: Projector) -> None:
        super().__init__(actor, detector, projector)
        if projector.episode is None:
            raise ValueError("ioda-follow needs the rollout of each state of D: Projector(states, config, episode)")
        self.reset()

    def reset(self) -> None:
        self._anchor = np.zeros(0, dtype=np.int64)

    def _act(self, states: np.ndarray, mask: np.ndarray, idx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if len(self._anchor) != len(states):
            self._anchor = np.full(len(states), -1, dtype=np.int64)
        anchor = np.where(mask, self._anchor, -1)
        follow = self.projector.successor(anchor)
        fresh = mask & (follow < 0)
        anchor = np.where(mask, follow, -1)
        if fresh.any():
            rows = np.flatnonzero(fresh)
            anchor[rows] = self._nearest(states, rows, idx)
        self._anchor = anchor
        acted_on = states.copy()
        acted_on[mask] = self.projector.states[anchor[mask]]
        return self.actor(acted_on), acted_on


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
        if isinstance(c, _Base) and c.batched and not c._shared:
            groups.setdefault((id(c.actor), id(c.detector)), []).append(i)
        else:  # a kNN detector on a participant's own tree, or a variant of its own: nothing to share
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
    "ioda-mean": IODAMeanController,
    "ioda-follow": IODAFollowController,
}


def make_controller(condition: str, actor: NumpyActor, detector: OODDetector, projector: Projector) -> Controller:
    if condition not in _CLASSES:
        raise ValueError(f"unknown condition {condition!r}; expected one of {', '.join(CONDITIONS)}")
    return _CLASSES[condition](actor, detector, projector)
