"""Many GoalNav2D episodes stepped in lock-step with numpy (see :mod:`policies.envs.lockstep`)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from policies.envs import task
from policies.envs.lockstep import LockStep, StepResult
from policies.envs.task import SPEC, TaskSpec, Variant

__all__ = ["GoalNav2DVec", "StepResult"]

class GoalNav2DVec(LockStep):
    """Vectorised GoalNav2D: ``n`` episodes, one numpy array per quantity.

    ``max_steps`` truncates an episode: by default the training episode's limit (training, evaluation,
    rollouts of D, Figure 1). ``None`` never truncates: a study trial is as long as the study says, and the
    trial itself ends it (a 30 s trial at 20 Hz is 600 steps, three training episodes).
    """

    VARIANTS: ClassVar[tuple[str, ...]] = task.VARIANTS
    DEFAULT_SPEC: ClassVar[TaskSpec] = SPEC
    variant: Variant
    spec: TaskSpec
    ROWS: ClassVar[tuple[str, ...]] = ("pos", "goal", "t", "done", "at_goal", "success", "path_length")
    PADDED: ClassVar[dict[str, Any]] = {"subgoals": np.nan, "has_subgoal": False, "reached": True}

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

    def state(self) -> np.ndarray:
        """The observation in float64 (the projection's queries and W's steps use it uncast)."""
        return np.concatenate([self.pos, self.goal], axis=1)

    def obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.goal], axis=1).astype(np.float32)

    def resume(self, states: np.ndarray) -> None:
        """Continue a one-episode env after its logged steps: ``states`` are their next states, in order.

        The robot is where the last one left it, every subgoal it came near is reached, and the goal counts as
        reached (with success if every subgoal was) when the last position is at it.
        """
        pts = np.vstack([self.pos[:1], np.asarray(states, float).reshape(-1, task.STATE_DIM)[:, :2]])
        near = task.reached(pts[1:, None, :], self.subgoals[0][None], self.spec.subgoal_tolerance)
        self.reached[0] = near.any(axis=0) | ~self.has_subgoal[0]
        self.path_length[0] = float(task.length(np.diff(pts, axis=0)).sum())
        self.pos[0] = pts[-1]
        self.t[0] = len(pts) - 1
        self.at_goal[0] = bool(task.reached(pts[-1], self.goal[0], self.spec.goal_tolerance))
        self.success[0] = self.at_goal[0] and bool(self.reached[0].all())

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

