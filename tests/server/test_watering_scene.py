"""The watering study's arm scene, served: the drawn arm holds the can where the state says (its frames composed as
the browser composes them, against pybullet's forward kinematics), a whole teleop trial through the control socket
tilts the can, pours and waters a pot, and a resumed trial is drawn tilted, with its water."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
from sqlalchemy import select
from websockets.sync.client import connect

from policies.envs.watering import SPEC
from policies.kinematics import EE_LINK, Arm, pose_table
from server.db.models import Step, Trial
from server.scene.arm import ROOT, ArmNodes, panda
from server.scene.raw_client import RawViserClient
from server.scene.tasks.plant_watering import RENDERER, tilt_wxyz
from study.definition import load_study
from study.headless import skip_to
from tests.server.conftest import ADMIN_TOKEN
from tests.server.live_server import LiveServer, live_server

WATERING = Path(__file__).resolve().parents[2] / "frontend_assets" / "studies" / "watering.yaml"
STUDY = load_study(WATERING.read_text())


@pytest.fixture(scope="module")
def viewer() -> Iterator[viser.ClientHandle]:
    """A viser server with one raw client connected: scene calls run as in a served study."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    ready = threading.Event()
    clients: list[viser.ClientHandle] = []
    server.on_client_connect(lambda c: (clients.append(c), ready.set()))
    raw = RawViserClient(f"ws://127.0.0.1:{server.get_port()}", None, record=False)
    assert ready.wait(10)
    yield clients[0]
    raw.close()
    server.stop()


def _world(frames: dict[str, viser.SceneNodeHandle], name: str) -> np.ndarray:
    """A frame's pose in the world, composed from its ancestors' as the browser's scene graph composes them."""
    pose = np.eye(4)
    parts = name.strip("/").split("/")
    for i in range(1, len(parts) + 1):
        node = "/" + "/".join(parts[:i])
        if node not in frames:
            continue
        local = np.eye(4)
        local[:3, :3] = viser.transforms.SO3(np.asarray(frames[node].wxyz)).as_matrix()
        local[:3, 3] = frames[node].position
        pose = pose @ local
    return pose


def test_the_drawn_arm_holds_the_can_where_the_state_says(viewer: viser.ClientHandle) -> None:
    """The hand-written pose update (joint origins turned about their axes) against pybullet's forward kinematics."""
    nodes = ArmNodes(viewer)
    all_frames, _ = panda()
    scene_handles = viewer.scene._handle_from_node_name  # type: ignore[attr-defined]
    frames = {f.name: scene_handles[f.name] for f in all_frames} | {ROOT: nodes.root}
    grasp = next(f.name for f in all_frames if f.name.endswith(EE_LINK + "_hand"))
    table, arm, rng = pose_table(), Arm(), np.random.default_rng(3)
    try:
        for _ in range(25):
            xy, theta = rng.uniform(SPEC.low, SPEC.high), rng.uniform(0.0, SPEC.max_tilt)
            joints = table(xy, theta)
            nodes.pose(joints)
            drawn = _world(frames, grasp)
            position, quaternion = arm.forward(joints)
            assert np.linalg.norm(drawn[:3, 3] - position) < 1e-4, (xy, theta)
            x, y, z, w = quaternion
            turned = viser.transforms.SO3(np.array([w, x, y, z])).inverse() @ viser.transforms.SO3.from_matrix(
                drawn[:3, :3]
            )
            assert np.linalg.norm(turned.log()) < 1e-3
    finally:
        arm.close()


def test_a_resumed_trial_is_drawn_with_its_tilt_and_its_water(viewer: viser.ClientHandle) -> None:
    scene = RENDERER.scene(
        viewer,
        [0.5, -0.3],
        [0.5, 0.3],
        [[0.38, -0.08, 0.1], [0.38, 0.14, 0.1]],
        path=np.array([[0.5, -0.3], [0.5, -0.2], [0.5, -0.1]]),
        reached=[True, False],
        fill=[1.0, 0.4],
        state=[0.5, -0.1, 0.8, 0.5, 0.3],
    )
    np.testing.assert_allclose(scene.can.wxyz, tilt_wxyz(0.8), atol=1e-9)
    assert scene.stream.visible  # 0.8 rad is past the pouring angle
    heights = [water.height for water, _, _ in scene.pots]
    assert heights[0] > 2 * heights[1] > 0.01
    assert [text.text for _, text, _ in scene.pots] == ["flower pot 1 · watered ✓", "flower pot 2 · 40%"]
    scene.move([0.5, -0.1, 0.1, 0.5, 0.3], reached=[True, False], fill=[1.0, 0.4])
    assert not scene.stream.visible  # upright again: no water


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    with live_server(f"sqlite:///{tmp_path}/watering.sqlite3", [WATERING.read_text()], ADMIN_TOKEN) as s:
        yield s


def _orientations(scene: RawViserClient, name: str) -> list[tuple[float, ...]]:
    with scene.lock:
        found = [m for m in scene.messages if m.get("type") == "SetOrientationMessage" and m.get("name") == name]
    return [tuple(m["wxyz"]) for m in found]


def test_a_watering_trial_through_the_served_scene_pours_and_waters_a_pot(server: LiveServer) -> None:
    """The practice try, steered over the control socket as the keys steer it: tilt over the pot, then back."""
    platform = server.platform
    row = platform.join(STUDY.slug)
    with platform.live(row.token) as live:
        skip_to(live.session, "practice")
    scene = RawViserClient(f"{server.ws_url}/scene/ws", row.token, f"ioda_token={row.token}")
    keys = connect(f"{server.ws_url}/scene/control", additional_headers={"Cookie": f"ioda_token={row.token}"})
    assert scene.wait_text("Time left", 15), scene.texts()[-3:]
    assert scene.wait_text("L** tilts it to pour", 10)
    live_scene = server.app.state.scene.scenes[0]  # type: ignore[attr-defined]
    with scene.lock:
        labels = {(m.get("props") or {}).get("label") for m in scene.messages if m.get("type") == "GuiButtonMessage"}
    assert {"◀ Hold to tilt back", "Hold to tilt to pour ▶"} <= labels
    deadline = time.monotonic() + STUDY.teleop.countdown_s + 20
    value = 0.0

    def watered() -> bool:
        with scene.lock:
            return any("Flower pot watered!" in str(m) for m in scene.messages if "Notification" in m.get("type", ""))

    while time.monotonic() < deadline and not watered():
        trial = live_scene.trial
        if trial is not None and trial.t > 0:
            env = trial.env
            over = bool(np.linalg.norm(env.pos[0] + SPEC.spout_offset - env.subgoals[0, 0, :2]) < SPEC.pot_radius)
            want = 1.0 if over and not env.reached[0, 0] else -1.0
            if want != value:
                keys.send(f'{{"value": {want}}}')
                value = want
        time.sleep(0.05)
    keys.close()
    assert watered(), "no watered notification"
    # The can was drawn tilted (its orientation messages), and the water stream shown while it poured.
    tilts = [2 * np.arcsin(-q[2]) for q in _orientations(scene, "/task/can")]
    assert max(tilts) > SPEC.pour_angle + 0.2
    with scene.lock:
        shown = [m for m in scene.messages if m.get("name") == "/task/stream" and "visible" in str(m)]
    assert shown, "the stream was never shown"
    # The arm's joints were sent as it moved, and only the arm's 7 turning joints (a fixed one only once, when added).
    with scene.lock:
        names = [m["name"] for m in scene.messages if m.get("type") == "SetOrientationMessage"]
    turned = {n for n in names if n.startswith(ROOT) and names.count(n) > 1}
    assert sorted(n.rsplit("/", 1)[-1] for n in turned) == [f"panda_joint{i}" for i in range(1, 8)]
    platform.writer.flush()
    with platform.sessions() as s:
        trial_row = s.scalars(select(Trial).where(Trial.participant_id == row.id, Trial.kind == "practice")).one()
        steps = list(s.scalars(select(Step).where(Step.trial_id == trial_row.id).order_by(Step.t)))
    assert [st.t for st in steps] == list(range(1, len(steps) + 1))
    assert max(st.next_state[2] for st in steps) > SPEC.pour_angle
    scene.close()
