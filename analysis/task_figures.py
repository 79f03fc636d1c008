"""Each task's result figure, like the paper's Figure 1 (``ioda figure --task TASK``): a task's name -> the function
that draws it. A figure is specific to its task (its conditions, its layouts, what it plots), as a renderer is.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from policies.tasks import TaskInterfaceError

Result = tuple[dict[str, Any], list[str]]
Figure = Callable[..., Result]
"""``(out, episodes=, seed=, policy_seeds=) -> (the JSON it wrote, the lines to print)``."""


def _goal_nav(out: Path, episodes: int, seed: int, policy_seeds: Sequence[int] | None) -> Result:
    from analysis.figure1 import describe, figure1

    summary = figure1(out, episodes=episodes, seed=seed, policy_seeds=policy_seeds)
    return summary, describe(summary, out)


def _watering(out: Path, episodes: int, seed: int, policy_seeds: Sequence[int] | None) -> Result:
    from analysis.watering_figure import describe, watering_figure

    summary = watering_figure(out, episodes=episodes, seed=seed, policy_seeds=policy_seeds)
    return summary, describe(summary, out)


FIGURES: dict[str, Figure] = {"goal-nav-2d": _goal_nav, "plant-watering": _watering}


def figure_for(task: str) -> Figure:
    if task not in FIGURES:
        raise TaskInterfaceError(
            f"task {task!r} has no result figure (analysis/task_figures.py); these have: {', '.join(FIGURES)}"
        )
    return FIGURES[task]
