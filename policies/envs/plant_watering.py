"""``ioda/PlantWatering-v0``: a robot arm carries a watering can over a table, as a gymnasium env."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policies.envs import watering as w
from policies.envs.watering import SPEC, Variant, WateringSpec
from policies.envs.watering_vector import PlantWateringVec


class PlantWateringEnv(gym.Env[np.ndarray, np.ndarray]):
    """An arm on a table carries a watering can at a fixed height to a goal; novel tasks add flower pots to water.

    The dynamics are planar (the arm's joints follow from inverse kinematics only when it is drawn): the end
    effector moves on the table, clipped to the reachable area, and the wrist tilts the can. Past the pouring
    angle the can pours, more the more it is tilted; the water lands at the spout, a fixed offset ahead of the
    end effector. This env is a batch of one of :class:`~policies.envs.watering_vector.PlantWateringVec`, so
    both step the same arithmetic.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: the end effector's planar velocity (clipped to the unit disc, times
    ``WateringSpec.max_step`` per step) and the wrist's tilt rate (times ``max_tilt_step``).

    ## Observation Space
    ``Box(low, high, (5,), float32)``: ``[end-effector x, end-effector y, tilt θ, goal x, goal y]``, metres on the
    table (the arm's base at the origin) within the reachable area, θ in ``[0, max_tilt]`` radians.

    ## Rewards
    ``-||p_ee - p_goal||`` every step, plus the variant's shaping:

    - ``spill-stop``: while the can is tilted past the pouring angle, any translation costs ``move_penalty`` per
      unit of speed, and half the training starts hold a tilted can: the policy learns to stop and right the can
      before it goes on.
    - ``upright-only``: the can is always upright in training (the tilt action does nothing there), so the policy
      has never seen a tilted can.

    ## Episode end
    Terminated when the end effector is within ``goal_tolerance`` of the goal; truncated by the registered time
    limit.

    ## Reset options
    ``start`` (``[x, y]`` or ``[x, y, θ]``) and ``goal`` (``[x, y]``) place the arm and the goal; ``subgoals``
    (K, 2 or 3: ``[x, y]`` or ``[x, y, target litres]``) are the flower pots, which make it a *novel task*: the
    can tilts for every variant, ``info["water"]`` holds each pot's litres and ``info["spilled"]`` the rest, and
    ``info["success"]`` means every pot got its target volume, then the goal was reached.

    ## Version History
    - v0: first version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, variant: Variant = "spill-stop", task_spec: WateringSpec = SPEC) -> None:
        self._vec = PlantWateringVec(variant, task_spec, max_steps=None)  # the time limit is the registered one
        self.variant: Variant = variant
        self.task_spec = task_spec
        low = np.array([*task_spec.low, 0.0, *task_spec.low], dtype=np.float32)
        high = np.array([*task_spec.high, task_spec.max_tilt, *task_spec.high], dtype=np.float32)
        self.observation_space = spaces.Box(low, high, shape=(w.STATE_DIM,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(w.ACTION_DIM,), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        if "goal" in options:
            goal = _values(options["goal"], "goal", (2,))
        else:
            goal = w.sample_positions(rng, 1, self.task_spec)[0]
        if "start" in options:
            start = _values(options["start"], "start", (2, 3))
        else:
            tilt = w.training_tilts(rng, 1, self.variant, self.task_spec)
            start = np.concatenate([w.sample_positions(rng, 1, self.task_spec)[0], tilt])
        pots = np.asarray(options.get("subgoals", np.zeros((0, 3))), dtype=np.float64)
        if pots.size == 0:
            pots = np.zeros((0, 3))
        elif pots.ndim != 2 or pots.shape[1] not in (2, 3):
            raise ValueError(f"reset option 'subgoals' must be pots [x, y] or [x, y, litres], got {pots.tolist()!r}")
        obs = self._vec.reset(start[None], goal[None], pots[None], novel=bool(options.get("novel", len(pots) > 0)))
        return obs[0], self._get_info(success=False)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        vec = self._vec
        vec.done[:] = False  # one episode: gymnasium's time limit ends it, not the lock-step freeze
        res = vec.step(np.asarray(action, dtype=np.float64)[None])
        info = self._get_info(success=bool(vec.success[0]))
        return res.obs[0], float(res.reward[0]), bool(res.terminated[0]), False, info

    def _get_info(self, *, success: bool) -> dict[str, Any]:
        vec = self._vec
        return {
            "water": vec.delivered[0].copy(),
            "pots_watered": vec.reached[0].copy(),
            "spilled": float(vec.spilled[0]),
            "pouring": bool(w.flow(vec.theta[0], self.task_spec) > 0),
            "success": success,
            "is_success": success,
        }


def _values(value: Any, name: str, sizes: tuple[int, ...]) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64).reshape(-1)
    if p.shape[0] not in sizes or not np.all(np.isfinite(p)):
        want = " or ".join(str(s) for s in sizes)
        raise ValueError(f"reset option {name!r} must be {want} finite numbers, got {value!r}")
    return p
