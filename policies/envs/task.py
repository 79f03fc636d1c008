"""Geometry and dynamics of the 2-D goal-navigation task, shared by the single and vectorised envs.

Everything here works on arrays with a leading batch axis, so the gymnasium env (batch of one)
and the lock-step vector env run the very same arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

Variant = Literal["exit-penalty", "return-first"]
VARIANTS: tuple[Variant, ...] = ("exit-penalty", "return-first")


@dataclass(frozen=True)
class TaskSpec:
    """The fixed numbers of the task. Units are metres on the plane; one step is one control tick."""

    workspace_low: tuple[float, float] = (-1.0, -1.0)
    workspace_high: tuple[float, float] = (1.0, 1.0)
    arena: float = 2.0
    """Half-width of the square the robot can physically reach (it is clipped to it)."""
    max_step: float = 0.05
    """Distance covered per tick at full action on one axis."""
    goal_tolerance: float = 0.15
    subgoal_tolerance: float = 0.15
    sample_margin: float = 0.15
    """Goals and starts are sampled this far inside the workspace edge."""
    max_episode_steps: int = 200
    exit_penalty: float = 50.0
    """exit-penalty variant: one-off penalty when the robot leaves the workspace; the episode ends."""
    outside_penalty: float = 1.0
    """return-first variant: penalty per tick spent outside the workspace."""
    y_move_penalty: float = 2.0
    """return-first variant: penalty per unit of |a_y| while outside the workspace."""
    outside_start_fraction: float = 0.5
    """return-first variant: share of training starts drawn outside the workspace, so it learns to return."""

    @cached_property
    def low(self) -> np.ndarray:
        return np.asarray(self.workspace_low, dtype=np.float64)

    @cached_property
    def high(self) -> np.ndarray:
        return np.asarray(self.workspace_high, dtype=np.float64)


SPEC = TaskSpec()
STATE_DIM = 4
"""Observation layout: [robot x, robot y, goal x, goal y]."""


# The teleop loop steps one episode per participant 20 times a second, so these run on tiny arrays
# where numpy's per-call overhead dominates: the plain ufuncs below give the same bits as
# np.clip / np.linalg.norm / np.all at about half their cost.
def _clip(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.minimum(np.maximum(a, lo), hi)


def length(d: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis."""
    return np.sqrt(np.add.reduce(d * d, axis=-1))


def inside(pos: np.ndarray, spec: TaskSpec = SPEC) -> np.ndarray:
    """Whether each position (..., 2) lies inside the gray workspace."""
    return ((pos >= spec.low) & (pos <= spec.high)).all(axis=-1)


def move(pos: np.ndarray, action: np.ndarray, spec: TaskSpec = SPEC) -> np.ndarray:
    """T(s, a) for the robot part of the state: a velocity step, clipped to the arena."""
    step = _clip(action, -1.0, 1.0) * spec.max_step
    return _clip(pos + step, -spec.arena, spec.arena)


def reward(
    pos: np.ndarray,
    goal: np.ndarray,
    action: np.ndarray,
    was_inside: np.ndarray,
    variant: Variant,
    spec: TaskSpec = SPEC,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's -||p_agent - p_goal|| plus the variant's shaping.

    Returns (reward, left) where ``left`` marks an exit that ends an exit-penalty training episode.
    """
    r = -length(pos - goal)
    now_inside = inside(pos, spec)
    left = was_inside & ~now_inside
    if variant == "exit-penalty":
        r = r - spec.exit_penalty * left
    else:
        out = ~now_inside
        r = r - out * (spec.outside_penalty + spec.y_move_penalty * np.abs(_clip(action[..., 1], -1.0, 1.0)))
    return r, left


def sample_inside(rng: np.random.Generator, n: int, spec: TaskSpec = SPEC) -> np.ndarray:
    """Uniform points inside the workspace, ``sample_margin`` from its edge."""
    return rng.uniform(spec.low + spec.sample_margin, spec.high - spec.sample_margin, size=(n, 2))


def sample_outside(rng: np.random.Generator, n: int, spec: TaskSpec = SPEC) -> np.ndarray:
    """Uniform points in the arena but outside the workspace (rejection sampling)."""
    out = np.empty((0, 2))
    while len(out) < n:
        p = rng.uniform(-spec.arena, spec.arena, size=(2 * n, 2))
        out = np.concatenate([out, p[~inside(p, spec)]])
    return out[:n]


def reached(pos: np.ndarray, targets: np.ndarray, tolerance: float) -> np.ndarray:
    """Euclidean hit test of positions (..., 2) against targets (..., 2)."""
    return length(pos - targets) <= tolerance
