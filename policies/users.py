"""Scripted users: the paper's simulated user and its noisy and delayed variants.

The paper's user is an x-position controller: it drives its axis to each subgoal's coordinate in
turn, then to the primary goal's. Here it drives whichever axes it owns (the partition), so the
same user works for any split. Everything is batched over episodes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from policies.envs.task import SPEC, TaskSpec


@dataclass(frozen=True)
class UserConfig:
    gain: float = 1.0
    """Proportional gain on the remaining distance, in steps: 1.0 lands on the target without overshoot."""
    tremor_std: float = 0.0
    """Gaussian tremor added to the command, in action units."""
    lag_steps: int = 0
    """Reaction lag: the user acts on what they saw this many ticks ago."""
    keys: bool = False
    """Bang-bang keys, as a person on a keyboard steers: full left, nothing or full right on each axis."""
    dead_band: float = 0.05
    """With ``keys``: no key is pressed while the remaining distance is within this (metres)."""
    habit: str = ""
    """How the user means to use their axes, where a task knows more than one way ("" is the task's usual one;
    plant watering: ``along``, Sally's, who pours over the flowers while she expects the arm to carry the can)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.lag_steps < 0 or self.dead_band < 0 or self.tremor_std < 0:
            raise ValueError("a user's lag, dead band and tremor cannot be negative")

    @staticmethod
    def lag_for(reaction_ms: float, control_hz: float) -> int:
        """A reaction time in milliseconds as whole control ticks (300 ms at 20 Hz: 6 ticks)."""
        return max(0, round(reaction_ms * control_hz / 1000.0))


def current_targets(pos: np.ndarray, goal: np.ndarray, subgoals: np.ndarray, reached: np.ndarray) -> np.ndarray:
    """The next unreached subgoal of each episode, in order, else its goal. Shapes (n,2),(n,2),(n,K,2),(n,K)."""
    if subgoals.shape[1] == 0:
        return goal.copy()
    pending = ~reached
    first = np.argmax(pending, axis=1)
    target = subgoals[np.arange(len(pos)), first]
    return np.where(pending.any(axis=1)[:, None], target, goal)


class ScriptedUser:
    """Position controller on the user's axes, with optional tremor, reaction lag and bang-bang keys (seeded).

    With ``keys`` the user presses a key while the target is farther than the dead band and releases it
    inside, acting on what they saw ``lag_steps`` ago: a lagging user overshoots, as people do.
    """

    def __init__(self, config: UserConfig = UserConfig(), spec: TaskSpec = SPEC) -> None:
        self.config = config
        self.spec = spec
        self.rng = np.random.default_rng(config.seed)
        self._seen: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=config.lag_steps + 1)

    def reset(self) -> None:
        self._seen.clear()

    def act(self, env: Any) -> np.ndarray:
        """The command for every episode of a goal-navigation vector env (the task interface's ``TaskUser``)."""
        return self.command(env.pos, env.goal, env.subgoals, env.reached)

    def command(self, pos: np.ndarray, goal: np.ndarray, subgoals: np.ndarray, reached: np.ndarray) -> np.ndarray:
        """A full (n, 2) action; the partition keeps only the user's axes."""
        self._seen.append((pos.copy(), current_targets(pos, goal, subgoals, reached)))
        seen_pos, target = self._seen[0]  # the oldest kept view: lag_steps ticks ago once the queue fills
        if self.config.keys:
            error = target - seen_pos
            return np.where(np.abs(error) > self.config.dead_band, np.sign(error), 0.0)
        u = self.config.gain * (target - seen_pos) / self.spec.max_step
        if self.config.tremor_std > 0:
            u = u + self.rng.normal(0.0, self.config.tremor_std, size=u.shape)
        return np.clip(u, -1.0, 1.0)
