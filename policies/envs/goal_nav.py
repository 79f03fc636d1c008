"""``ioda/GoalNav2D-v0``: the paper's 2-D goal navigation task as a gymnasium env."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policies.envs import task
from policies.envs.task import SPEC, TaskSpec, Variant


class GoalNav2DEnv(gym.Env[np.ndarray, np.ndarray]):
    """A point robot drives to a goal inside a gray rectangular workspace.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: a velocity on (x, y), scaled by ``TaskSpec.max_step`` per step.

    ## Observation Space
    ``Box(-arena, arena, (4,), float32)``: ``[robot x, robot y, goal x, goal y]``.

    ## Rewards
    ``-||p_agent - p_goal||`` every step (the paper's reward), plus the variant's shaping:

    - ``exit-penalty``: leaving the workspace costs ``exit_penalty`` and ends a training episode,
      as in the authors' arm environment. The policy never learns anything outside.
    - ``return-first``: every step outside costs ``outside_penalty`` plus ``y_move_penalty * |a_y|``,
      and half the training starts lie outside, so the policy learns to return before going on.

    ## Episode end
    Terminated when the robot is within ``goal_tolerance`` of the goal (or, exit-penalty training
    only, when it leaves the workspace); truncated by the registered time limit.

    ## Reset options
    ``start`` (2,) and ``goal`` (2,) place the robot and goal anywhere. ``subgoals`` (K, 2) make
    it a *novel task*: exits never end the episode, and ``info`` tracks which subgoals have been
    reached; ``info["success"]`` is true when the goal is reached after every subgoal.

    ## Version History
    - v0: first version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, variant: Variant = "exit-penalty", task_spec: TaskSpec = SPEC) -> None:
        if variant not in task.VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(task.VARIANTS)}")
        self.variant: Variant = variant
        self.task_spec = task_spec
        a = task_spec.arena
        self.observation_space = spaces.Box(-a, a, shape=(task.STATE_DIM,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._pos = np.zeros(2)
        self._goal = np.zeros(2)
        self._subgoals = np.zeros((0, 2))
        self._reached = np.zeros(0, dtype=bool)
        self._novel = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        if "goal" in options:
            self._goal = _point(options["goal"], "goal")
        else:
            self._goal = task.sample_inside(rng, 1, self.task_spec)[0]
        if "start" in options:
            self._pos = _point(options["start"], "start")
        elif self.variant == "return-first" and rng.random() < self.task_spec.outside_start_fraction:
            self._pos = task.sample_outside(rng, 1, self.task_spec)[0]
        else:
            self._pos = task.sample_inside(rng, 1, self.task_spec)[0]
        sub = np.asarray(options.get("subgoals", np.zeros((0, 2))), dtype=np.float64).reshape(-1, 2)
        self._subgoals = sub
        self._reached = np.zeros(len(sub), dtype=bool)
        self._novel = bool(options.get("novel", len(sub) > 0))
        return self._get_obs(), self._get_info(success=False)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        act = np.asarray(action, dtype=np.float64)
        was_inside = task.inside(self._pos, self.task_spec)
        self._pos = task.move(self._pos, act, self.task_spec)
        r, left = task.reward(self._pos, self._goal, act, was_inside, self.variant, self.task_spec)
        if len(self._subgoals):
            self._reached |= task.reached(self._pos, self._subgoals, self.task_spec.subgoal_tolerance)
        at_goal = bool(task.reached(self._pos, self._goal, self.task_spec.goal_tolerance))
        exit_ends = self.variant == "exit-penalty" and not self._novel and bool(left)
        success = at_goal and bool(self._reached.all())
        return self._get_obs(), float(r), at_goal or exit_ends, False, self._get_info(success=success)

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([self._pos, self._goal]).astype(np.float32)

    def _get_info(self, *, success: bool) -> dict[str, Any]:
        return {
            "inside": bool(task.inside(self._pos, self.task_spec)),
            "subgoals_reached": self._reached.copy(),
            "success": success,
            "is_success": success,
        }


def _point(value: Any, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64).reshape(-1)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ValueError(f"reset option {name!r} must be two finite numbers, got {value!r}")
    return p
