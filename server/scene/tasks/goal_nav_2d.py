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
    PREDICTION,
    REACHED,
    ROBOT,
    SUBGOAL,
    TRAIL,
    TRAIL_CHUNK,
    TRAIL_EVERY,
    WORKSPACE,
    disc,
    label,
    label_sides,
    place,
    top_down,
    trail_chunk,
)
from server.scene.tasks.base import TaskRenderer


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
    ) -> None:
        """A layout's scene; ``path`` (the start, then every position so far) and ``reached`` resume a trial.

        A resumed robot is created where it stopped, with its trail, rather than moved there: viser's client can
        drop a position update that arrives in the same batch as the node it moves.
        """
        # Participants started together would redraw (and start new trail chunks) in the same clock
        # rounds: offset by client, every round carries an even share of the trail messages.
        self._phase = client.client_id % TRAIL_EVERY
        self._chunk_offset = (client.client_id * 7) % TRAIL_CHUNK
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
            self.trail_on = trail
            self.path: list[tuple[float, float]] = [(float(x), float(y)) for x, y in pts]
            self.trail = None
            self.trail_chunk = -1
            self._command: float | None = None
            self._reached: tuple[bool, ...] = tuple(bool(r) for r in reached)
            for handle, done in zip(self.subgoals, self._reached, strict=False):
                if done:
                    handle.color = REACHED
            if trail and len(pts) >= 2:  # the trail so far, one node; new segments continue in chunks
                segments = np.stack([pts[:-1], pts[1:]], axis=1)
                segments = np.concatenate([segments, np.full((len(segments), 2, 1), 0.03)], axis=2)
                scene.add_line_segments(
                    "/task/trail/resumed", segments, colors=TRAIL, thickness=3.0, thickness_units="screen"
                )
        top_down(client)

    def move(self, xy: Sequence[float], *, command: float | None = None, reached: Sequence[bool] = ()) -> None:
        """One frame: robot, trail, the participant's command arrow, subgoal colours; one message batch."""
        x, y = float(xy[0]), float(xy[1])
        self.path.append((x, y))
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
            # The trail follows every TRAIL_EVERY frames: it trails the robot by at most ~0.1 s, and a
            # frame then carries one small message (the robot's position) instead of two.
            if self.trail_on and len(self.path) >= 2 and (len(self.path) + self._phase) % TRAIL_EVERY == 0:
                self._draw_trail()

    def _draw_trail(self) -> None:
        # The trail grows in chunks of TRAIL_CHUNK segments, one node each: a frame resends only the
        # newest chunk, so a 30 s trial costs the same per frame at its end as at its start. A chunk
        # starts TRAIL_EVERY - 1 segments early: the last ones of the previous chunk may not have
        # been drawn before it was left, and the overlap closes that gap.
        chunk, first = trail_chunk(len(self.path) - 1, self._chunk_offset)
        pts = np.array(self.path[first:])
        segments = np.stack([pts[:-1], pts[1:]], axis=1)
        segments = np.concatenate([segments, np.full((len(segments), 2, 1), 0.03)], axis=2)
        if self.trail is None or self.trail_chunk != chunk:
            self.trail = self.client.scene.add_line_segments(
                f"/task/trail/{chunk}", segments, colors=TRAIL, thickness=3.0, thickness_units="screen"
            )
            self.trail_chunk = chunk
        else:
            self.trail.points = segments

    def mark(self, name: str, xy: Sequence[float], color: tuple[int, int, int], text: str, label_dy: float) -> None:
        """A small disc with a label ``label_dy`` above (> 0) or below (< 0) it."""
        with self.client.atomic():
            disc(self.client.scene, f"/task/{name}", xy, 0.05, color)
            label(self.client.scene, f"/task/{name}/label", text, label_dy)

    def path_line(self, name: str, path: np.ndarray, color: tuple[int, int, int]) -> None:
        pts = np.asarray(path, float)
        seg = np.stack([pts[:-1], pts[1:]], axis=1)
        seg = np.concatenate([seg, np.full((len(seg), 2, 1), 0.035)], axis=2)
        self.client.scene.add_line_segments(f"/task/{name}", seg, colors=color, thickness=4.0, thickness_units="screen")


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

    def reached(self, path: np.ndarray, subgoals: Sequence[Sequence[float]]) -> list[bool]:
        return reached_by(path, subgoals, SPEC.subgoal_tolerance)


RENDERER = GoalNav2DRenderer()
