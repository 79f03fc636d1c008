"""How the console draws a study's task: through the task's scene renderer (:mod:`server.scene.tasks`), which provides
the console's view of a layout (the participant's view, plus the imagined state as a ghost, a prediction's click and
outcome, a gap in the log). The console itself knows no task's geometry.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

from policies.tasks import DEFAULT_TASK, task_named
from policies.tasks.base import FULL
from server.scene.tasks import ConsoleView, NoRenderer, TaskRenderer, renderer_for


def renderer(task: str | None) -> TaskRenderer | None:
    """The renderer of a study's task (the default task for a definition that no longer validates), or None."""
    try:
        return renderer_for(task or DEFAULT_TASK)
    except NoRenderer:
        return None


def view(
    client: viser.ClientHandle,
    task: str | None,
    start: Sequence[float],
    goal: Sequence[float],
    subgoals: Sequence[Sequence[float]],
    words: tuple[str, str],
    *,
    trail: bool,
    path: np.ndarray | None = None,
) -> ConsoleView | None:
    """The task's console view of a layout; None (and a line in the scene's panel) for a task it cannot draw."""
    try:
        found = renderer_for(task or DEFAULT_TASK)
    except NoRenderer as exc:
        client.scene.reset()
        client.gui.add_markdown(f"**Not drawn here:** {exc}.")
        return None
    return found.console_view(client, start, goal, subgoals, words, trail=trail, path=path)


def progress(
    task: str | None, states: np.ndarray, subgoals: Sequence[Sequence[float]], spec: Any = None
) -> tuple[list[bool], list[float]]:
    """Which subgoals a logged trial has reached by its last state, and how full each is (0-1), by the task."""
    found = task_named(task or DEFAULT_TASK)
    if not len(subgoals):
        return [], []
    if not len(states):
        return [False] * len(subgoals), [0.0] * len(subgoals)
    last = found.subgoal_progress(np.asarray(states, float), np.asarray(subgoals, float), spec)[-1]
    return [bool(f >= FULL) for f in last], [float(f) for f in last]
