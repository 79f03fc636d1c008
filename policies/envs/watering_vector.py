"""Many PlantWatering episodes stepped in lock-step with numpy (see :mod:`policies.envs.lockstep`).

The dynamics stay planar and vectorised: the arm's joints (``policies.kinematics``) are for drawing, never for a
step, so a 20 Hz round of every participant's trial costs what the 2-D task costs.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from policies.envs import watering as w
from policies.envs.lockstep import LockStep, StepResult
from policies.envs.task import length
from policies.envs.watering import SPEC, Variant, WateringSpec


class PlantWateringVec(LockStep):
    """Vectorised PlantWatering: ``n`` episodes; ``subgoals`` are the flower pots, (n, K, 3) ``[x, y, target L]``.

    ``delivered`` holds the litres each pot has had, ``reached`` whether it has its target, ``spilled`` the litres
    that fell elsewhere. ``max_steps`` as in :class:`~policies.envs.vector.GoalNav2DVec`.
    """

    ROWS: ClassVar[tuple[str, ...]] = (
        *("pos", "theta", "goal", "t", "done", "at_goal", "success", "path_length", "spilled"),
    )
    PADDED: ClassVar[dict[str, Any]] = {"subgoals": np.nan, "has_subgoal": False, "reached": True, "delivered": 0.0}
    CHANGING: ClassVar[tuple[str, ...]] = ("reached", "delivered")

    VARIANTS: ClassVar[tuple[str, ...]] = w.VARIANTS
    DEFAULT_SPEC: ClassVar[WateringSpec] = SPEC
    variant: Variant
    spec: WateringSpec

    def reset(
        self,
        starts: np.ndarray,
        goals: np.ndarray,
        subgoals: np.ndarray | None = None,
        *,
        novel: bool | None = None,
    ) -> np.ndarray:
        """Start ``len(starts)`` episodes; a start is ``[x, y]`` (upright) or ``[x, y, θ]``; pots ``[x, y(, L)]``."""
        starts = np.asarray(starts, dtype=np.float64)
        n = len(starts)
        self.pos = w.clip_to_table(starts[:, :2].copy(), self.spec)
        self.theta = np.clip(starts[:, 2], 0.0, self.spec.max_tilt) if starts.shape[1] > 2 else np.zeros(n)
        self.goal = w.clip_to_table(np.asarray(goals, dtype=np.float64), self.spec)
        pots = np.zeros((n, 0, 3)) if subgoals is None else w.pots_of(subgoals, self.spec)
        self.subgoals = pots
        self.has_subgoal = ~np.isnan(pots[..., 0])
        self.reached = ~self.has_subgoal
        self.delivered = np.zeros(pots.shape[:2])
        self.novel = pots.shape[1] > 0 if novel is None else novel
        self.t = np.zeros(n, dtype=np.int64)
        self.done = np.zeros(n, dtype=bool)
        self.at_goal = np.zeros(n, dtype=bool)
        self.success = np.zeros(n, dtype=bool)
        self.path_length = np.zeros(n)
        self.spilled = np.zeros(n)
        if self.variant == "upright-only" and not self.novel:
            self.theta[:] = 0.0  # it never sees a tilted can in training
        return self.obs()

    def state(self) -> np.ndarray:
        """The observation in float64 (the projection's queries and W's steps use it uncast)."""
        return np.concatenate([self.pos, self.theta[:, None], self.goal], axis=1)

    def obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.theta[:, None], self.goal], axis=1).astype(np.float32)

    def step(self, actions: np.ndarray) -> StepResult:
        active = ~self.done
        act = np.where(active[:, None], np.asarray(actions, dtype=np.float64), 0.0)
        before = self.theta
        new_pos = w.move(self.pos, act, self.spec)
        if self.variant == "upright-only" and not self.novel:
            self.theta = np.zeros_like(before)  # training: the can is always upright, whatever the action
        else:
            self.theta = np.where(active, w.tilt(before, act, self.spec), before)
        self.path_length += np.where(active, length(new_pos - self.pos), 0.0)
        self.pos = new_pos
        r = w.reward(self.pos, self.goal, act, before, self.variant, self.spec)
        if self.subgoals.shape[1] or self.novel:
            into, spilled = w.pour(self.pos, self.theta, self.subgoals, self.has_subgoal, self.spec)
            self.delivered += into * active[:, None]
            self.spilled += spilled * active
            self.reached |= (self.delivered >= self.subgoals[..., 2] - 1e-9) & self.has_subgoal
        at_goal = (length(self.pos - self.goal) <= self.spec.goal_tolerance) & active
        self.t += active
        limit = np.inf if self.max_steps is None else self.max_steps  # None: a study trial, which ends itself
        truncated = active & ~at_goal & (self.t >= limit)
        self.at_goal |= at_goal
        self.success |= at_goal & self.reached.all(axis=1)
        self.done |= at_goal | truncated
        return StepResult(self.obs(), np.where(active, r, 0.0), at_goal, truncated, active)

    def fill(self) -> np.ndarray:
        """Each pot's water against its target (0-1); an absent slot is full."""
        with np.errstate(invalid="ignore", divide="ignore"):
            share = self.delivered / self.subgoals[..., 2]
        return np.where(self.has_subgoal, np.clip(share, 0.0, 1.0), 1.0)

    def resume(self, states: np.ndarray) -> None:
        """Continue a one-episode env after its logged steps: ``states`` are their next states, in order.

        The water is poured again from the logged states (the env's own arithmetic), so every pot has what it had.
        """
        states = np.asarray(states, float).reshape(-1, w.STATE_DIM)
        pts = np.vstack([self.pos[:1], states[:, :2]])
        pots = self.subgoals[0][self.has_subgoal[0]]
        into, spilled = w.water(states, pots, self.spec)
        self.delivered[0, self.has_subgoal[0]] = into
        self.spilled[0] = spilled
        self.reached[0] = (self.delivered[0] >= self.subgoals[0, :, 2] - 1e-9) | ~self.has_subgoal[0]
        self.path_length[0] = float(length(np.diff(pts, axis=0)).sum())
        self.pos[0], self.theta[0] = pts[-1], states[-1, 2]
        self.t[0] = len(states)
        self.at_goal[0] = bool(length(pts[-1] - self.goal[0]) <= self.spec.goal_tolerance)
        self.success[0] = self.at_goal[0] and bool(self.reached[0].all())
