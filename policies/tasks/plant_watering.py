"""``plant-watering``: a robot arm carries a watering can across a table; the participant tilts the can.

The paper's motivating example: the policy carries the can to its goal, the participant owns the wrist's tilt and
waters the flower pots on the way. A ``spill-stop`` policy was trained to stop translating while the can is tilted
past its pouring angle (and to right it first); ``upright-only`` never saw a tilted can. The arm is a Franka Panda
(:mod:`policies.kinematics`); the dynamics stay planar (:mod:`policies.envs.watering`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from policies.envs import WATERING_ENV_ID
from policies.envs import watering as w
from policies.envs.lockstep import SPEC_LIMIT
from policies.envs.task import length
from policies.envs.watering import SPEC, WateringSpec
from policies.envs.watering_vector import PlantWateringVec
from policies.layouts import Layouts
from policies.projection import ProjectionConfig
from policies.tasks.base import FULL, Component, Loc, Measure, Plane, Task
from policies.users import UserConfig
from policies.watering_layouts import watering_layouts
from policies.watering_user import WateringUser

GOAL_RELATIVE = tuple(
    tuple(row)
    for row in np.array(
        [[1, 0, 0, -1, 0], [0, 1, 0, 0, -1], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], dtype=float
    )
)
"""[x, y, θ, gx, gy] -> [x - gx, y - gy, θ, gx, gy]."""
PROJECTIONS: dict[str, ProjectionConfig] = {
    # The paper's d: plain L1 on the raw state (metres, and radians for the tilt), nothing rescaled.
    "raw-l1": ProjectionConfig(metric="l1", standardise=False),
    "goal-relative": ProjectionConfig(metric="l1", weights=(1.0, 1.0, 1.0, 0.5, 0.5), transform=GOAL_RELATIVE),
}
LITRES = (0.0, 2.0)
"""A pot's target volume must lie in (0, 2] litres."""


def _spout_area(spec: WateringSpec) -> tuple[np.ndarray, np.ndarray]:
    """Where the spout can be: the reachable table area, moved by the spout's offset."""
    return spec.low + spec.spout_offset, spec.high + spec.spout_offset


def _pots(subgoals: np.ndarray, spec: WateringSpec) -> np.ndarray:
    """A layout's pots as (K, 3) ``[x, y, litres]`` (none: (0, 3))."""
    pots = np.asarray(subgoals, float)
    return w.pots_of(pots.reshape(-1, pots.shape[-1]) if pots.size else np.zeros((0, 3)), spec)


def _box(lo: np.ndarray, hi: np.ndarray) -> str:
    return f"x {lo[0]:g} to {hi[0]:g} m, y {lo[1]:g} to {hi[1]:g} m"


class PlantWatering(Task):
    name: ClassVar[str] = "plant-watering"
    env_id: ClassVar[str] = WATERING_ENV_ID
    variants: ClassVar[tuple[str, ...]] = w.VARIANTS
    state: ClassVar[tuple[Component, ...]] = (
        Component("x", "m", "end-effector x (from the arm's base)"),
        Component("y", "m", "end-effector y"),
        Component("tilt", "rad", "wrist tilt θ (0 = upright)"),
        Component("goal_x", "m", "goal x"),
        Component("goal_y", "m", "goal y"),
    )
    position: ClassVar[tuple[int, int]] = (0, 1)
    goal: ClassVar[tuple[int, int]] = (3, 4)
    start: ClassVar[tuple[int, ...]] = (0, 1, 2)
    axes: ClassVar[tuple[Component, ...]] = (
        Component("x", "max_step per tick at 1", "end-effector velocity on x (the planar command: the unit disc)"),
        Component("y", "max_step per tick at 1", "end-effector velocity on y"),
        Component("tilt", "max_tilt_step per tick at 1", "the wrist's tilt rate"),
    )
    participant_axes: ClassVar[tuple[str, ...]] = ("tilt",)
    default_user_axes: ClassVar[tuple[str, ...]] = ("tilt",)
    plane: ClassVar[Plane] = Plane(
        workspace=(tuple(_spout_area(SPEC)[0]), tuple(_spout_area(SPEC)[1])),  # type: ignore[arg-type]
        arena=(tuple(_spout_area(SPEC)[0]), tuple(_spout_area(SPEC)[1])),  # type: ignore[arg-type]
        goal_radius=SPEC.goal_tolerance,
        subgoal_radius=SPEC.pot_radius,
        axis_labels=("x (m): the spout, the policy's", "y (m)"),
        subgoal_label="flower pot",
        workspace_label="where the spout reaches",
        click_bound=2.0,
    )
    projections: ClassVar[dict[str, ProjectionConfig]] = PROJECTIONS
    default_projection: ClassVar[str] = "raw-l1"
    measures: ClassVar[dict[str, Measure]] = {
        "water_per_pot_l": Measure(
            "water per pot",
            "L",
            "higher",
            "mean over the trial's flower pots of the litres poured while the spout was over the pot "
            "(recomputed from the logged tilt and positions)",
        ),
        "pots_watered_rate": Measure(
            "pots watered",
            "share of pots (0-1)",
            "higher",
            "share of the trial's flower pots that got their target volume",
        ),
        "spilled_l": Measure(
            "water spilled", "L", "lower", "litres poured while the spout was over no flower pot, per trial"
        ),
    }
    trained_step: ClassVar[float] = SPEC.max_step
    step_bounds: ClassVar[tuple[float, float]] = (0.002, 0.025)
    """Below, the arm crawls; above, it jumps (the policy and the detector saw 0.0125)."""
    spec: ClassVar[WateringSpec] = SPEC

    def spec_at(self, step_length: float) -> WateringSpec:
        """The task slowed (or sped up) as a whole: tilt rate and flow per tick scale with the arm's step, so the
        policy's paths, the pours and the volumes are those of the trained pace, in smaller ticks."""
        if step_length == SPEC.max_step:
            return SPEC
        r = step_length / SPEC.max_step
        return replace(SPEC, max_step=step_length, max_tilt_step=SPEC.max_tilt_step * r, max_flow=SPEC.max_flow * r)

    def vector_env(self, variant: str, spec: Any = None, *, max_steps: int | None = SPEC_LIMIT) -> PlantWateringVec:
        return PlantWateringVec(variant, spec or SPEC, max_steps=max_steps)  # type: ignore[arg-type]

    def autonomous_tasks(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Upright starts and goals anywhere on the table: the can carried as the user watches it."""
        starts = w.sample_positions(rng, n)
        return np.column_stack([starts, np.zeros(n)]), w.sample_positions(rng, n)

    def novel_layouts(self, n: int, seed: int, **options: Any) -> Layouts:
        """Pots on the spout's way from start to goal (``pots``, ``jitter``, ``offset``: see ``watering_layouts``)."""
        return watering_layouts(n, seed, **options)

    def scripted_user(self, config: UserConfig = UserConfig(), spec: Any = None) -> WateringUser:
        return WateringUser(config, spec or SPEC)

    def move(self, positions: np.ndarray, actions: np.ndarray, spec: Any = None) -> np.ndarray:
        return w.move(positions, actions, spec or SPEC)

    def trace(self, positions: np.ndarray) -> np.ndarray:
        """The spout: where the water falls, and what the pots are placed for."""
        return w.spout(np.asarray(positions, float))

    def layout_problems(
        self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]], *, practice: bool
    ) -> list[tuple[Loc, str]]:
        table = (SPEC.low, SPEC.high)
        problems: list[tuple[Loc, str]] = []
        if len(start) not in (2, 3):
            problems.append((("start",), f"must be [x, y] or [x, y, tilt], got {list(start)!r}"))
        else:
            problems += self._inside(("start",), start[:2], *table, "the reachable table area")
            if len(start) == 3 and not 0.0 <= start[2] <= SPEC.max_tilt:
                problems.append((("start", 2), f"a tilt must lie in [0, {SPEC.max_tilt:g}] rad, got {start[2]:g}"))
            elif practice and len(start) == 3 and start[2] != 0.0:
                problems.append((("start", 2), "the practice try starts upright (tilt 0), as the watched carries do"))
        if len(goal) != 2:
            problems.append((("goal",), f"must be a point [x, y], got {list(goal)!r}"))
        else:
            problems += self._inside(("goal",), goal, *table, "the reachable table area")
        for i, pot in enumerate(subgoals):
            if len(pot) not in (2, 3):
                problems.append((("subgoals", i), f"a flower pot is [x, y] or [x, y, litres], got {list(pot)!r}"))
                continue
            problems += self._inside(("subgoals", i), pot[:2], *_spout_area(SPEC), "the spout's reach")
            if len(pot) == 3 and not LITRES[0] < pot[2] <= LITRES[1]:
                problems.append((("subgoals", i, 2), f"a target volume must lie in (0, 2] litres, got {pot[2]:g}"))
        return problems

    @staticmethod
    def _inside(loc: Loc, xy: Sequence[float], lo: np.ndarray, hi: np.ndarray, what: str) -> list[tuple[Loc, str]]:
        return [
            ((*loc, i), f"must lie in {what} ({_box(lo, hi)}), got {v:g}")
            for i, v in enumerate(xy)
            if not lo[i] - 1e-9 <= v <= hi[i] + 1e-9
        ]

    def layout_arrays(
        self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.asarray(start, float)
        full = s if len(s) == 3 else np.array([*s, 0.0])
        pots = np.array([list(p) if len(p) == 3 else [*p, SPEC.target_volume] for p in subgoals], float)
        return full, np.asarray(goal, float), pots.reshape(-1, 3)

    def at_goal(self, states: np.ndarray, spec: Any = None) -> np.ndarray:
        s = np.asarray(states)
        return length(s[..., :2] - s[..., 3:5]) <= (spec or SPEC).goal_tolerance

    def success_step(
        self, states: np.ndarray, start: np.ndarray, goal: np.ndarray, subgoals: np.ndarray, spec: Any = None
    ) -> int | None:
        """The first step at the goal once every pot has had its volume, else None (the water poured again)."""
        spec = spec or SPEC
        states = np.asarray(states, float).reshape(-1, w.STATE_DIM)
        if len(states) == 0:
            return None
        full = self.subgoal_progress(states, subgoals, spec) >= FULL
        ready = 0
        if full.shape[1]:
            if not full[-1].all():
                return None
            ready = int(max(np.argmax(full[:, k]) for k in range(full.shape[1])))
        near = length(states[:, :2] - np.asarray(goal, float)) <= spec.goal_tolerance
        at_goal = np.flatnonzero(near & (np.arange(len(states)) >= ready))
        return int(at_goal[0]) if len(at_goal) else None

    def subgoal_progress(self, states: np.ndarray, subgoals: np.ndarray, spec: Any = None) -> np.ndarray:
        """Each pot's water against its target after each step (T, K), poured again from the logged states."""
        spec = spec or SPEC
        states = np.asarray(states, float).reshape(-1, w.STATE_DIM)
        pots = _pots(subgoals, spec)
        if not len(pots) or not len(states):
            return np.zeros((len(states), len(pots)))
        into, _ = w.pour(
            states[:, :2],
            states[:, 2],
            np.repeat(pots[None], len(states), 0),
            np.ones((len(states), len(pots)), bool),
            spec,
        )
        return np.clip(np.cumsum(into, axis=0) / pots[:, 2], 0.0, 1.0)

    def trial_measures(self, states: np.ndarray, subgoals: np.ndarray, spec: Any = None) -> dict[str, float]:
        spec = spec or SPEC
        pots = _pots(subgoals, spec)
        into, spilled = w.water(states, pots, spec)
        return {
            "water_per_pot_l": float(into.mean()) if len(pots) else float("nan"),
            "pots_watered_rate": float((into >= pots[:, 2] - 1e-9).mean()) if len(pots) else float("nan"),
            "spilled_l": spilled,
        }

    def episode_measures(self, env: Any) -> dict[str, Any]:
        """Water per pot (by pot, over every episode), pots watered and spilled, of a simulated batch."""
        has = env.has_subgoal
        delivered = np.where(has, env.delivered, np.nan)
        return {
            "water_per_pot_l": float(np.nanmean(delivered)) if has.any() else float("nan"),
            "water_by_pot_l": [float(np.nanmean(delivered[:, k])) for k in range(delivered.shape[1])],
            "pots_watered_rate": float(env.reached[has].mean()) if has.any() else float("nan"),
            "spilled_l": float(env.spilled.mean()),
        }

    def ood_queries(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Cans tilted past the pouring angle anywhere on the table: never carried so in D."""
        pos, goal = w.sample_positions(rng, n), w.sample_positions(rng, n)
        return np.column_stack([pos, rng.uniform(SPEC.pour_angle + 0.1, SPEC.max_tilt, n), goal])


TASK = PlantWatering()
