"""Small functions that build and update one participant's scene (``client.scene`` only).

Top-down view of the plane: the gray workspace, the goal (vermillion), subgoals (blue, turning
bluish green when reached), the robot (black) with its trail, and an arrow for the participant's
axis. Okabe-Ito colours, which stay distinguishable with every common colour-vision deficiency.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser
from viser import _messages  # for place(); viser is pinned (requirements.lock) and a test checks the equivalence

from policies.envs import SPEC

WORKSPACE = (185, 185, 185)
ARENA = (250, 250, 250)
GOAL = (213, 94, 0)
SUBGOAL = (0, 114, 178)
REACHED = (0, 158, 115)
ROBOT = (20, 20, 20)
TRAIL = (86, 180, 233)
ARROW = (230, 159, 0)
PREDICTION = (204, 121, 167)
CAMERA_HEIGHT = 5.2
TRAIL_CHUNK = 60  # long: a new chunk is a new node (~0.5 ms in viser); resending 60 segments costs as little as 20
TRAIL_EVERY = 2
FRAME_HALF = SPEC.arena + 0.08
"""Half the width of the square the view shows: the arena and a thin margin, so the task fills the canvas."""
CAMERA_FOV = 2 * float(np.arctan(FRAME_HALF / CAMERA_HEIGHT))
"""Vertical field of view (radians) that frames the arena on a canvas at least as wide as it is tall."""
LABEL_SCALE = 1.6
"""Labels at 1.6x viser's screen size: readable at the half resolution of a software renderer."""
LABEL_DY = 0.14


def fov_for(aspect: float) -> float:
    """The vertical field of view that shows the whole framed arena on a canvas of this width / height."""
    if not np.isfinite(aspect) or aspect >= 1.0:
        return CAMERA_FOV
    return 2 * float(np.arctan(FRAME_HALF / (CAMERA_HEIGHT * aspect)))


def top_down(client: viser.ClientHandle) -> None:
    """The fixed camera: straight down on the plane, y up on screen, the arena filling the canvas."""
    with client.atomic():
        client.camera.up_direction = (0.0, 1.0, 0.0)
        client.camera.fov = fov_for(client.camera.aspect)
        client.camera.position = (0.0, 0.0, CAMERA_HEIGHT)
        client.camera.look_at = (0.0, 0.0, 0.0)


def camera_moved(client: viser.ClientHandle) -> bool:
    """Whether the view is no longer the framed top-down one (a drag, a key, or a resized canvas)."""
    pos, look = np.asarray(client.camera.position), np.asarray(client.camera.look_at)
    moved = np.abs(pos - (0, 0, CAMERA_HEIGHT)).max() > 1e-3 or np.abs(look).max() > 1e-3
    return bool(moved or abs(client.camera.fov - fov_for(client.camera.aspect)) > 1e-3)


def label(scene: viser.SceneApi, name: str, text: str, dy: float = 0.0) -> None:
    """A readable label ``dy`` metres above (> 0) or below (< 0) its parent node, never on top of it."""
    anchor = "bottom-center" if dy >= 0 else "top-center"
    scene.add_label(
        name,
        text,
        position=(0.0, dy, 0.05),
        font_screen_scale=LABEL_SCALE,
        anchor=anchor,  # type: ignore[arg-type]
    )


def _disc(scene: viser.SceneApi, name: str, xy: Sequence[float], radius: float, color: tuple[int, int, int]):  # type: ignore[no-untyped-def]
    return scene.add_cylinder(
        name,
        radius=radius,
        height=0.01,
        color=color,
        position=(float(xy[0]), float(xy[1]), 0.01),
        cast_shadow=False,
        receive_shadow=False,
    )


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
            self.goal = _disc(scene, "/task/goal", goal, SPEC.goal_tolerance, GOAL)
            label(scene, "/task/goal/label", goal_word, SPEC.goal_tolerance + 0.02)
            self.subgoals = [
                _disc(scene, f"/task/subgoal_{i}", sg, SPEC.subgoal_tolerance, SUBGOAL) for i, sg in enumerate(subgoals)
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
            _disc(self.client.scene, f"/task/{name}", xy, 0.05, color)
            label(self.client.scene, f"/task/{name}/label", text, label_dy)

    def path_line(self, name: str, path: np.ndarray, color: tuple[int, int, int]) -> None:
        pts = np.asarray(path, float)
        seg = np.stack([pts[:-1], pts[1:]], axis=1)
        seg = np.concatenate([seg, np.full((len(seg), 2, 1), 0.035)], axis=2)
        self.client.scene.add_line_segments(f"/task/{name}", seg, colors=color, thickness=4.0, thickness_units="screen")


def place(handle: viser.SceneNodeHandle, position: tuple[float, float, float]) -> None:
    """``handle.position = position``, the same state and the same message, for 12 us instead of 55 us.

    viser's setter compares old and new with ``np.allclose`` (an ``errstate`` context and a dozen array
    operations): at 50 participants x 20 Hz that was a fifth of the control loop's time.
    """
    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"Cannot assign to 'position' on a removed {type(handle).__name__}.")
    current = impl.position
    if current[0] == position[0] and current[1] == position[1] and current[2] == position[2]:
        return
    current[:] = position
    impl.api._queue_scene_message(_messages.SetPositionMessage(impl.name, position))


def trail_chunk(n_segments: int, offset: int) -> tuple[int, int]:
    """The trail chunk the newest segment belongs to, and the first path point that chunk draws."""
    chunk = (n_segments - 1 + offset) // TRAIL_CHUNK
    return chunk, max(0, chunk * TRAIL_CHUNK - offset - (TRAIL_EVERY - 1))


def plane_point(origin: Sequence[float], direction: Sequence[float]) -> tuple[float, float] | None:
    """Where a click ray meets the task plane z = 0 (None if it runs parallel or away, or is not a finite ray)."""
    o, d = np.asarray(origin, float).reshape(-1), np.asarray(direction, float).reshape(-1)
    if o.shape != (3,) or d.shape != (3,) or not (np.isfinite(o).all() and np.isfinite(d).all()) or abs(d[2]) < 1e-9:
        return None
    t = -o[2] / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def label_sides(guess: Sequence[float], outcome: Sequence[float]) -> tuple[float, float]:
    """Label offsets of a prediction's two marks: each on the side away from the other, so they never overlap."""
    above = float(guess[1]) >= float(outcome[1])
    return (LABEL_DY, -LABEL_DY) if above else (-LABEL_DY, LABEL_DY)
