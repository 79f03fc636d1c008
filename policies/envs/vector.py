"""Many GoalNav2D episodes stepped in lock-step with numpy.

Unlike gymnasium's auto-resetting vector envs, finished episodes freeze until every one is done:
that is what evaluation, rollout recording and batched scripted-user runs all want.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.envs import task
from policies.envs.task import SPEC, TaskSpec, Variant


@dataclass
class StepResult:
    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    active: np.ndarray
    """Which episodes were still running *before* this step (their action was applied)."""


class GoalNav2DVec:
    """Vectorised GoalNav2D: ``n`` episodes, one numpy array per quantity."""

    def __init__(self, variant: Variant, spec: TaskSpec = SPEC) -> None:
        if variant not in task.VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(task.VARIANTS)}")
        self.variant = variant
        self.spec = spec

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

    def obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.goal], axis=1).astype(np.float32)

    def step(self, actions: np.ndarray) -> StepResult:
        active = ~self.done
        act = np.where(active[:, None], np.asarray(actions, dtype=np.float64), 0.0)
        was_inside = task.inside(self.pos, self.spec)
        new_pos = task.move(self.pos, act, self.spec)
        self.path_length += np.where(active, np.linalg.norm(new_pos - self.pos, axis=1), 0.0)
        self.pos = new_pos
        r, left = task.reward(self.pos, self.goal, act, was_inside, self.variant, self.spec)
        if self.subgoals.shape[1]:
            hit = task.reached(self.pos[:, None, :], self.subgoals, self.spec.subgoal_tolerance)
            self.reached |= hit & self.has_subgoal & active[:, None]
        at_goal = task.reached(self.pos, self.goal, self.spec.goal_tolerance) & active
        exit_ends = left & active if (self.variant == "exit-penalty" and not self.novel) else np.zeros_like(at_goal)
        terminated = at_goal | exit_ends
        self.t += active
        truncated = active & ~terminated & (self.t >= self.spec.max_episode_steps)
        self.at_goal |= at_goal
        self.success |= at_goal & self.reached.all(axis=1)
        self.done |= terminated | truncated
        return StepResult(self.obs(), np.where(active, r, 0.0), terminated, truncated, active)
