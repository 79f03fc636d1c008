"""Task environments, registered with gymnasium on import.

The names exported here without a prefix are the 2-D goal-navigation task's (the paper's, the first one); the
plant-watering task's live in :mod:`policies.envs.watering` and its env modules. The rest of the platform reaches
either through its task module (:mod:`policies.tasks`), never through these names.
"""

from __future__ import annotations

import gymnasium as gym

from policies.envs.goal_nav import GoalNav2DEnv
from policies.envs.task import SPEC, STATE_DIM, VARIANTS, TaskSpec, Variant
from policies.envs.vector import GoalNav2DVec
from policies.envs.watering import SPEC as WATERING_SPEC

ENV_ID = "ioda/GoalNav2D-v0"
REGISTERED_IDS: tuple[str, ...] = (ENV_ID,)
"""The goal-navigation task's ids (their variants are :data:`VARIANTS`)."""
WATERING_ENV_ID = "ioda/PlantWatering-v0"

for _id, _entry, _steps in (
    (ENV_ID, "policies.envs.goal_nav:GoalNav2DEnv", SPEC.max_episode_steps),
    (WATERING_ENV_ID, "policies.envs.plant_watering:PlantWateringEnv", WATERING_SPEC.max_episode_steps),
):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, max_episode_steps=_steps)

__all__ = [
    "ENV_ID",
    "REGISTERED_IDS",
    "SPEC",
    "STATE_DIM",
    "VARIANTS",
    "WATERING_ENV_ID",
    "GoalNav2DEnv",
    "GoalNav2DVec",
    "TaskSpec",
    "Variant",
]
