"""The renderer interface: how a task is drawn in viser, for a participant's scene and the experimenter's console.

A renderer module (``server/scene/tasks/<task>.py``) defines ``RENDERER``, an instance of a :class:`TaskRenderer`
subclass named by its task's name. It is the only place that knows both a task and viser: the participant's scene
(``server.scene.participant``) and the console's viewers (``server.console``) draw through it, and never a task's
geometry themselves. A subclass that leaves out a member fails when it is defined, with one line naming it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Protocol

import numpy as np
import viser

from policies.tasks.base import check_interface, required
from server.scene.render import GOAL, LABEL_DY, PREDICTION, REACHED, TRAIL, camera_moved, label_sides, top_down


class SceneView(Protocol):
    """One layout drawn in a participant's scene, updated frame by frame."""

    def move(
        self,
        state: Sequence[float],
        *,
        command: float | None = None,
        reached: Sequence[bool] = (),
        fill: Sequence[float] = (),
    ) -> None:
        """One frame: ``state`` is the task's state (its position components first, as a layout's start is), the
        participant's ``command``, which subgoals are ``reached``, and how full each is (0-1) where that is a
        quantity (a pot's water)."""
        ...

    def mark(self, name: str, xy: Sequence[float], color: tuple[int, int, int], text: str, label_dy: float) -> None: ...

    def path_line(self, name: str, path: np.ndarray, color: tuple[int, int, int]) -> None: ...


class ConsoleView(Protocol):
    """One layout drawn in a console viewer's scene: the participant's view, plus what only the experimenter sees."""

    def show(
        self,
        state: Sequence[float],
        *,
        command: float | None,
        reached: Sequence[bool],
        imagined: Sequence[float] | None,
        fill: Sequence[float] = (),
    ) -> None:
        """The robot in ``state`` (the task's state, position first), and the ``imagined`` state, while OOD."""
        ...

    def trail(self, path: np.ndarray, name: str = "replay_trail") -> None: ...

    def gap(self, index: int, before: Sequence[float], after: Sequence[float], missing: str) -> None: ...

    def prediction(self, clicked: Sequence[float] | None, outcome: Sequence[float] | None) -> None: ...


SCENE_LINES: Mapping[str, str] = {
    "familiarisation": "Watch the robot drive to its {goal} on its own. You do not need to do anything.",
    "prediction": "Click in the scene where you think the robot will be. The panel tells you how you steer.",
    "practice": "A practice try: steer with the slider, the hold buttons or the J and L keys. It does not count.",
    "teleop": "Steer with the slider, the hold buttons or the J and L keys. The robot does the rest.",
}
"""The page's line above the scene in each scene phase (``{goal}`` and ``{subgoal}``: the study's words)."""


class ConsoleMarks:
    """What every task's console view draws alike over its scene (``self.scene``, a :class:`SceneView` with
    ``mark`` and ``path_line``): a replayed trail, a gap in the log, a prediction's click and outcome. A subclass
    says where a gap's label goes (:meth:`gap_label`)."""

    client: viser.ClientHandle
    scene: Any

    def gap_label(self, name: str, at: Sequence[float], text: str) -> None:
        raise NotImplementedError

    def trail(self, path: np.ndarray, name: str = "replay_trail") -> None:
        """The whole trail up to now as one line (a replay redraws it when scrubbed back)."""
        if len(path) >= 2:
            self.scene.path_line(name, np.asarray(path, float), TRAIL)

    def gap(self, index: int, before: Sequence[float], after: Sequence[float], missing: str) -> None:
        """A jump over missing steps: a line in the goal's colour, labelled with the steps that are missing."""
        pts = np.array([before[:2], after[:2]], float)
        self.scene.path_line(f"gap_{index}", pts, GOAL)
        with self.client.atomic():
            self.gap_label(f"/task/gap_{index}_at", pts.mean(axis=0), missing)

    def prediction(self, clicked: Sequence[float] | None, outcome: Sequence[float] | None) -> None:
        """A prediction's click and the true outcome, each labelled on the side away from the other."""
        if clicked is not None and outcome is not None:
            guess_dy, outcome_dy = label_sides(clicked, outcome)
            self.scene.mark("clicked", clicked, PREDICTION, "their guess", guess_dy)
            self.scene.mark("actual", outcome, REACHED, "where it went", outcome_dy)
        elif clicked is not None:
            self.scene.mark("clicked", clicked, PREDICTION, "their guess", LABEL_DY)


class TaskRenderer:
    """A task's drawing. Subclasses set ``task`` and ``frame_half`` and implement every ``@required`` method."""

    task: ClassVar[str]
    """The task's name (``policies.tasks``), which the registry looks the renderer up by."""
    frame_half: ClassVar[float]
    """Half the width of the square the top-down camera frames."""
    robot_word: ClassVar[str] = "robot"
    """What a prediction asks about ("where will the robot be")."""
    ground_word: ClassVar[str] = "ground"
    """What a prediction is clicked on."""
    control_labels: ClassVar[tuple[str, str, str]] = ("Your control", "◀ Hold to steer left", "Hold to steer right ▶")
    """The slider's label and the two hold buttons' (-1, then +1), for what the participant's control does."""
    scene_lines: ClassVar[Mapping[str, str]] = SCENE_LINES

    def frame(self, client: viser.ClientHandle) -> None:
        """Put the fixed camera in place (at the start, and whenever a drag, a key or a resize moved it)."""
        top_down(client, self.frame_half)

    def framed(self, client: viser.ClientHandle) -> bool:
        """Whether the camera is where :meth:`frame` puts it."""
        return not camera_moved(client, self.frame_half)

    def reached_note(self, words: tuple[str, str]) -> tuple[str, str]:
        """The notification when a subgoal is reached: title and body."""
        return f"{words[0].capitalize()} reached!", f"Now head for the {words[1]}."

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
        fill: Sequence[float] = (),
        state: Sequence[float] | None = None,
    ) -> SceneView:
        """A layout in a participant's scene. A resumed trial passes ``path`` (the start, then every position so
        far), the subgoals ``reached`` and their ``fill``, and the ``state`` it stopped in."""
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
