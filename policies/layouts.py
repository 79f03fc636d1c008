"""Novel-task layouts: a start and a goal inside the workspace, subgoals outside it.

Only *reachable* layouts are drawn. The user's axis and the policy's axis move at the same top
speed, so a subgoal (sx, sy) is reachable only if the user can bring x to sx before the policy's
y passes sy. A layout that breaks this fails in every condition and measures nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.envs.task import SPEC, TaskSpec


@dataclass(frozen=True)
class Layouts:
    starts: np.ndarray
    subgoals: np.ndarray
    """(n, K, 2)."""
    goals: np.ndarray

    def __len__(self) -> int:
        return len(self.starts)

    def row(self, i: int) -> dict[str, list[float] | list[list[float]]]:
        return {
            "start": self.starts[i].tolist(),
            "subgoals": self.subgoals[i].tolist(),
            "goal": self.goals[i].tolist(),
        }


def reachable(start: np.ndarray, subgoal: np.ndarray, margin: float, spec: TaskSpec = SPEC) -> bool:
    """The user's x gets to the subgoal at least ``margin`` earlier (in distance) than the policy's y could."""
    return bool(abs(subgoal[1] - start[1]) >= abs(subgoal[0] - start[0]) + margin)


def figure1_layouts(
    n: int, seed: int, beyond: tuple[float, float] = (0.2, 0.4), margin: float = 0.15, spec: TaskSpec = SPEC
) -> Layouts:
    """The paper's Figure 1 task: start low, one subgoal beside the workspace, goal high.

    The side is drawn at random; the subgoal lies ``beyond`` (min, max) past the workspace edge.
    Farther subgoals get starts nearer their side, or no layout would be reachable.
    """
    lo_b, hi_b = beyond
    if not 0 < lo_b <= hi_b <= spec.arena - spec.high[0]:
        raise ValueError(f"subgoal distance beyond the workspace must satisfy 0 < min <= max <= 1, got {beyond}")
    shift = lo_b - 0.2
    x_lo, x_hi = min(0.2 + max(shift, 0), 0.7), min(0.6 + max(shift, 0), spec.high[0] - spec.sample_margin)
    rng = np.random.default_rng(seed)
    starts, subs, goals = [], [], []
    while len(starts) < n:
        side = rng.choice([-1.0, 1.0])
        start = np.array([side * rng.uniform(x_lo, x_hi), rng.uniform(-0.9, -0.7)])
        goal = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.7, 0.9)])
        sx = side * (spec.high[0] + rng.uniform(lo_b, hi_b))
        lo = start[1] + abs(sx - start[0]) + margin
        hi = goal[1] - 0.25
        if lo >= hi:
            continue
        sub = np.array([sx, rng.uniform(lo, hi)])
        if not reachable(start, sub, margin, spec):
            continue
        starts.append(start)
        subs.append(sub[None, :])
        goals.append(goal)
    return Layouts(np.array(starts), np.array(subs), np.array(goals))
