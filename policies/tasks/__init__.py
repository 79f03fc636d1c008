"""The task registry: a study's ``task:`` names a task module, and every part of the platform asks it, never a task.

The shipped tasks are ``goal-nav-2d`` (the paper's 2-D navigation) and ``plant-watering`` (an arm waters flower
pots). A researcher's own task is a module that defines ``TASK`` (a :class:`~policies.tasks.base.Task`), named in
``IODA_TASKS`` (comma-separated module paths) or passed to :func:`register_module`. Every module is imported when
this package is, so one that does not satisfy the interface fails at once, with one line naming what is missing.
The scene renderer of a task, the other half of the bundle, is looked up by the same name in
``server.scene.tasks`` (the only place that knows both the task and viser).
"""

from __future__ import annotations

import importlib
import os

from policies.tasks.base import Component, Measure, Plane, Task, TaskInterfaceError, TaskUser, required

BUILTIN = ("policies.tasks.goal_nav_2d", "policies.tasks.plant_watering")
DEFAULT_TASK = "goal-nav-2d"
"""The task of a study that names none (every study before tasks were plug-ins)."""
_TASKS: dict[str, Task] = {}
_MODULES: dict[str, str] = {}


def register(task: Task, module: str = "") -> Task:
    """Add a task; its name and its variants' names must be new (the artefacts are filed by variant)."""
    if not isinstance(task, Task):
        raise TaskInterfaceError(f"task module {module}: TASK is a {type(task).__name__}, not a policies.tasks.Task")
    known = _TASKS.get(task.name)
    if known is not None:
        if known is task:
            return task
        raise TaskInterfaceError(
            f"task module {module}: task {task.name!r} is already defined by {_MODULES[task.name]}"
        )
    clash = sorted(set(task.variants) & {v for t in _TASKS.values() for v in t.variants})
    if clash:
        raise TaskInterfaceError(f"task module {module}: variant {clash[0]!r} already belongs to another task")
    _TASKS[task.name] = task
    _MODULES[task.name] = module
    return task


def register_module(path: str) -> Task:
    """Import a task module and register its ``TASK``."""
    module = importlib.import_module(path)
    task = getattr(module, "TASK", None)
    if task is None:
        raise TaskInterfaceError(f"task module {path} defines no TASK (an instance of a policies.tasks.Task)")
    return register(task, path)


def task_named(name: str) -> Task:
    """The task a study's ``task:`` names; one line listing the tasks there are otherwise."""
    if name not in _TASKS:
        raise TaskInterfaceError(f"unknown task {name!r}; expected one of {', '.join(_TASKS)}")
    return _TASKS[name]


def task_of(variant: str) -> Task:
    """The task a training variant belongs to."""
    for task in _TASKS.values():
        if variant in task.variants:
            return task
    raise TaskInterfaceError(f"unknown variant {variant!r}; expected one of {', '.join(all_variants())}")


def names() -> tuple[str, ...]:
    return tuple(_TASKS)


def all_variants() -> tuple[str, ...]:
    return tuple(v for t in _TASKS.values() for v in t.variants)


def default_task() -> Task:
    return _TASKS[DEFAULT_TASK]


for _path in (*BUILTIN, *(p.strip() for p in os.environ.get("IODA_TASKS", "").split(",") if p.strip())):
    register_module(_path)

__all__ = [
    "BUILTIN",
    "DEFAULT_TASK",
    "Component",
    "Measure",
    "Plane",
    "Task",
    "TaskInterfaceError",
    "TaskUser",
    "all_variants",
    "default_task",
    "names",
    "register",
    "register_module",
    "required",
    "task_named",
    "task_of",
]
