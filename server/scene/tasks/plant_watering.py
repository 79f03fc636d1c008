"""``plant-watering`` in viser: the Panda (:mod:`server.scene.arm`) on a table, carrying a watering can; the flower
pots with their water against the rim (the target), the resting spot, the water stream while the can pours, and the
can's path on the table. A fixed 3/4 view from the front shows the can's tilt and every pot. For the experimenter's
console, the imagined state is a ghost can beside the real one.

The arm's joints come from the shipped pose table (:func:`policies.kinematics.pose_table`), microseconds a frame;
the can is drawn from the state itself, so its tilt is exactly the one the task steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import viser

from policies.envs.watering import SPEC, WateringSpec
from policies.kinematics import EE_HEIGHT, pose_table
from server.scene.arm import arm_of, orient
from server.scene.render import (
    GOAL,
    LABEL_SCALE,
    REACHED,
    SUBGOAL,
    TRAIL,
    Trail,
    disc,
    path_line,
    place,
)
from server.scene.tasks.base import ConsoleMarks, TaskRenderer

TABLE = (214, 190, 150)
REACH = (196, 178, 146)
"""The area the can can be carried over: a shade darker than the table."""
POT = (176, 96, 58)
CAN = (240, 228, 66)
"""Okabe-Ito yellow: nothing else in the scene has it, and it stands out against the table."""
WATER = SUBGOAL
GHOST = (120, 94, 240)
POT_RADIUS = 0.065
POT_HEIGHT = 0.10
"""Metres: a pot as drawn (the spout waters it within ``SPEC.pot_radius`` of its centre)."""
CAN_BODY = (0.045, 0.11, -0.075)
"""Radius, height and centre height of the can's body, in the can's frame (its origin where the hand holds it)."""
SPOUT_ROOT, SPOUT_TIP = np.array([-0.035, 0.0, -0.11]), np.array([-0.12, 0.0, -0.045])
TRAIL_Z = 0.004
CAMERA_POSITION = (1.0, -1.38, 0.95)
CAMERA_LOOK_AT = (0.36, 0.0, 0.2)
CAMERA_FOV = 0.66
"""Radians, vertical, on a canvas at least ``CAMERA_ASPECT`` wide: the table, the pots and the arm's top."""
CAMERA_ASPECT = 1.4
ARM_EVERY = 2


def tilt_wxyz(theta: float) -> tuple[float, float, float, float]:
    """The can's rotation: about the table's y axis by -θ, as the hand tilts it (``Arm.orientation``)."""
    return math.cos(-theta / 2), 0.0, math.sin(-theta / 2), 0.0


def tilt_matrix(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _spout_wxyz() -> np.ndarray:
    """The rotation taking a cylinder's z axis onto the spout's direction."""
    d = SPOUT_TIP - SPOUT_ROOT
    d = d / np.linalg.norm(d)
    axis = np.cross([0.0, 0.0, 1.0], d)
    angle = np.arccos(np.clip(d[2], -1.0, 1.0))
    axis = axis / np.linalg.norm(axis)
    return np.array([np.cos(angle / 2), *(axis * np.sin(angle / 2))])


def add_can(scene: viser.SceneApi, name: str, color: tuple[int, int, int], opacity: float | None = None):  # type: ignore[no-untyped-def]
    """The watering can as one frame (its body and spout under it), posed by the frame alone."""
    frame = scene.add_frame(name, show_axes=False, position=(0.0, 0.0, EE_HEIGHT))
    radius, height, z = CAN_BODY
    scene.add_cylinder(
        f"{name}/body", radius=radius, height=height, color=color, opacity=opacity, position=(0.0, 0.0, z),
        cast_shadow=False, receive_shadow=False,
    )  # fmt: skip
    scene.add_cylinder(
        f"{name}/spout", radius=0.012, height=float(np.linalg.norm(SPOUT_TIP - SPOUT_ROOT)), color=color,
        opacity=opacity, position=tuple((SPOUT_ROOT + SPOUT_TIP) / 2), wxyz=_spout_wxyz(), cast_shadow=False,
        receive_shadow=False,
    )  # fmt: skip
    return frame


def lifted_label(
    scene: viser.SceneApi, name: str, text: str, z: float, dy: float = 0.0, *, dx: float = 0.0, left: bool = False
) -> viser.LabelHandle:
    """A label ``z`` above its parent (and ``dx``, ``dy`` aside), drawn over the scene so the arm never hides it;
    ``left``: ending at the point, to its left on screen, instead of standing on it."""
    return scene.add_label(
        name,
        text,
        position=(dx, dy, z),
        font_screen_scale=LABEL_SCALE,
        anchor="center-right" if left else "bottom-center",
        depth_test=False,
    )


class WateringScene:
    """Handles of one layout's nodes, updated by assignment; the arm is the client's, kept across layouts."""

    def __init__(
        self,
        client: viser.ClientHandle,
        start: Sequence[float],
        goal: Sequence[float],
        subgoals: Sequence[Sequence[float]] = (),
        *,
        trail: bool = True,
        words: tuple[str, str] = ("flower pot", "resting spot"),
        path: np.ndarray | None = None,
        reached: Sequence[bool] = (),
        fill: Sequence[float] = (),
        state: Sequence[float] | None = None,
        spec: WateringSpec = SPEC,
    ) -> None:
        self.client = client
        self.spec = spec
        self.table = pose_table(spec)
        scene = client.scene
        pts = np.asarray(start if path is None else path, float)
        pts = pts[:, :2] if pts.ndim == 2 else pts[:2].reshape(1, 2)
        at = np.asarray(state if state is not None else [*pts[-1], *(list(start)[2:3] or [0.0])], float)
        with client.atomic():
            scene.remove_by_name("/task")
            self.arm = arm_of(client)
            scene.set_up_direction("+z")
            scene.configure_default_lights(True, cast_shadow=False)  # shadows cost a software renderer a frame
            scene.configure_environment_map(None)
            scene.add_frame("/task", show_axes=False)
            lo, hi = spec.low, spec.high
            scene.add_box(
                "/task/table", dimensions=(1.05, 1.1, 0.03), color=TABLE, position=(0.32, 0.0, -0.015),
                cast_shadow=False, receive_shadow=False,
            )  # fmt: skip
            scene.add_box(
                "/task/reach", dimensions=(hi[0] - lo[0], hi[1] - lo[1], 0.001), color=REACH,
                position=((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, 0.0006), cast_shadow=False, receive_shadow=False,
            )  # fmt: skip
            subgoal_word, goal_word = words
            disc(scene, "/task/goal", goal, spec.goal_tolerance, GOAL)
            lifted_label(scene, "/task/goal/label", goal_word, 0.03)
            self.pots: list[tuple[viser.CylinderHandle, viser.LabelHandle, str]] = []
            for i, pot in enumerate(subgoals):
                name = f"/task/pot_{i}"
                scene.add_frame(name, show_axes=False, position=(float(pot[0]), float(pot[1]), 0.0))
                disc(scene, f"{name}/catch", (0.0, 0.0), spec.pot_radius, (226, 226, 226))
                scene.add_cylinder(
                    f"{name}/pot", radius=POT_RADIUS, height=POT_HEIGHT, color=POT, opacity=0.45,
                    position=(0.0, 0.0, POT_HEIGHT / 2), cast_shadow=False, receive_shadow=False,
                )  # fmt: skip
                water = scene.add_cylinder(
                    f"{name}/water", radius=POT_RADIUS - 0.006, height=0.002, color=WATER,
                    position=(0.0, 0.0, 0.001), cast_shadow=False, receive_shadow=False,
                )  # fmt: skip
                word = subgoal_word if len(subgoals) == 1 else f"{subgoal_word} {i + 1}"
                # Beside the pot, on the arm's side (left on screen, where the can never goes): clear of the
                # resting spot's label and of the other pots.
                text = lifted_label(scene, f"{name}/label", word, 0.05, dx=-(POT_RADIUS + 0.01), left=True)
                self.pots.append((water, text, word))
            self.centres = [np.asarray(pot[:2], float) for pot in subgoals]
            self._fill: list[float] = [-1.0] * len(self.pots)
            self._labels: list[str] = [word for _, _, word in self.pots]
            self._seen_fill: tuple[tuple[float, ...], tuple[bool, ...]] | None = None
            self._reached: list[bool] = [False] * len(self.pots)
            self.can = add_can(scene, "/task/can", CAN)
            # The can's spot on the table: the can is carried 0.35 m up, and a prediction is clicked on the table.
            self.spot = disc(scene, "/task/spot", (0.0, 0.0), 0.03, (70, 70, 70))
            self.stream = scene.add_line_segments(
                "/task/stream", np.zeros((1, 2, 3)), colors=TRAIL, thickness=8.0, thickness_units="screen",
                visible=False,
            )  # fmt: skip
            self.trail = Trail(client, pts, z=TRAIL_Z, on=trail)
            self._state: tuple[float, float, float] | None = None
            self._arm_at: tuple[float, float, float] | None = None
            self._frames, self._phase = 0, client.client_id % ARM_EVERY
            self._set_fill([float(f) for f in fill] or [0.0] * len(self.pots), list(reached))
            self._draw(float(at[0]), float(at[1]), float(at[2]) if len(at) > 2 else 0.0)
        RENDERER.frame(client)

    def _draw(self, x: float, y: float, theta: float) -> None:
        state = (x, y, theta)
        moved = state != self._state
        if moved:
            self._state = state
            place(self.can, (x, y, EE_HEIGHT))
            orient(self.can, tilt_wxyz(theta))
            place(self.spot, (x, y, 0.004))
            pouring = theta > self.spec.pour_angle
            if pouring:
                tip = np.array([x, y, EE_HEIGHT]) + tilt_matrix(theta) @ SPOUT_TIP
                land = (x + self.spec.spout_offset[0], y + self.spec.spout_offset[1], self._landing(x, y))
                self.stream.points = np.array([[tip, land]])
            if self.stream.visible != pouring:
                self.stream.visible = pouring
        # The arm follows every ARM_EVERY frames (staggered by client), and at once when the can stops: the can,
        # what the participant steers and watches, moves every frame; the arm's 7 joint messages half as often.
        self._frames += 1
        if self._arm_at != state and (not moved or self._frames % ARM_EVERY == self._phase or self._arm_at is None):
            self._arm_at = state
            self.arm.pose(self.table((x, y), theta))

    def _landing(self, x: float, y: float) -> float:
        """Where the stream ends: a pot's water surface when the spout is over one, else the table."""
        spout = np.array([x, y]) + self.spec.spout_offset
        for centre, fill in zip(self.centres, self._fill, strict=True):
            if np.linalg.norm(spout - centre) <= self.spec.pot_radius:
                return max(fill, 0.0) * (POT_HEIGHT - 0.01) + 0.002
        return 0.0

    def _set_fill(self, fill: Sequence[float], reached: Sequence[bool]) -> None:
        """Each pot's water level (its rim is the target), colour and label; nothing is sent while none changes."""
        seen = (tuple(fill), tuple(reached))
        if seen == self._seen_fill:
            return
        self._seen_fill = seen
        for i, (water, text, word) in enumerate(self.pots):
            share = min(max(float(fill[i]), 0.0), 1.0) if i < len(fill) else 0.0
            done = bool(reached[i]) if i < len(reached) else share >= 1.0
            before = self._fill[i]
            if abs(share - before) >= 0.01 or (share >= 1.0 > before):
                height = max(share * (POT_HEIGHT - 0.01), 0.002)
                water.height = height
                place(water, (0.0, 0.0, height / 2))
                self._fill[i] = share
            tens = int(share * 10) * 10  # the label says it in tens: ten updates a pot, not one a frame
            label = f"{word} · watered ✓" if done else f"{word} · {tens}%"
            if label != self._labels[i]:
                self._labels[i] = text.text = label
            if done != self._reached[i]:
                self._reached[i] = done
                water.color = REACHED if done else WATER

    def move(
        self,
        state: Sequence[float],
        *,
        command: float | None = None,
        reached: Sequence[bool] = (),
        fill: Sequence[float] = (),
    ) -> None:
        """One frame: arm, can and stream, the pots' water, the can's path; only what changed, one message batch."""
        x, y = float(state[0]), float(state[1])
        theta = float(state[2]) if len(state) > 2 else 0.0
        with self.client.atomic():
            if fill or reached:
                self._set_fill(fill, reached)
            self._draw(x, y, theta)
            self.trail.add(x, y)

    def mark(self, name: str, xy: Sequence[float], color: tuple[int, int, int], text: str, label_dy: float) -> None:
        """A small disc on the table, labelled above it (``label_dy``: which side, so two marks never overlap)."""
        with self.client.atomic():
            disc(self.client.scene, f"/task/{name}", xy, 0.025, color)
            # A post up to the label: the mark stays visible under it, and two labels stand apart in depth.
            self.client.scene.add_line_segments(
                f"/task/{name}/post", np.array([[[0.0, 0.0, 0.01], [0.0, 0.0, 0.07]]]), colors=color, thickness=3.0,
                thickness_units="screen",
            )  # fmt: skip
            lifted_label(self.client.scene, f"/task/{name}/label", text, 0.07, dy=0.3 * label_dy)

    def path_line(self, name: str, path: np.ndarray, color: tuple[int, int, int]) -> None:
        path_line(self.client, f"/task/{name}", np.asarray(path, float)[:, :2], color, TRAIL_Z + 0.002)


class WateringView(ConsoleMarks):
    """One layout in a console viewer's scene: the participant's view, plus the imagined state as a ghost can."""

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
        self.scene = WateringScene(client, start, goal, subgoals, trail=trail, words=words, path=path)
        with client.atomic():
            self.ghost = add_can(client.scene, "/task/ghost", GHOST, opacity=0.45)
            self.ghost.visible = False
            lifted_label(client.scene, "/task/ghost/label", "imagined", 0.03)

    def show(
        self,
        state: Sequence[float],
        *,
        command: float | None,
        reached: Sequence[bool],
        imagined: Sequence[float] | None,
        fill: Sequence[float] = (),
    ) -> None:
        """The arm in ``state``, and while the state is OOD the imagined can (its tilt is what IODA changes)."""
        self.scene.move(state, command=command, reached=reached, fill=fill)
        with self.client.atomic():
            real = imagined is not None and not np.isnan(np.asarray(imagined, float)).any()
            if real:
                assert imagined is not None
                place(self.ghost, (float(imagined[0]), float(imagined[1]), EE_HEIGHT))
                orient(self.ghost, tilt_wxyz(float(imagined[2])))
            if self.ghost.visible != real:
                self.ghost.visible = real

    def gap_label(self, name: str, at: Sequence[float], text: str) -> None:
        self.client.scene.add_frame(name, show_axes=False, position=(float(at[0]), float(at[1]), 0.0))
        lifted_label(self.client.scene, f"{name}/label", text, 0.03)


class PlantWateringRenderer(TaskRenderer):
    task: ClassVar[str] = "plant-watering"
    frame_half: ClassVar[float] = 0.5
    robot_word: ClassVar[str] = "can"
    ground_word: ClassVar[str] = "table"
    control_labels: ClassVar[tuple[str, str, str]] = (
        "Tilt of the can",
        "◀ Hold to tilt back",
        "Hold to tilt to pour ▶",
    )

    scene_lines: ClassVar[dict[str, str]] = {
        "familiarisation": "Watch the arm carry the can to its {goal} on its own. You do not need to do anything.",
        "prediction": "Click on the table where you think the can will be. The panel tells you how you tilt it.",
        "practice": "A practice try: tilt the can with the slider, the hold buttons or the J and L keys. It does not "
        "count.",
        "teleop": "Tilt the can with the slider, the hold buttons or the J and L keys. The arm carries it.",
    }

    def frame(self, client: viser.ClientHandle) -> None:
        """The fixed 3/4 view from the front right: the can's tilt shows in profile, and no pot hides another."""
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.fov = self._fov(client.camera.aspect)
            client.camera.position = CAMERA_POSITION
            client.camera.look_at = CAMERA_LOOK_AT

    def framed(self, client: viser.ClientHandle) -> bool:
        pos, look = np.asarray(client.camera.position), np.asarray(client.camera.look_at)
        return bool(
            np.abs(pos - CAMERA_POSITION).max() <= 1e-3
            and np.abs(look - CAMERA_LOOK_AT).max() <= 1e-3
            and abs(client.camera.fov - self._fov(client.camera.aspect)) <= 1e-3
        )

    @staticmethod
    def _fov(aspect: float) -> float:
        """Wider on a narrow canvas, so the table's width still fits."""
        if not np.isfinite(aspect) or aspect >= CAMERA_ASPECT:
            return CAMERA_FOV
        return float(2 * np.arctan(np.tan(CAMERA_FOV / 2) * CAMERA_ASPECT / max(aspect, 0.3)))

    def scene(self, client: viser.ClientHandle, *args: Any, **kwargs: Any) -> WateringScene:  # type: ignore[override]
        return WateringScene(client, *args, **kwargs)

    def console_view(self, client: viser.ClientHandle, *args: Any, **kwargs: Any) -> WateringView:  # type: ignore[override]
        return WateringView(client, *args, **kwargs)

    def reached_note(self, words: tuple[str, str]) -> tuple[str, str]:
        return f"{words[0].capitalize()} watered!", f"Set the can upright, or water the next {words[0]}."

    def describe_command(self, value: float) -> str:
        if abs(value) < 1e-6:
            return "You hold the can's tilt **still** (no tilting)."
        way = "to pour (tilting it further)" if value > 0 else "back (towards upright)"
        strength = "full" if abs(value) >= 0.99 else f"{abs(value):.0%}"
        return f"You tilt the can **{way}** at **{strength}** speed."

    def watch_line(self, words: tuple[str, str]) -> str:
        return f"Watch the arm carry the can to its {words[1]} on its own."

    def task_line(self, words: tuple[str, str], has_subgoals: bool) -> str:
        subgoal, goal = words
        if not has_subgoals:
            return f"Let the arm carry the can to the orange **{goal}**."
        return (
            f"Water each **{subgoal}** until it is full (tilt the can over it), then let the arm reach the orange "
            f"**{goal}** with the can upright."
        )

    def steering_line(self) -> str:
        return (
            "Tilt the can with the slider, the hold buttons, or the keys: **L** tilts it to pour, **J** tilts it "
            "back. The arm carries the can by itself."
        )


RENDERER = PlantWateringRenderer()
