"""A whole 30 s teleop trial of the demo study through the served scene: the real 20 Hz clock, the control socket.

A key pressed on the page reaches the trial over ``/scene/control``; the robot must move on every one of the
600 steps, to the last, and the panel must count the time down. (Every trial once froze at step 200.)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy import select
from websockets.sync.client import connect

from server.db.models import Step, Trial
from server.scene.raw_client import RawViserClient
from study.definition import load_study
from study.headless import skip_to
from tests.server.conftest import ADMIN_TOKEN, DEMO_STUDY
from tests.server.live_server import LiveServer, live_server

pytestmark = pytest.mark.slow
DEMO = load_study(DEMO_STUDY)
LIMIT = round(DEMO.teleop.time_limit_s * DEMO.control_rate_hz)


@pytest.fixture
def server(tmp_path) -> Iterator[LiveServer]:  # type: ignore[no-untyped-def]
    with live_server(f"sqlite:///{tmp_path}/full.sqlite3", [DEMO_STUDY.read_text()], ADMIN_TOKEN) as s:
        yield s


def test_a_teleop_trial_steered_by_keys_runs_to_its_time_limit(server: LiveServer) -> None:
    platform = server.platform
    row = platform.join(DEMO.slug)
    with platform.live(row.token) as live:
        skip_to(live.session, "teleop")
    scene = RawViserClient(f"{server.ws_url}/scene/ws", row.token, f"ioda_token={row.token}")
    keys = connect(f"{server.ws_url}/scene/control", additional_headers={"Cookie": f"ioda_token={row.token}"})
    assert scene.wait_text("Time left: **30 s**", 15), scene.texts()[-3:]
    stop = threading.Event()

    def press() -> None:  # L and J in turn, a second each: the robot goes right and left, never off its path
        value = 1.0
        while not stop.is_set():
            keys.send(f'{{"value": {value}}}')
            value = -value
            stop.wait(1.0)

    presser = threading.Thread(target=press, daemon=True)
    presser.start()
    try:
        assert scene.wait_text("Time is up", DEMO.teleop.time_limit_s + DEMO.teleop.countdown_s + 15)
    finally:
        stop.set()
        presser.join(5)
        keys.close()
    platform.writer.flush()
    with platform.sessions() as s:
        trial = s.scalars(select(Trial).where(Trial.participant_id == row.id, Trial.kind == "teleop")).one()
        steps = list(s.scalars(select(Step).where(Step.trial_id == trial.id).order_by(Step.t)))
    assert [st.t for st in steps] == list(range(1, LIMIT + 1))
    x = np.array([st.next_state[0] for st in steps])
    stalled = np.flatnonzero(np.abs(np.diff(np.concatenate([[steps[0].state[0]], x]))) < 1e-6) + 1
    assert not len(stalled), f"the robot stood still at steps {stalled[:10]} while a key was held"
    assert {round(st.user_action[0]) for st in steps} == {-1, 1}
    assert trial.outcome == "timeout" and trial.steering_s == pytest.approx(DEMO.teleop.time_limit_s)
    # the panel counted down once a second, to the last second
    shown = [t for t in scene.texts() if t.startswith("Time left")]
    assert "Time left: **1 s**" in shown and len(set(shown)) >= 30
    gaps = np.diff([st.at.timestamp() for st in steps])
    assert np.median(gaps) == pytest.approx(1 / DEMO.control_rate_hz, abs=0.01)  # the real 20 Hz clock
    scene.close()
    time.sleep(0.1)
