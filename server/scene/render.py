"""Small functions every task's scene is built from (``client.scene`` only): the top-down camera, labels, discs,
the fast position update, the trail's chunks, the click on the plane, and the colours.

Okabe-Ito colours, which stay distinguishable with every common colour-vision deficiency. What a task's scene looks
like is its renderer's (``server/scene/tasks/<task>.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser
from viser import _messages  # for place(); viser is pinned (requirements.lock) and a test checks the equivalence

from policies.tasks import default_task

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
FRAME_HALF = default_task().plane.arena[1][0] + 0.08
"""Half the width of the square the default task's view shows: its arena and a thin margin, so it fills the canvas."""
CAMERA_FOV = 2 * float(np.arctan(FRAME_HALF / CAMERA_HEIGHT))
"""Vertical field of view (radians) that frames the arena on a canvas at least as wide as it is tall."""
LABEL_SCALE = 1.6
"""Labels at 1.6x viser's screen size: readable at the half resolution of a software renderer."""
LABEL_DY = 0.14


def fov_for(aspect: float, frame_half: float = FRAME_HALF) -> float:
    """The vertical field of view that shows the whole framed square on a canvas of this width / height."""
    if not np.isfinite(aspect) or aspect >= 1.0:
        return 2 * float(np.arctan(frame_half / CAMERA_HEIGHT))
    return 2 * float(np.arctan(frame_half / (CAMERA_HEIGHT * aspect)))


def top_down(client: viser.ClientHandle, frame_half: float = FRAME_HALF) -> None:
    """The fixed camera: straight down on the plane, y up on screen, the framed square filling the canvas."""
    with client.atomic():
        client.camera.up_direction = (0.0, 1.0, 0.0)
        client.camera.fov = fov_for(client.camera.aspect, frame_half)
        client.camera.position = (0.0, 0.0, CAMERA_HEIGHT)
        client.camera.look_at = (0.0, 0.0, 0.0)


def camera_moved(client: viser.ClientHandle, frame_half: float = FRAME_HALF) -> bool:
    """Whether the view is no longer the framed top-down one (a drag, a key, or a resized canvas)."""
    pos, look = np.asarray(client.camera.position), np.asarray(client.camera.look_at)
    moved = np.abs(pos - (0, 0, CAMERA_HEIGHT)).max() > 1e-3 or np.abs(look).max() > 1e-3
    return bool(moved or abs(client.camera.fov - fov_for(client.camera.aspect, frame_half)) > 1e-3)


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


def disc(scene: viser.SceneApi, name: str, xy: Sequence[float], radius: float, color: tuple[int, int, int]):  # type: ignore[no-untyped-def]
    return scene.add_cylinder(
        name,
        radius=radius,
        height=0.01,
        color=color,
        position=(float(xy[0]), float(xy[1]), 0.01),
        cast_shadow=False,
        receive_shadow=False,
    )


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


class Trail:
    """A path drawn as it grows: the points so far as one node, then new segments in chunks of ``TRAIL_CHUNK``.

    A frame resends only the newest chunk, so a 30 s trial costs the same per frame at its end as at its start. The
    trail follows every ``TRAIL_EVERY`` frames: it trails the robot by at most ~0.1 s, and a frame in between
    carries one message fewer. Participants started together would redraw (and start new chunks) in the same clock
    rounds: offset by client, every round carries an even share of the trail messages.
    """

    def __init__(
        self, client: viser.ClientHandle, points: np.ndarray, *, z: float, on: bool, name: str = "/task/trail"
    ) -> None:
        self.client = client
        self.z = z
        self.on = on
        self.name = name
        self._phase = client.client_id % TRAIL_EVERY
        self._chunk_offset = (client.client_id * 7) % TRAIL_CHUNK
        pts = np.asarray(points, float).reshape(-1, 2)
        self.path: list[tuple[float, float]] = [(float(x), float(y)) for x, y in pts]
        self._handle: viser.LineSegmentsHandle | None = None
        self._chunk = -1
        if on and len(pts) >= 2:  # the trail so far, one node; new segments continue in chunks
            client.scene.add_line_segments(
                f"{name}/resumed", self._segments(pts), colors=TRAIL, thickness=3.0, thickness_units="screen"
            )

    def _segments(self, pts: np.ndarray) -> np.ndarray:
        segments = np.stack([pts[:-1], pts[1:]], axis=1)
        return np.concatenate([segments, np.full((len(segments), 2, 1), self.z)], axis=2)

    def add(self, x: float, y: float) -> None:
        """One more point; every ``TRAIL_EVERY`` of them, the newest chunk is sent."""
        self.path.append((x, y))
        if self.on and len(self.path) >= 2 and (len(self.path) + self._phase) % TRAIL_EVERY == 0:
            # A chunk starts TRAIL_EVERY - 1 segments early: the last ones of the previous chunk may not have
            # been drawn before it was left, and the overlap closes that gap.
            chunk, first = trail_chunk(len(self.path) - 1, self._chunk_offset)
            segments = self._segments(np.array(self.path[first:]))
            if self._handle is None or self._chunk != chunk:
                self._handle = self.client.scene.add_line_segments(
                    f"{self.name}/{chunk}", segments, colors=TRAIL, thickness=3.0, thickness_units="screen"
                )
                self._chunk = chunk
            else:
                self._handle.points = segments


def path_line(
    client: viser.ClientHandle, name: str, path: np.ndarray, color: tuple[int, int, int], z: float
) -> None:
    """A whole path as one line node (an outcome, a replayed trail, a gap)."""
    pts = np.asarray(path, float).reshape(-1, 2)
    seg = np.stack([pts[:-1], pts[1:]], axis=1)
    seg = np.concatenate([seg, np.full((len(seg), 2, 1), z)], axis=2)
    client.scene.add_line_segments(name, seg, colors=color, thickness=4.0, thickness_units="screen")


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
