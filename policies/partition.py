"""Partitioned control: which action axes the user owns, and the disjoint combination u∘a."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

AXES: tuple[str, ...] = ("x", "y")
"""The 2-D goal-navigation task's axes, the default; another task's come from its module (``Task.axis_names``)."""


@dataclass(frozen=True)
class Partition:
    """The user owns ``user_axes`` of the task's ``axes``; the policy owns the rest (A_U ∩ A_R = {0})."""

    user_axes: tuple[str, ...] = ("x",)
    axes: tuple[str, ...] = AXES

    def __post_init__(self) -> None:
        unknown = [a for a in self.user_axes if a not in self.axes]
        if unknown or not self.user_axes or len(set(self.user_axes)) == len(self.axes):
            raise ValueError(f"user_axes must be a non-empty proper subset of {self.axes}, got {self.user_axes}")

    @classmethod
    def of(cls, axes: Sequence[str], task_axes: Sequence[str] = AXES) -> Partition:
        return cls(tuple(axes), tuple(task_axes))

    @property
    def user_mask(self) -> np.ndarray:
        return np.array([a in self.user_axes for a in self.axes])

    def combine(self, user: np.ndarray, policy: np.ndarray) -> np.ndarray:
        """u∘a: the user's value on their axes, the policy's on the others. Works on (A,) or (n, A)."""
        return np.where(self.user_mask, user, policy)

    def user_part(self, command: np.ndarray) -> np.ndarray:
        """A full action vector from the user's axes only, zero elsewhere."""
        return np.where(self.user_mask, command, 0.0)
