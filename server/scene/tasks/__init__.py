"""The renderer registry: a task's name -> its scene renderer (``server/scene/tasks/<task>.py``), the half of a
task that knows viser.

A task without a renderer runs headless (``ioda simulate-study``, ``ioda analyze``) but is not served: the platform
refuses it at start-up, and on a served platform's study upload, with one line (:class:`NoRenderer`). A researcher's
own renderer is a module that defines ``RENDERER`` (a :class:`TaskRenderer`), named in ``IODA_RENDERERS``
(comma-separated module paths) or passed to :func:`register_module`.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping

from policies.tasks import TaskInterfaceError, names
from server.scene.tasks.base import SCENE_LINES, ConsoleView, SceneView, TaskRenderer

BUILTIN = ("server.scene.tasks.goal_nav_2d", "server.scene.tasks.plant_watering")
_RENDERERS: dict[str, TaskRenderer] = {}


class NoRenderer(TaskInterfaceError):
    """A task the platform cannot draw, so cannot serve; one line naming it and what runs without a renderer."""


def register_module(path: str) -> TaskRenderer:
    """Import a renderer module and register its ``RENDERER`` under its task's name."""
    module = importlib.import_module(path)
    renderer = getattr(module, "RENDERER", None)
    if not isinstance(renderer, TaskRenderer):
        raise TaskInterfaceError(f"renderer module {path} defines no RENDERER (an instance of a TaskRenderer)")
    if renderer.task not in names():
        raise TaskInterfaceError(f"renderer module {path} draws {renderer.task!r}, which is no registered task")
    _RENDERERS[renderer.task] = renderer
    return renderer


def renderer_for(task: str) -> TaskRenderer:
    """The task's renderer; :class:`NoRenderer` when it has none (it can run headless only)."""
    if task not in _RENDERERS:
        raise NoRenderer(
            f"task {task!r} has no scene renderer (server/scene/tasks/), so the platform cannot serve it; "
            "it runs headless: ioda simulate-study, ioda analyze"
        )
    return _RENDERERS[task]


def scene_lines_of(task: str) -> Mapping[str, str]:
    """The page's lines above the scene for a study's task (the default ones for a task drawn by no renderer)."""
    found = _RENDERERS.get(task)
    return found.scene_lines if found is not None else SCENE_LINES


def served_tasks() -> tuple[str, ...]:
    return tuple(_RENDERERS)


for _path in (*BUILTIN, *(p.strip() for p in os.environ.get("IODA_RENDERERS", "").split(",") if p.strip())):
    register_module(_path)

__all__ = [
    "BUILTIN",
    "ConsoleView",
    "NoRenderer",
    "SceneView",
    "TaskRenderer",
    "register_module",
    "renderer_for",
    "scene_lines_of",
]
