"""A task module that does not satisfy the interface: importing it fails with one line naming what is missing."""

from __future__ import annotations

from typing import ClassVar

from policies.tasks import Task


class HalfATask(Task):
    name: ClassVar[str] = "half-a-task"
    variants: ClassVar[tuple[str, ...]] = ("half",)


TASK = HalfATask()
