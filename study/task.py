"""The task a study runs, seen from the study: rollouts to watch, a participant's D, controllers.

A participant's D is exactly the familiarisation rollouts they watched: episodes of the shipped
history, drawn by each rollout's seed. IODA projects onto that D. The detector is the shipped Deep
SVDD, fitted on the full history, of which the watched rollouts are a sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from policies.bundle import Bundle, load_bundle
from policies.controllers import Controller, make_controller
from policies.history import History
from policies.partition import Partition
from policies.projection import Projector
from policies.tasks import Task
from study.definition import StudyDefinition


@dataclass(frozen=True)
class Outcome:
    """Where the robot went in a prediction trial: every position from the start, k steps on."""

    path: np.ndarray

    @property
    def final(self) -> np.ndarray:
        return self.path[-1]


class StudyTask:
    """One policy variant's artefacts, shared read-only by every participant of a study, at the study's pace.

    ``task`` is the variant's task (its module, :mod:`policies.tasks`); ``spec`` is the task as the study runs it:
    the trained geometry, with the distance per tick of the study's pace (``StudyDefinition.step_length``).
    """

    def __init__(self, bundle: Bundle, partition: Partition, spec: Any = None) -> None:
        self.bundle = bundle
        self.task: Task = bundle.task
        self.partition = partition
        self.spec = spec if spec is not None else self.task.spec
        self._slices = bundle.history.episode_slices()
        self._episode_ids = np.array([int(bundle.history.episode[s.start]) for s in self._slices])
        self._lengths = np.array([s.stop - s.start for s in self._slices])

    @classmethod
    def load(cls, variant: str, user_axes: Sequence[str], step_length: float | None = None) -> StudyTask:
        bundle = _bundle(variant)
        task = bundle.task
        spec = task.spec if step_length is None else task.spec_at(step_length)
        return cls(bundle, task.partition(user_axes), spec)

    @classmethod
    def of(cls, definition: StudyDefinition) -> StudyTask:
        """The task of a study: its policy variant, the participant's axes and its pace."""
        return cls.load(definition.policy_variant, definition.user_axes, definition.step_length)

    @property
    def playback_ticks(self) -> float:
        """Study ticks one recorded step of D lasts at the study's pace (D was recorded at the trained step)."""
        return float(self.task.trained_step / self.spec.max_step)

    @property
    def variant(self) -> str:
        return self.bundle.variant

    def episode_for(self, seed: int, min_steps: int = 1) -> int:
        """The shipped episode that familiarisation rollout ``seed`` shows, among those of ``min_steps`` or more."""
        eligible = self._episode_ids[self._lengths >= min_steps]
        if not len(eligible):
            raise ValueError(f"no rollout in the history is {min_steps} steps long")
        return int(eligible[np.random.default_rng(seed).integers(len(eligible))])

    def rollout(self, episode: int) -> np.ndarray:
        """The states of one shipped episode, plus its final state: (T+1, d)."""
        h = self.bundle.history
        s = self._slices[int(np.searchsorted(self._episode_ids, episode))]
        return np.vstack([h.states[s], h.next_states[s.stop - 1]])

    def seen_history(self, episodes: Sequence[int]) -> History:
        if not episodes:
            raise ValueError("a participant's history is empty: they have watched no rollout yet")
        return self.bundle.history.select(np.asarray(episodes))

    def controller(self, condition: str, episodes: Sequence[int]) -> Controller:
        """The condition's controller, projecting onto what this participant has seen."""
        seen = self.seen_history(episodes)
        # With each state's rollout: ioda-follow moves along the rollout it imagines.
        projector = Projector(seen.states, self.bundle.projection, episode=seen.episode)
        return make_controller(condition, self.bundle.actor, self.bundle.svdd, projector)

    def outcome(
        self,
        controller: Controller,
        start: Sequence[float],
        goal: Sequence[float],
        user_command: np.ndarray,
        steps: int,
    ) -> Outcome:
        """The true outcome of a prediction trial: ``steps`` ticks of u∘a from ``start``."""
        env = self.task.vector_env(self.bundle.variant, self.spec, max_steps=None)
        first, target, _ = self.task.layout_arrays(start, goal, [])
        obs = env.reset(first[None], target[None], novel=True)
        path = [env.pos[0].copy()]
        for _ in range(steps):
            a = controller.decide(obs).action
            obs = env.step(self.partition.combine(user_command[None, :], a)).obs
            path.append(env.pos[0].copy())
            env.done[:] = False  # the trial asks where the robot is after k steps, goal or not
        return Outcome(np.array(path))


@lru_cache(maxsize=4)
def _bundle(variant: str) -> Bundle:
    return load_bundle(variant)
