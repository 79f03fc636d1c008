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
from sqlalchemy.orm import Session
from websockets.sync.client import connect

from analysis.exported import read_export
from policies.envs.watering import SPEC
from policies.kinematics import EE_LINK, Arm, pose_table
from server.console import drawing
from server.console.logs import db_trial, export_trial
from server.db.engine import make_engine
from server.db.models import Step, Study, Trial
from server.export import export_study
from server.headless import simulate_study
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


def test_the_console_replays_a_watering_trial_with_its_water_and_the_imagined_tilt(
    viewer: viser.ClientHandle, tmp_path: Path
) -> None:
    """A simulated watering study: the console's log of a teleop trial, from the database and from the export,
    has the whole state (the tilt), the pots with their litres, and the pots' water as the task pours it."""
    url = f"sqlite:///{tmp_path / 'w.sqlite3'}"
    simulate_study(url, WATERING.read_text(), 1)
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            trial_id = conn.execute(select(Trial.id).where(Trial.kind == "teleop").order_by(Trial.id)).scalars().first()
            from_db = db_trial(conn, trial_id)
        with Session(engine) as s, (tmp_path / "export.zip").open("wb") as out:
            export_study(s, s.scalars(select(Study.id)).one(), out)
        study, frames = read_export(tmp_path / "export.zip")
        from_export = export_trial(frames, study["definition_yaml"], trial_id)
    finally:
        engine.dispose()
    for log in (from_db, from_export):
        assert log is not None and log.states.shape == (len(log.t), 5)
        assert [len(sg) for sg in log.subgoals] == [3, 3]  # the pots keep their litres
        assert log.user_axis == 2 and log.policy_axis == 0
        reached, fill = drawing.progress(log.task, log.states, log.subgoals, log.spec)
        first = log.reached()
        assert reached == [f is not None for f in first] and all(0.0 <= f <= 1.0 for f in fill)
    assert np.allclose(from_db.states, from_export.states, atol=1e-6)  # type: ignore[union-attr]
    assert from_db.reached() == from_export.reached()  # type: ignore[union-attr]
    view = RENDERER.console_view(viewer, from_db.start, from_db.goal, from_db.subgoals, from_db.words, trail=True)  # type: ignore[union-attr]
    imagined = [0.5, 0.0, 0.0, 0.5, 0.3]
    view.show([0.5, 0.0, 0.9, 0.5, 0.3], command=1.0, reached=[False, False], imagined=imagined, fill=[0.2, 0.0])
    assert view.ghost.visible and np.allclose(view.ghost.wxyz, tilt_wxyz(0.0))  # the imagined can is upright
    assert np.allclose(view.scene.can.wxyz, tilt_wxyz(0.9))
    view.show([0.5, 0.01, 0.2, 0.5, 0.3], command=0.0, reached=[False, False], imagined=None, fill=[0.2, 0.0])
    assert not view.ghost.visible
