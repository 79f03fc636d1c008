"""Geometry, dynamics and water of the plant-watering task, shared by the single and vectorised envs.

A robot arm on a table carries a watering can at a fixed height. The task lives on the table's plane: the end
effector's position (x, y, metres from the arm's base) and the wrist's tilt θ (radians, 0 = upright). The can pours
once θ passes the pouring angle, with a flow that grows with θ; the water falls at the spout, a fixed offset from the
end effector in the plane. Everything works on arrays with a leading batch axis, so the gymnasium env (a batch of
one) and the lock-step vector env run the very same arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from policies.envs.task import length

Variant = Literal["spill-stop", "upright-only"]
VARIANTS: tuple[Variant, ...] = ("spill-stop", "upright-only")
STATE_DIM = 5
"""Observation layout: [end-effector x, end-effector y, wrist tilt θ, goal x, goal y]."""
ACTION_DIM = 3
"""Action layout: [velocity x, velocity y, tilt rate], each in [-1, 1]."""


@dataclass(frozen=True)
class WateringSpec:
    """The fixed numbers of the task: metres on the table, radians, litres; one step is one control tick (20 Hz)."""

    table_low: tuple[float, float] = (0.40, -0.35)
    table_high: tuple[float, float] = (0.65, 0.35)
    """The reachable table area of the end effector (the arm's base at the origin): poses outside are clipped to it.
    The Panda reaches all of it at every tilt (``tests/policies/test_kinematics.py``)."""
    sample_margin: float = 0.03
    """Starts and goals are sampled this far inside the table area's edge."""
    max_step: float = 0.0125
    """End-effector distance per tick at full command (0.25 m/s at 20 Hz); the planar command is clipped to the
    unit disc, so the arm moves as fast in every direction and a good policy drives straight to its goal."""
    max_tilt_step: float = 0.1
    """Tilt per tick at full command (2 rad/s at 20 Hz)."""
    max_tilt: float = 1.0
    """The wrist tilts from upright (0) to this (57 degrees)."""
    pour_angle: float = 0.35
    """The can pours once the tilt passes this (20 degrees)."""
    max_flow: float = 0.05
    """Litres per tick at full tilt; the flow grows linearly from 0 at the pouring angle."""
    spout: tuple[float, float] = (-0.12, 0.0)
    """Where the water falls, from the end effector, on the table's plane: the spout points back towards the base,
    and the wrist tilts the fingers forward to pour (the posture the arm holds over the whole table area)."""
    pot_radius: float = 0.08
    """A flower pot catches the water while the spout is within this of its centre."""
    target_volume: float = 0.2
    """Litres a pot needs when its layout does not say."""
    goal_tolerance: float = 0.04
    max_episode_steps: int = 200
    move_penalty: float = 1.0
    """spill-stop variant: penalty per tick and unit of planar speed while the can is tilted past the pouring angle."""
    tilted_start_fraction: float = 0.5
    """spill-stop variant: share of training starts with a tilted can (uniform up to ``max_tilt``)."""

    @cached_property
    def low(self) -> np.ndarray:
        return np.asarray(self.table_low, dtype=np.float64)

    @cached_property
    def high(self) -> np.ndarray:
        return np.asarray(self.table_high, dtype=np.float64)

    @cached_property
    def spout_offset(self) -> np.ndarray:
        return np.asarray(self.spout, dtype=np.float64)


SPEC = WateringSpec()


def clip_to_table(pos: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """The nearest reachable position: unreachable poses are clipped to the reachable table area."""
    return np.minimum(np.maximum(pos, spec.low), spec.high)


def velocity(action: np.ndarray) -> np.ndarray:
    """The planar command clipped to the unit disc (per axis to [-1, 1] first)."""
    v = np.clip(action[..., :2], -1.0, 1.0)
    norm = length(v)[..., None]
    return np.where(norm > 1.0, v / np.maximum(norm, 1e-12), v)


def move(pos: np.ndarray, action: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """T(s, a) for the end effector: a velocity step, clipped to the reachable table area."""
    return clip_to_table(pos + velocity(action) * spec.max_step, spec)


def tilt(theta: np.ndarray, action: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """The wrist after one tick of tilt rate ``action[..., 2]``, within [0, max_tilt]."""
    return np.clip(theta + np.clip(action[..., 2], -1.0, 1.0) * spec.max_tilt_step, 0.0, spec.max_tilt)


def flow(theta: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """Litres poured in one tick at tilt ``theta``: none up to the pouring angle, then growing with the tilt."""
    share = (np.asarray(theta, float) - spec.pour_angle) / (spec.max_tilt - spec.pour_angle)
    return spec.max_flow * np.clip(share, 0.0, 1.0)


def spout(pos: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """Where the water falls for end-effector positions (..., 2)."""
    return pos + spec.spout_offset


def under_spout(pos: np.ndarray, pots: np.ndarray, has_pot: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """For positions (n, 2) and pots (n, K, 2+), the index of the pot the spout is over (the nearest), else -1."""
    if pots.shape[1] == 0:
        return np.full(len(pos), -1)
    d = length(spout(pos, spec)[:, None, :] - pots[..., :2])
    d = np.where(has_pot & (d <= spec.pot_radius), d, np.inf)
    return np.where(np.isfinite(d).any(axis=1), np.argmin(d, axis=1), -1)


def pour(
    pos: np.ndarray, theta: np.ndarray, pots: np.ndarray, has_pot: np.ndarray, spec: WateringSpec = SPEC
) -> tuple[np.ndarray, np.ndarray]:
    """One tick of water: (litres into each pot (n, K), litres spilled (n,)), the can at ``pos`` tilted ``theta``."""
    f = flow(theta, spec)
    into = np.zeros(pots.shape[:2])
    pot = under_spout(pos, pots, has_pot, spec)
    rows = np.flatnonzero(pot >= 0)
    into[rows, pot[rows]] = f[rows]
    return into, np.where(pot >= 0, 0.0, f)


def water(states: np.ndarray, pots: np.ndarray, spec: WateringSpec = SPEC) -> tuple[np.ndarray, float]:
    """The water of a logged trial: ``states`` (T, 5) after each step, ``pots`` (K, 3); (litres per pot, spilled).

    The same arithmetic as the env's step, so a trial's water is recomputed exactly from its log.
    """
    states = np.asarray(states, float).reshape(-1, STATE_DIM)
    pots = np.asarray(pots, float).reshape(1, -1, 3)
    has = np.ones(pots.shape[:2], dtype=bool)
    n = len(states)
    into, spilled = pour(states[:, :2], states[:, 2], np.repeat(pots, n, axis=0), np.repeat(has, n, axis=0), spec)
    return into.sum(axis=0), float(spilled.sum())


def reward(
    pos: np.ndarray,
    goal: np.ndarray,
    action: np.ndarray,
    theta_before: np.ndarray,
    variant: Variant,
    spec: WateringSpec,
) -> np.ndarray:
    """-||p_ee - p_goal||, and for spill-stop a penalty on any translation while the can was tilted past pouring."""
    r = -length(pos - goal)
    if variant == "spill-stop":
        r = r - spec.move_penalty * length(velocity(action)) * (theta_before > spec.pour_angle)
    return r


def sample_positions(rng: np.random.Generator, n: int, spec: WateringSpec = SPEC) -> np.ndarray:
    """Uniform end-effector positions in the table area, ``sample_margin`` from its edge."""
    return rng.uniform(spec.low + spec.sample_margin, spec.high - spec.sample_margin, size=(n, 2))


def training_tilts(rng: np.random.Generator, n: int, variant: Variant, spec: WateringSpec = SPEC) -> np.ndarray:
    """Starting tilts of training episodes: upright, except spill-stop's share of tilted cans."""
    if variant != "spill-stop":
        return np.zeros(n)
    tilted = rng.random(n) < spec.tilted_start_fraction
    return np.where(tilted, rng.uniform(0.0, spec.max_tilt, n), 0.0)


def pots_of(subgoals: np.ndarray, spec: WateringSpec = SPEC) -> np.ndarray:
    """Pots (..., K, 2 or 3) as (..., K, 3): [x, y, target litres], the spec's target where none is given."""
    subgoals = np.asarray(subgoals, float)
    if subgoals.shape[-1] == 3:
        return subgoals
    target = np.full((*subgoals.shape[:-1], 1), spec.target_volume)
    return np.concatenate([subgoals, np.where(np.isnan(subgoals[..., :1]), np.nan, target)], axis=-1)
