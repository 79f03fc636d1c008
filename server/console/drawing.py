"""How the console draws the 2-D navigation task: the layout, the robot with its trail and command, the imagined
state as a ghost robot, a prediction's click and outcome, and a gap in the log. The only module of the console that
knows the task's geometry; when tasks become plug-ins, it is what a task's renderer provides for the console.

It builds on :mod:`server.scene.render` (``TaskScene``, ``place``, ``label``, the colours), never a copy of it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser

from server.scene.render import PREDICTION, REACHED, TRAIL, TaskScene, label, label_sides, place

GHOST = (120, 94, 240)
"""The imagined robot: a purple of its own (the Okabe-Ito set has no seventh hue that reads as 'not real')."""
GAP = (213, 94, 0)
Z = 0.06


class TaskView:
    """One layout in a console viewer's scene: the participant's view, plus what only the experimenter sees."""

    def __init__(
        self,
        client: viser.ClientHandle,
        start: Sequence[float],
        goal: Sequence[float],
        subgoals: Sequence[Sequence[float]],
        words: tuple[str, str],
        *,
        trail: bool,
        path: np.ndarray | None = None,
    ) -> None:
        self.client = client
        self.scene = TaskScene(client, start, goal, subgoals, trail=trail, words=words, path=path)
        with client.atomic():
            self.ghost = client.scene.add_icosphere(
                "/task/ghost", radius=0.06, color=GHOST, opacity=0.45, position=(0.0, 0.0, Z), visible=False
            )
            label(client.scene, "/task/ghost/label", "imagined", -0.14)
            self.link = client.scene.add_line_segments(
                "/task/ghost_link",
                np.zeros((1, 2, 3)),
                colors=GHOST,
                thickness=2.0,
                thickness_units="screen",
                visible=False,
            )

    def show(
        self,
        xy: Sequence[float],
        *,
        command: float | None,
        reached: Sequence[bool],
        imagined: Sequence[float] | None,
    ) -> None:
        """The robot at ``xy`` (and its trail), the participant's command, and the ghost while the state is OOD."""
        self.scene.move(xy, command=command, reached=reached)
        with self.client.atomic():
            real = imagined is not None and not np.isnan(np.asarray(imagined, float)).any()
            if real:
                x, y = float(imagined[0]), float(imagined[1])  # type: ignore[index]
                place(self.ghost, (x, y, Z))
                self.link.points = np.array([[[float(xy[0]), float(xy[1]), 0.04], [x, y, 0.04]]])
            if self.ghost.visible != real:
                self.ghost.visible = real
                self.link.visible = real

    def trail(self, path: np.ndarray, name: str = "replay_trail") -> None:
        """The whole trail up to now as one line (a replay redraws it when scrubbed back)."""
        if len(path) >= 2:
            self.scene.path_line(name, np.asarray(path, float), TRAIL)

    def gap(self, index: int, before: Sequence[float], after: Sequence[float], missing: str) -> None:
        """A jump over missing steps: a line in the goal's colour, labelled with the steps that are missing."""
        pts = np.array([before, after], float)
        self.scene.path_line(f"gap_{index}", pts, GAP)
        mid = pts.mean(axis=0)
        with self.client.atomic():
            self.client.scene.add_frame(f"/task/gap_{index}_at", show_axes=False, position=(mid[0], mid[1], 0.05))
            label(self.client.scene, f"/task/gap_{index}_at/label", missing, 0.1)

    def prediction(self, clicked: Sequence[float] | None, outcome: Sequence[float] | None) -> None:
        """A prediction's click and the true outcome, each labelled on the side away from the other."""
        if clicked is not None and outcome is not None:
            guess_dy, outcome_dy = label_sides(clicked, outcome)
            self.scene.mark("clicked", clicked, PREDICTION, "their guess", guess_dy)
            self.scene.mark("actual", outcome, REACHED, "where it went", outcome_dy)
        elif clicked is not None:
            self.scene.mark("clicked", clicked, PREDICTION, "their guess", 0.14)


def reached_by(path: np.ndarray, subgoals: Sequence[Sequence[float]], tolerance: float) -> list[bool]:
    """Which subgoals a path has come within ``tolerance`` of."""
    pts = np.asarray(path, float).reshape(-1, 2)
    if not len(pts):
        return [False] * len(subgoals)
    return [bool((np.linalg.norm(pts - np.asarray(sg), axis=1) <= tolerance).any()) for sg in subgoals]
