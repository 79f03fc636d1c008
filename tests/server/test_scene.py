"""The scene through the real server: token checks, resume after a dropped connection, takeover."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import select
from websockets.exceptions import InvalidStatus

from server.db.models import Event, Step, Trial
from server.scene.raw_client import RawViserClient
from server.scene.server import NO_ACCESS, TAKEN_OVER
from study.headless import skip_to
from tests.server.conftest import ADMIN_TOKEN, DEMO_STUDY
from tests.server.live_server import LiveServer, live_server


@pytest.fixture
def server(db_url: str) -> Iterator[LiveServer]:
    with live_server(db_url, [DEMO_STUDY.read_text()], ADMIN_TOKEN) as s:
        yield s


def _client(server: LiveServer, token: str | None) -> RawViserClient:
    cookie = f"ioda_token={token}" if token else None
    return RawViserClient(f"{server.ws_url}/scene/ws", token, cookie)


def _steps(server: LiveServer, trial_id: int) -> list[Step]:
    server.platform.writer.flush()
    with server.platform.sessions() as s:
        return list(s.scalars(select(Step).where(Step.trial_id == trial_id).order_by(Step.t)))


def test_a_socket_without_a_valid_token_reaches_nothing(server: LiveServer) -> None:
    for token in (None, "not-a-token"):
        with pytest.raises(InvalidStatus):  # refused by the proxy before viser sees it
            _client(server, token)
    # Straight at viser's loopback port with a wrong token: one sentence, nothing of any study.
    direct = RawViserClient(f"ws://127.0.0.1:{server.settings.viser_port}", "not-a-token")
    assert direct.wait_text(NO_ACCESS, 10)
    assert not any("rollout" in t.lower() or "robot" in t.lower() for t in direct.texts())
    assert not any(m.get("type", "").endswith("CylinderMessage") for m in direct.messages)
    direct.close()


def test_teleop_resumes_after_a_dropped_connection(server: LiveServer) -> None:
    platform = server.platform
    row = platform.join("steering-demo")
    with platform.live(row.token) as live:
        skip_to(live.session, "teleop")
    first = _client(server, row.token)
    assert first.wait_text("trial 1 of", 15)
    platform.set_command(row.token, 1.0)
    with platform.sessions() as s:
        trial = s.scalars(select(Trial).where(Trial.participant_id == row.id, Trial.kind == "teleop")).one()
    assert first.wait_for(lambda: len(_steps(server, trial.id)) >= 15, 20)
    first.close()  # the connection drops mid-trial
    assert first.closed.wait(5)
    before = _steps(server, trial.id)

    second = _client(server, row.token)
    assert second.wait_text("(resumed)", 15)
    assert second.wait_for(lambda: len(_steps(server, trial.id)) > len(before) + 5, 20)
    after = _steps(server, trial.id)
    ts = [st.t for st in after]
    assert ts == list(range(1, len(ts) + 1))  # no gap, no duplicate: one trial, continued
    resumed = after[len(before)]
    assert resumed.state[:2] == pytest.approx(before[-1].next_state[:2])
    second.close()
    with platform.sessions() as s:
        kinds = [e.kind for e in s.scalars(select(Event).where(Event.participant_id == row.id).order_by(Event.id))]
    # viser may see the second tab connect before it notices the first one is gone: order those freely.
    assert kinds[0] == "connect" and kinds.count("connect") == 2 and "disconnect" in kinds


def test_a_second_tab_takes_over_and_the_first_is_told(server: LiveServer) -> None:
    row = server.platform.join("steering-demo")
    with server.platform.live(row.token) as live:
        live.session.accept()  # consent
        live.session.accept()  # instructions
    first = _client(server, row.token)
    assert first.wait_text("Rollout 1 of", 15)
    second = _client(server, row.token)
    assert first.wait_text(TAKEN_OVER, 15)
    assert second.wait_text("Rollout ", 15)
    first.close()
    second.close()


def test_out_of_range_control_values_get_a_clear_error(server: LiveServer) -> None:
    from websockets.sync.client import connect

    row = server.platform.join("steering-demo")
    ws = connect(f"{server.ws_url}/scene/control", additional_headers={"Cookie": f"ioda_token={row.token}"})
    for bad in ('{"value": 7}', '{"value": "NaN"}', '{"nope": 1}', "not json"):
        ws.send(bad)
        assert "a number from -1 to 1" in ws.recv(timeout=5)
    ws.send('{"value": 0.5}')
    ws.close()
    with server.platform.live(row.token) as live:
        assert live.command[0] == 0.0  # the close released the key: the robot is not left steering
    with pytest.raises(InvalidStatus):
        connect(f"{server.ws_url}/scene/control", additional_headers={"Cookie": "ioda_token=forged"})
