"""``goal-nav-2d`` in viser: the top-down plane with the gray workspace, the goal (vermillion), subgoals (blue,
turning bluish green when reached), the robot (black) with its trail and an arrow for the participant's axis; and,
for the experimenter's console, the imagined state as a ghost robot, a prediction's click and outcome, and a gap in
the log. Built from the shared helpers of :mod:`server.scene.render`, never a copy of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import viser

from policies.envs import SPEC
from server.scene.render import (
    ARENA,
    ARROW,
    FRAME_HALF,
    GOAL,
    REACHED,
    ROBOT,
    SUBGOAL,
    WORKSPACE,
    Trail,
    disc,
    label,
    path_line,
    place,
    top_down,
)
from server.scene.tasks.base import ConsoleMarks, TaskRenderer


class TaskScene:
    """Handles of one layout's nodes, updated by assignment."""

    def __init__(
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
    ) -> None:
        """A layout's scene; ``path`` (the start, then every position so far) and ``reached`` resume a trial (the
        robot is drawn at the path's end; ``fill`` and ``state`` add nothing a point robot shows).

        A resumed robot is created where it stopped, with its trail, rather than moved there: viser's client can
        drop a position update that arrives in the same batch as the node it moves.
        """
        scene = client.scene
        self.client = client
        lo, hi = SPEC.low, SPEC.high
        with client.atomic():
            scene.reset()
            scene.set_up_direction("+z")
            # Flat, even light: the default lights and environment map wash the Okabe-Ito colours out.
            scene.configure_default_lights(False)
            scene.configure_environment_map(None)
            scene.add_light_ambient("/light", intensity=2.6)
            scene.add_box(
                "/task/arena",
                dimensions=(2 * SPEC.arena, 2 * SPEC.arena, 0.001),
                color=ARENA,
                position=(0.0, 0.0, -0.01),
                cast_shadow=False,
                receive_shadow=False,
            )
            scene.add_box(
                "/task/workspace",
                dimensions=(hi[0] - lo[0], hi[1] - lo[1], 0.002),
                color=WORKSPACE,
                position=((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, 0.0),
                cast_shadow=False,
                receive_shadow=False,
            )
            # The study's own words (its vocabulary), as the panel and the instructions use them.
            subgoal_word, goal_word = words
            self.goal = disc(scene, "/task/goal", goal, SPEC.goal_tolerance, GOAL)
            label(scene, "/task/goal/label", goal_word, SPEC.goal_tolerance + 0.02)
            self.subgoals = [
                disc(scene, f"/task/subgoal_{i}", sg, SPEC.subgoal_tolerance, SUBGOAL) for i, sg in enumerate(subgoals)
            ]
            for i in range(len(self.subgoals)):
                text = subgoal_word if len(self.subgoals) == 1 else f"{subgoal_word} {i + 1}"
                label(scene, f"/task/subgoal_{i}/label", text, SPEC.subgoal_tolerance + 0.02)
            pts = np.asarray(start if path is None else path, float).reshape(-1, 2)
            x0, y0 = float(pts[-1, 0]), float(pts[-1, 1])
            self.robot = scene.add_icosphere("/task/robot", radius=0.06, color=ROBOT, position=(x0, y0, 0.06))
            self.arrow = scene.add_arrows(
                "/task/robot/command",
                points=np.zeros((1, 2, 3)),
                colors=ARROW,
                shaft_radius=0.015,
                head_radius=0.04,
                visible=False,
            )
            self._command: float | None = None
            self._reached: tuple[bool, ...] = tuple(bool(r) for r in reached)
            for handle, done in zip(self.subgoals, self._reached, strict=False):
                if done:
                    handle.color = REACHED
            self.trail = Trail(client, pts, z=0.03, on=trail)
        top_down(client)

    def move(
        self,
        state: Sequence[float],
        *,
        command: float | None = None,
        reached: Sequence[bool] = (),
        fill: Sequence[float] = (),
    ) -> None:
        """One frame: robot, trail, the participant's command arrow, subgoal colours; one message batch."""
        x, y = float(state[0]), float(state[1])
        # Only what changed is sent: at 20 Hz for dozens of participants, every message counts.
        with self.client.atomic():
            place(self.robot, (x, y, 0.06))
            if command is not None and command != self._command:
                self._command = command
                self.arrow.points = np.array([[[0.0, 0.0, 0.0], [0.45 * command, 0.0, 0.0]]])
                self.arrow.visible = abs(command) > 1e-3
            reached = tuple(reached)
            if reached != self._reached:
                self._reached = reached
                for handle, done in zip(self.subgoals, reached, strict=False):
                    handle.color = REACHED if done else SUBGOAL
            self.trail.add(x, y)

    def mark(self, name: str, xy: Sequence[float], color: tuple[int, int, int], text: str, label_dy: float) -> None:
        """A small disc with a label ``label_dy`` above (> 0) or below (< 0) it."""
        with self.client.atomic():
            disc(self.client.scene, f"/task/{name}", xy, 0.05, color)
            label(self.client.scene, f"/task/{name}/label", text, label_dy)

    def path_line(self, name: str, path: np.ndarray, color: tuple[int, int, int]) -> None:
        path_line(self.client, f"/task/{name}", path, color, 0.035)


GHOST = (120, 94, 240)
"""The imagined robot: a purple of its own (the Okabe-Ito set has no seventh hue that reads as 'not real')."""
Z = 0.06


class TaskView(ConsoleMarks):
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
        state: Sequence[float],
        *,
        command: float | None,
        reached: Sequence[bool],
        imagined: Sequence[float] | None,
        fill: Sequence[float] = (),
    ) -> None:
        """The robot in ``state`` (and its trail), the participant's command, and the ghost while the state is OOD."""
        self.scene.move(state, command=command, reached=reached)
        with self.client.atomic():
            real = imagined is not None and not np.isnan(np.asarray(imagined, float)).any()
            if real:
                x, y = float(imagined[0]), float(imagined[1])  # type: ignore[index]
                place(self.ghost, (x, y, Z))
                self.link.points = np.array([[[float(state[0]), float(state[1]), 0.04], [x, y, 0.04]]])
            if self.ghost.visible != real:
                self.ghost.visible = real
                self.link.visible = real

    def gap_label(self, name: str, at: Sequence[float], text: str) -> None:
        self.client.scene.add_frame(name, show_axes=False, position=(float(at[0]), float(at[1]), 0.05))
        label(self.client.scene, f"{name}/label", text, 0.1)


class GoalNav2DRenderer(TaskRenderer):
    task: ClassVar[str] = "goal-nav-2d"
    frame_half: ClassVar[float] = FRAME_HALF

    def scene(self, client: viser.ClientHandle, *args: Any, **kwargs: Any) -> TaskScene:  # type: ignore[override]
        return TaskScene(client, *args, **kwargs)

    def console_view(self, client: viser.ClientHandle, *args: Any, **kwargs: Any) -> TaskView:  # type: ignore[override]
        return TaskView(client, *args, **kwargs)

    def describe_command(self, value: float) -> str:
        if abs(value) < 1e-6:
            return "You hold your control **still** (no left or right input)."
        side = "right" if value > 0 else "left"
        strength = "full" if abs(value) >= 0.99 else f"{abs(value):.0%}"
        return f"You push your control to the **{side}** at **{strength}** strength."

    def watch_line(self, words: tuple[str, str]) -> str:
        return f"Watch the robot drive to its {words[1]} on its own."

    def task_line(self, words: tuple[str, str], has_subgoals: bool) -> str:
        subgoal, goal = words
        return f"Reach the blue **{subgoal}** first, then the orange **{goal}**." if has_subgoals else (
            f"Reach the orange **{goal}**."
        )

    def steering_line(self) -> str:
        return (
            "Steer left and right with the slider, the hold buttons, or the **J** / **L** keys. "
            "The robot moves up and down by itself."
        )


RENDERER = GoalNav2DRenderer()
