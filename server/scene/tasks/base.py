"""The renderer interface: how a task is drawn in viser, for a participant's scene and the experimenter's console.

A renderer module (``server/scene/tasks/<task>.py``) defines ``RENDERER``, an instance of a :class:`TaskRenderer`
subclass named by its task's name. It is the only place that knows both a task and viser: the participant's scene
(``server.scene.participant``) and the console's viewers (``server.console``) draw through it, and never a task's
geometry themselves. A subclass that leaves out a member fails when it is defined, with one line naming it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Protocol

import numpy as np
import viser

from policies.tasks.base import check_interface, required


class SceneView(Protocol):
    """One layout drawn in a participant's scene, updated frame by frame."""

    def move(self, xy: Sequence[float], *, command: float | None = None, reached: Sequence[bool] = ()) -> None: ...

    def mark(self, name: str, xy: Sequence[float], color: tuple[int, int, int], text: str, label_dy: float) -> None: ...

    def path_line(self, name: str, path: np.ndarray, color: tuple[int, int, int]) -> None: ...


class ConsoleView(Protocol):
    """One layout drawn in a console viewer's scene: the participant's view, plus what only the experimenter sees."""

    def show(
        self,
        xy: Sequence[float],
        *,
        command: float | None,
        reached: Sequence[bool],
        imagined: Sequence[float] | None,
    ) -> None: ...

    def trail(self, path: np.ndarray, name: str = "replay_trail") -> None: ...

    def gap(self, index: int, before: Sequence[float], after: Sequence[float], missing: str) -> None: ...

    def prediction(self, clicked: Sequence[float] | None, outcome: Sequence[float] | None) -> None: ...


class TaskRenderer:
    """A task's drawing. Subclasses set ``task`` and ``frame_half`` and implement every ``@required`` method."""

    task: ClassVar[str]
    """The task's name (``policies.tasks``), which the registry looks the renderer up by."""
    frame_half: ClassVar[float]
    """Half the width of the square the top-down camera frames."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        check_interface(cls, TaskRenderer, "renderer")

    @required
    def scene(
        self,
        client: viser.ClientHandle,
        start: Sequence[float],
        goal: Sequence[float],
        subgoals: Sequence[Sequence[float]] = (),
        *,
        trail: bool = True,
        words: tuple[str, str] = ("checkpoint", "goal"),
        path: np.ndarray | None = None,
        reached: Sequence[bool] = (),
    ) -> SceneView:
        """A layout in a participant's scene; ``path`` (start, then every position so far) resumes a trial."""
        raise NotImplementedError

    @required
    def console_view(
        self,
        client: viser.ClientHandle,
        start: Sequence[float],
        goal: Sequence[float],
        subgoals: Sequence[Sequence[float]],
        words: tuple[str, str],
        *,
        trail: bool,
        path: np.ndarray | None = None,
    ) -> ConsoleView:
        raise NotImplementedError

    @required
    def describe_command(self, value: float) -> str:
        """What the participant's control does, in words (a prediction trial tells them)."""
        raise NotImplementedError

    @required
    def watch_line(self, words: tuple[str, str]) -> str:
        """The panel's line while a familiarisation rollout plays."""
        raise NotImplementedError

    @required
    def task_line(self, words: tuple[str, str], has_subgoals: bool) -> str:
        """What a teleop trial asks of the participant."""
        raise NotImplementedError

    @required
    def steering_line(self) -> str:
        """How the participant steers, and what the robot does by itself."""
        raise NotImplementedError

    @required
    def reached(self, path: np.ndarray, subgoals: Sequence[Sequence[float]]) -> list[bool]:
        """Which subgoals a drawn path has reached (the console draws them from the log, without the env)."""
        raise NotImplementedError
