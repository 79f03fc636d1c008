"""What every task's vectorised env shares: episodes frozen once done, and joining envs to step them together.

Unlike gymnasium's auto-resetting vector envs, finished episodes freeze until every one is done: that is what
evaluation, rollout recording and batched scripted-user runs all want. A served study steps the trials of all its
participants in one round (``study.teleop.tick_all``): :meth:`LockStep.join` makes one env of many, and
:meth:`LockStep.split` writes the rows back.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

E = TypeVar("E", bound="LockStep")


@dataclass
class StepResult:
    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    active: np.ndarray
    """Which episodes were still running *before* this step (their action was applied)."""


SPEC_LIMIT = -1
"""``max_steps`` default: the training episode's limit, ``spec.max_episode_steps``."""


class LockStep:
    """``n`` episodes, one numpy array per quantity: ``ROWS`` one row per episode, ``PADDED`` one per subgoal slot.

    Subclasses name their ``VARIANTS`` and ``DEFAULT_SPEC``; ``reset`` sets ``novel`` and the arrays named in ``ROWS``
    and ``PADDED`` (``PADDED`` maps each per-subgoal array to what an absent slot holds). ``max_steps`` truncates an
    episode: by default the training episode's limit; ``None`` never truncates (a study trial ends itself).
    """

    VARIANTS: ClassVar[tuple[str, ...]] = ()
    DEFAULT_SPEC: ClassVar[Any] = None
    ROWS: ClassVar[tuple[str, ...]] = ()
    PADDED: ClassVar[dict[str, Any]] = {}
    CHANGING: ClassVar[tuple[str, ...]] = ("reached",)
    """The per-subgoal arrays a step changes: :meth:`split` writes them back."""
    variant: str
    spec: Any
    max_steps: int | None
    novel: bool
    subgoals: np.ndarray

    def __init__(self, variant: str, spec: Any = None, *, max_steps: int | None = SPEC_LIMIT) -> None:
        if variant not in self.VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(self.VARIANTS)}")
        self.variant = variant
        self.spec = self.DEFAULT_SPEC if spec is None else spec
        self.max_steps = self.spec.max_episode_steps if max_steps == SPEC_LIMIT else max_steps

    @property
    def n(self) -> int:
        return len(getattr(self, self.ROWS[0]))

    def kind(self) -> tuple[object, ...]:
        """What envs stepping together must share."""
        return type(self), self.variant, self.spec, self.max_steps, self.novel

    def fill(self) -> np.ndarray:
        """How far along each subgoal slot is, (n, K) in [0, 1]: reached or not, unless the task's subgoals fill up."""
        return self.reached.astype(float)

    @classmethod
    def join(cls: type[E], envs: Sequence[E]) -> E:
        """One env whose rows are the rows of ``envs`` (same variant, spec and novelty), for one step of all.

        Subgoal slots are padded with absent (NaN, already reached) ones; :meth:`split` writes back.
        """
        first = envs[0]
        if any(e.kind() != first.kind() for e in envs):
            raise ValueError("only envs of one variant, spec, step limit and novelty can step together")
        k = max(e.subgoals.shape[1] for e in envs)
        n = sum(e.n for e in envs)
        out = cls(first.variant, first.spec, max_steps=first.max_steps)
        for name, pad in cls.PADDED.items():
            like = getattr(first, name)
            joined = np.full((n, k, *like.shape[2:]), pad, dtype=like.dtype)
            at = 0
            for e in envs:
                part = getattr(e, name)
                joined[at : at + e.n, : part.shape[1]] = part
                at += e.n
            setattr(out, name, joined)
        for name in cls.ROWS:
            setattr(out, name, np.concatenate([getattr(e, name) for e in envs]))
        out.novel = first.novel
        return out

    def split(self, envs: Sequence[LockStep]) -> None:
        """Write this joined env's rows back into the envs it was joined from (the per-subgoal arrays that change)."""
        at = 0
        for e in envs:
            rows = slice(at, at + e.n)
            k = e.subgoals.shape[1]
            for name in self.ROWS:
                setattr(e, name, getattr(self, name)[rows])
            for name in self.CHANGING:
                setattr(e, name, getattr(self, name)[rows, :k])
            at += e.n
