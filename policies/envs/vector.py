"""Many GoalNav2D episodes stepped in lock-step with numpy.

Unlike gymnasium's auto-resetting vector envs, finished episodes freeze until every one is done:
that is what evaluation, rollout recording and batched scripted-user runs all want.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from policies.envs import task
from policies.envs.task import SPEC, TaskSpec, Variant

_ROWS = ("pos", "goal", "t", "done", "at_goal", "success", "path_length")
"""Per-episode state, one leading row each."""
_PADDED = {"subgoals": np.nan, "has_subgoal": False, "reached": True}
"""Per-subgoal state, and what an absent subgoal slot holds."""


@dataclass
class StepResult:
    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    active: np.ndarray
    """Which episodes were still running *before* this step (their action was applied)."""


_SPEC_LIMIT = -1
"""``max_steps`` default: the training episode's limit, ``spec.max_episode_steps``."""


class GoalNav2DVec:
    """Vectorised GoalNav2D: ``n`` episodes, one numpy array per quantity.

    ``max_steps`` truncates an episode: by default the training episode's limit (training, evaluation,
    rollouts of D, Figure 1). ``None`` never truncates: a study trial is as long as the study says, and the
    trial itself ends it (a 30 s trial at 20 Hz is 600 steps, three training episodes).
    """

    def __init__(self, variant: Variant, spec: TaskSpec = SPEC, *, max_steps: int | None = _SPEC_LIMIT) -> None:
        if variant not in task.VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(task.VARIANTS)}")
        self.variant = variant
        self.spec = spec
        self.max_steps = spec.max_episode_steps if max_steps == _SPEC_LIMIT else max_steps

    def reset(
        self,
        starts: np.ndarray,
        goals: np.ndarray,
        subgoals: np.ndarray | None = None,
        *,
        novel: bool | None = None,
    ) -> np.ndarray:
        """Start ``len(starts)`` episodes; ``subgoals`` is (n, K, 2), NaN rows for absent ones."""
        self.pos = np.asarray(starts, dtype=np.float64).copy()
        self.goal = np.asarray(goals, dtype=np.float64).copy()
        n = len(self.pos)
        self.subgoals = np.zeros((n, 0, 2)) if subgoals is None else np.asarray(subgoals, dtype=np.float64)
        self.has_subgoal = ~np.isnan(self.subgoals[..., 0])
        self.reached = ~self.has_subgoal
        self.novel = self.subgoals.shape[1] > 0 if novel is None else novel
        self.t = np.zeros(n, dtype=np.int64)
        self.done = np.zeros(n, dtype=bool)
        self.at_goal = np.zeros(n, dtype=bool)
        self.success = np.zeros(n, dtype=bool)
        self.path_length = np.zeros(n)
        return self.obs()

    @property
    def n(self) -> int:
        return len(self.pos)

    @classmethod
    def join(cls, envs: Sequence[GoalNav2DVec]) -> GoalNav2DVec:
        """One env whose rows are the rows of ``envs`` (same variant, spec and novelty), for one step of all.

        Subgoal slots are padded with absent (NaN, already reached) ones; :meth:`split` writes back.
        """
        first = envs[0]
        if any(_kind(e) != _kind(first) for e in envs):
            raise ValueError("only envs of one variant, spec, step limit and novelty can step together")
        k = max(e.subgoals.shape[1] for e in envs)
        n = sum(e.n for e in envs)
        out = cls(first.variant, first.spec, max_steps=first.max_steps)
        for name, pad in _PADDED.items():
            like = getattr(first, name)
            joined = np.full((n, k, *like.shape[2:]), pad, dtype=like.dtype)
            at = 0
            for e in envs:
                part = getattr(e, name)
                joined[at : at + e.n, : part.shape[1]] = part
                at += e.n
            setattr(out, name, joined)
        for name in _ROWS:
            setattr(out, name, np.concatenate([getattr(e, name) for e in envs]))
        out.novel = first.novel
        return out

    def split(self, envs: Sequence[GoalNav2DVec]) -> None:
        """Write this joined env's rows back into the envs it was joined from."""
        at = 0
        for e in envs:
            rows = slice(at, at + e.n)
            k = e.subgoals.shape[1]
            for name in _ROWS:
                setattr(e, name, getattr(self, name)[rows])
            e.reached = self.reached[rows, :k]
            at += e.n

    def obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.goal], axis=1).astype(np.float32)

    def step(self, actions: np.ndarray) -> StepResult:
        active = ~self.done
        act = np.where(active[:, None], np.asarray(actions, dtype=np.float64), 0.0)
        was_inside = task.inside(self.pos, self.spec)
        new_pos = task.move(self.pos, act, self.spec)
        self.path_length += np.where(active, task.length(new_pos - self.pos), 0.0)
        self.pos = new_pos
        r, left = task.reward(self.pos, self.goal, act, was_inside, self.variant, self.spec)
        if self.subgoals.shape[1]:
            hit = task.reached(self.pos[:, None, :], self.subgoals, self.spec.subgoal_tolerance)
            self.reached |= hit & self.has_subgoal & active[:, None]
        at_goal = task.reached(self.pos, self.goal, self.spec.goal_tolerance) & active
        exit_ends = left & active if (self.variant == "exit-penalty" and not self.novel) else np.zeros_like(at_goal)
        terminated = at_goal | exit_ends
        self.t += active
        if self.max_steps is None:
            truncated = np.zeros_like(terminated)
        else:
            truncated = active & ~terminated & (self.t >= self.max_steps)
        self.at_goal |= at_goal
        self.success |= at_goal & self.reached.all(axis=1)
        self.done |= terminated | truncated
        return StepResult(self.obs(), np.where(active, r, 0.0), terminated, truncated, active)


def _kind(env: GoalNav2DVec) -> tuple[object, ...]:
    """What envs stepping together must share."""
    return env.variant, env.spec, env.max_steps, env.novel
