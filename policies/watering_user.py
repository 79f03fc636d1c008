"""The plant-watering task's scripted user: it owns the tilt and waters each flower pot in turn.

While the spout is over the next pot that still needs water, it tilts the can (towards full tilt) and holds it
there until the pot has its target volume; everywhere else (between pots, over a pot that has had enough, after the
last one) it rights the can. With the ``along`` habit it is the paper's Sally: once the spout reaches the first pot it
keeps pouring, expecting the arm to carry the can on over the others, and rights the can only when every pot has
its volume. Like the 2-D task's user it can lag (acting on what it saw ``lag_steps`` ago), tremble
and press keys (bang-bang on the tilt rate); everything is batched over episodes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from policies.envs import watering as w
from policies.envs.watering import ACTION_DIM, SPEC, WateringSpec
from policies.users import ScriptedUser, UserConfig

TILT = 2
"""The tilt's column in an action."""


def pending_pot(reached: np.ndarray) -> np.ndarray:
    """The first pot of each episode that has not had its volume (in the layout's order), -1 when none is left."""
    if reached.shape[1] == 0:
        return np.full(len(reached), -1)
    pending = ~reached
    return np.where(pending.any(axis=1), np.argmax(pending, axis=1), -1)


HABITS = ("", "along")
"""The ways of watering this user knows: each pot in turn (the default), or pouring along the way."""


class WateringUser(ScriptedUser):
    """Tilts over the next pot until it has its volume, rights the can everywhere else (seeded tremor, lag, keys).

    The 2-D task's user, on another axis: the same configuration, seeded noise and lag queue.
    """

    spec: WateringSpec

    def __init__(self, config: UserConfig = UserConfig(), spec: WateringSpec = SPEC) -> None:
        if config.habit not in HABITS:
            raise ValueError(f"unknown habit {config.habit!r} of the watering user; expected one of {HABITS}")
        super().__init__(config, spec)  # type: ignore[arg-type]
        self._started: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self._started = None

    def wants_to_pour(self, env: Any) -> np.ndarray:
        """Per episode: is the spout over the next pot that still needs water (``along``: has it been, and does a
        pot still need water)?"""
        nxt = pending_pot(env.reached)
        over = w.under_spout(env.pos, env.subgoals, env.has_subgoal, self.spec)
        here = (nxt >= 0) & (over == nxt)
        if self.config.habit != "along":
            return here
        if self._started is None or len(self._started) != len(here):
            self._started = np.zeros(len(here), dtype=bool)
        self._started |= here
        return self._started & (nxt >= 0)

    def act(self, env: Any) -> np.ndarray:
        """A full (n, 3) action; the partition keeps only the user's axes (the tilt)."""
        target = np.where(self.wants_to_pour(env), self.spec.max_tilt, 0.0)
        self._seen.append((env.theta.copy(), target))
        theta, target = self._seen[0]  # the oldest kept view: lag_steps ticks ago once the queue fills
        out = np.zeros((len(theta), ACTION_DIM))
        error = target - theta
        if self.config.keys:
            out[:, TILT] = np.where(np.abs(error) > self.config.dead_band, np.sign(error), 0.0)
            return out
        u = self.config.gain * error / self.spec.max_tilt_step
        if self.config.tremor_std > 0:
            u = u + self.rng.normal(0.0, self.config.tremor_std, size=u.shape)
        out[:, TILT] = np.clip(u, -1.0, 1.0)
        return out
