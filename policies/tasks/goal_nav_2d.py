"""``goal-nav-2d``: the paper's 2-D goal navigation (Figure 1), declared for the platform.

A point robot drives to a goal inside the gray workspace [-1, 1]²; novel tasks add subgoals outside it. The
participant owns x (or y), the policy the other axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from policies.envs import ENV_ID, SPEC, VARIANTS, GoalNav2DVec
from policies.envs import task as nav
from policies.envs.lockstep import SPEC_LIMIT
from policies.failures import Tails, failures
from policies.layouts import Layouts, figure1_layouts
from policies.partition import Partition
from policies.projection import ProjectionConfig
from policies.tasks.base import Component, Loc, Measure, Plane, Task
from policies.users import ScriptedUser, UserConfig

GOAL_RELATIVE = ((1.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, -1.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
"""[x, y, gx, gy] -> [x - gx, y - gy, gx, gy]: d compares where the robot is *relative to its goal*."""
GOAL_WEIGHT = 0.5
"""Weight of the absolute goal in d, after standardising: it only breaks ties between similar offsets."""
PROJECTIONS: dict[str, ProjectionConfig] = {
    # The paper's d, as the authors' code computes it: plain L1 on the raw state, every coordinate in metres.
    "raw-l1": ProjectionConfig(metric="l1", standardise=False),
    "goal-relative": ProjectionConfig(
        metric="l1", weights=(1.0, 1.0, GOAL_WEIGHT, GOAL_WEIGHT), transform=GOAL_RELATIVE
    ),
}


def _interval(lo: float, hi: float) -> str:
    return f"[{lo:g}, {hi:g}]"


class GoalNav2D(Task):
    name: ClassVar[str] = "goal-nav-2d"
    env_id: ClassVar[str] = ENV_ID
    variants: ClassVar[tuple[str, ...]] = VARIANTS
    state: ClassVar[tuple[Component, ...]] = (
        Component("x", "m", "robot x"),
        Component("y", "m", "robot y"),
        Component("goal_x", "m", "goal x"),
        Component("goal_y", "m", "goal y"),
    )
    position: ClassVar[tuple[int, int]] = (0, 1)
    goal: ClassVar[tuple[int, int]] = (2, 3)
    start: ClassVar[tuple[int, ...]] = (0, 1)
    axes: ClassVar[tuple[Component, ...]] = (
        Component("x", "max_step per tick at 1", "velocity on x"),
        Component("y", "max_step per tick at 1", "velocity on y"),
    )
    participant_axes: ClassVar[tuple[str, ...]] = ("x", "y")
    default_user_axes: ClassVar[tuple[str, ...]] = ("x",)
    plane: ClassVar[Plane] = Plane(
        workspace=(SPEC.workspace_low, SPEC.workspace_high),
        arena=((-SPEC.arena, -SPEC.arena), (SPEC.arena, SPEC.arena)),
        goal_radius=SPEC.goal_tolerance,
        subgoal_radius=SPEC.subgoal_tolerance,
        axis_labels=("x (participant)", "y (policy)"),
        subgoal_label="subgoal (outside the workspace)",
        click_bound=2 * SPEC.arena,
    )
    projections: ClassVar[dict[str, ProjectionConfig]] = PROJECTIONS
    default_projection: ClassVar[str] = "raw-l1"
    """The paper's: goal-relative was not better across seeds and subgoal distances (README, Figure 1)."""
    measures: ClassVar[dict[str, Measure]] = {}
    trained_step: ClassVar[float] = SPEC.max_step
    step_bounds: ClassVar[tuple[float, float]] = (0.005, 0.1)
    """Below, the robot crawls; above, it jumps (the policy and the detector saw 0.05)."""
    spec: ClassVar[nav.TaskSpec] = SPEC

    def spec_at(self, step_length: float) -> nav.TaskSpec:
        return SPEC if step_length == SPEC.max_step else replace(SPEC, max_step=step_length)

    def vector_env(self, variant: str, spec: Any = None, *, max_steps: int | None = SPEC_LIMIT) -> GoalNav2DVec:
        return GoalNav2DVec(variant, spec or SPEC, max_steps=max_steps)  # type: ignore[arg-type]

    def autonomous_tasks(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        starts = nav.sample_inside(rng, n)
        return starts, nav.sample_inside(rng, n)

    def novel_layouts(self, n: int, seed: int, **options: Any) -> Layouts:
        """Figure 1's: ``beyond=(min, max)`` metres past the workspace edge for the one subgoal."""
        return figure1_layouts(n, seed=seed, **options)

    def scripted_user(self, config: UserConfig = UserConfig(), spec: Any = None) -> ScriptedUser:
        return ScriptedUser(config, spec or SPEC)

    def move(self, positions: np.ndarray, actions: np.ndarray, spec: Any = None) -> np.ndarray:
        return nav.move(positions, actions, spec or SPEC)

    def layout_problems(
        self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]], *, practice: bool
    ) -> list[tuple[Loc, str]]:
        problems: list[tuple[Loc, str]] = []
        for loc, point, inside in (
            (("start",), start, practice),
            (("goal",), goal, True),
            *((("subgoals", i), sg, practice) for i, sg in enumerate(subgoals)),
        ):
            found = self._point_problems(loc, point, inside)
            problems += found
        return problems

    @staticmethod
    def _point_problems(loc: Loc, point: Sequence[float], inside: bool) -> list[tuple[Loc, str]]:
        if len(point) != 2:
            return [(loc, f"must be a point [x, y], got {list(point)!r}")]
        a = SPEC.arena
        out = [((*loc, i), f"must lie within the arena {_interval(-a, a)}, got {v:g}") for i, v in enumerate(point)
               if abs(v) > a]
        lo, hi = SPEC.workspace_low[0], SPEC.workspace_high[0]
        if not out and inside and max(abs(point[0]), abs(point[1])) > hi:
            out.append((loc, f"must lie inside the workspace {_interval(lo, hi)}^2, got {list(point)}"))
        return out

    def layout_arrays(
        self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.asarray(start, float), np.asarray(goal, float), np.asarray(subgoals, float).reshape(-1, 2)

    def at_goal(self, states: np.ndarray, spec: Any = None) -> np.ndarray:
        s = np.asarray(states)
        return nav.reached(s[..., :2], s[..., 2:4], (spec or SPEC).goal_tolerance)

    def success_step(
        self, states: np.ndarray, start: np.ndarray, goal: np.ndarray, subgoals: np.ndarray, spec: Any = None
    ) -> int | None:
        """The first position at the goal once every subgoal has been reached (in any order), else None."""
        spec = spec or SPEC
        pos = np.asarray(states, float).reshape(-1, len(self.state))[:, :2]
        if len(pos) == 0:
            return None
        ready = 0
        for sg in np.asarray(subgoals, float).reshape(-1, 2):
            hits = np.flatnonzero(nav.reached(pos, sg, spec.subgoal_tolerance))
            if len(hits) == 0:
                return None
            ready = max(ready, int(hits[0]))
        near = nav.reached(pos, np.asarray(goal, float), spec.goal_tolerance)
        at_goal = np.flatnonzero(near & (np.arange(len(pos)) >= ready))
        return int(at_goal[0]) if len(at_goal) else None

    def trial_measures(self, states: np.ndarray, subgoals: np.ndarray, spec: Any = None) -> dict[str, float]:
        return {}

    def episode_measures(self, env: Any) -> dict[str, Any]:
        return {}

    def ood_queries(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """States beside the workspace (x beyond its edge), so every decision projects."""
        x = rng.choice([-1.0, 1.0], size=n) * rng.uniform(1.1, 1.6, size=n)
        return np.column_stack([x, rng.uniform(-0.9, 0.9, n), rng.uniform(-0.9, 0.9, (n, 2))])

    def failures(self, env: Any, tails: Tails, partition: Partition) -> dict[str, int]:
        return failures(env, tails, partition)


TASK = GoalNav2D()
