"""Partitioned control: which action axes the user owns, and the disjoint combination u∘a."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

AXES: tuple[str, ...] = ("x", "y")


@dataclass(frozen=True)
class Partition:
    """The user owns ``user_axes``; the policy owns the rest (A_U ∩ A_R = {0})."""

    user_axes: tuple[str, ...] = ("x",)

    def __post_init__(self) -> None:
        unknown = [a for a in self.user_axes if a not in AXES]
        if unknown or not self.user_axes or len(set(self.user_axes)) == len(AXES):
            raise ValueError(f"user_axes must be a non-empty proper subset of {AXES}, got {self.user_axes}")

    @classmethod
    def of(cls, axes: Sequence[str]) -> Partition:
        return cls(tuple(axes))

    @property
    def user_mask(self) -> np.ndarray:
        return np.array([a in self.user_axes for a in AXES])

    def combine(self, user: np.ndarray, policy: np.ndarray) -> np.ndarray:
        """u∘a: the user's value on their axes, the policy's on the others. Works on (2,) or (n, 2)."""
        return np.where(self.user_mask, user, policy)

    def user_part(self, command: np.ndarray) -> np.ndarray:
        """A full action vector from the user's axes only, zero elsewhere."""
        return np.where(self.user_mask, command, 0.0)
