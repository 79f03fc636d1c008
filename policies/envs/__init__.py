"""Task environments, registered with gymnasium on import."""

from __future__ import annotations

import gymnasium as gym

from policies.envs.goal_nav import GoalNav2DEnv
from policies.envs.task import SPEC, STATE_DIM, VARIANTS, TaskSpec, Variant
from policies.envs.vector import GoalNav2DVec

ENV_ID = "ioda/GoalNav2D-v0"
REGISTERED_IDS: tuple[str, ...] = (ENV_ID,)

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="policies.envs.goal_nav:GoalNav2DEnv",
        max_episode_steps=SPEC.max_episode_steps,
    )

__all__ = [
    "ENV_ID",
    "REGISTERED_IDS",
    "SPEC",
    "STATE_DIM",
    "VARIANTS",
    "GoalNav2DEnv",
    "GoalNav2DVec",
    "TaskSpec",
    "Variant",
]
