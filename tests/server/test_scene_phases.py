"""Every phase through the live scene, not a bypass: the HTTP pages, the scene's websocket and the control socket.

A headless participant (the raw viser client the benchmarks use) watches the rollouts, clicks its predictions
and presses Next, steers the practice try and the teleop trials with keys, and answers on the page. Then the
resumes: at every phase a reload or a restart can hit, on the SQLite store (the store is what resumes).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select
from websockets.sync.client import connect

from server.db import crud
from server.db.models import Participant, Prediction, Step, Trial
from server.scene.raw_client import RawViserClient
from server.store import watched_episodes
from study.definition import load_study
from study.headless import skip_to
from tests.server.conftest import ADMIN_TOKEN, DEMO_STUDY
from tests.server.live_server import LiveServer, live_server

PHASES_STUDY = Path(__file__).with_name("phases-study.yaml")
SLUG = "scene-phases"


@pytest.fixture
def db_file(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path}/phases.sqlite3"


@pytest.fixture
def server(db_file: str) -> Iterator[LiveServer]:
    with live_server(db_file, [PHASES_STUDY.read_text(), DEMO_STUDY.read_text()], ADMIN_TOKEN) as s:
        yield s


class Browser:
    """What a participant's browser does: the page's HTTP calls, the scene's socket, the keys' socket."""

    def __init__(self, server: LiveServer, slug: str = SLUG) -> None:
        self.server = server
        self.http = httpx.Client(base_url=server.url, follow_redirects=True, timeout=30)
        assert self.http.get(f"/join/{slug}").status_code == 200  # the consent page: nothing is created yet
        assert self.http.post("/api/session/consent").status_code == 200  # a person agrees: a seat, a token
        self.token = self.http.cookies["ioda_token"]
        self.scene: RawViserClient | None = None
        self.keys = None

    def state(self) -> dict:  # type: ignore[type-arg]
        return self.http.get("/api/session").json()  # type: ignore[no-any-return]

    def open_scene(self) -> RawViserClient:
        self.scene = RawViserClient(f"{self.server.ws_url}/scene/ws", self.token, f"ioda_token={self.token}")
        return self.scene

    def key(self, value: float) -> None:
        if self.keys is None:
            cookie = {"Cookie": f"ioda_token={self.token}"}
            self.keys = connect(f"{self.server.ws_url}/scene/control", additional_headers=cookie)
        self.keys.send(f'{{"value": {value}}}')

    def wait_phase(self, phase: str, timeout: float = 30) -> dict:  # type: ignore[type-arg]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            state = self.state()
            if state["phase"] == phase:
                return state
            time.sleep(0.1)
        raise AssertionError(f"never reached {phase}; at {self.state()['phase']}")

    def close(self) -> None:
        if self.scene is not None:
            self.scene.close()
        if self.keys is not None:
            self.keys.close()
        self.http.close()


def _rows(server: LiveServer, model, *where):  # type: ignore[no-untyped-def]
    server.platform.writer.flush()
    with server.platform.sessions() as s:
        return list(s.scalars(select(model).where(*where)))


def _steps(server: LiveServer, trial_id: int) -> list[Step]:
    server.platform.writer.flush()
    with server.platform.sessions() as s:
        return list(s.scalars(select(Step).where(Step.trial_id == trial_id).order_by(Step.t)))


def test_every_phase_through_the_live_scene(server: LiveServer) -> None:
    b = Browser(server)
    assert b.state()["phase"] == "instructions"
    b.http.post("/api/session/continue")
    scene = b.open_scene()
    assert scene.wait_text("Rollout 1 of 2", 15) and scene.wait_text("Rollout 2 of 2", 30)
    b.wait_phase("instructions")
    b.http.post("/api/session/continue")
    assert scene.wait_text("Prediction 1 of 2", 15)
    scene.click_plane(0.1, -0.2)
    assert scene.wait_text("Here is where the robot actually went", 10)
    time.sleep(2.0)
    assert b.state()["phase"] == "prediction", "the outcome moved on by itself, without Next"
    scene.press("Next")
    assert scene.wait_text("Prediction 2 of 2", 10)
    scene.click_plane(0.6, -0.3)
    assert scene.wait_text("Thanks! Press **Next**", 10)
    scene.press("Next")
    b.wait_phase("instructions")
    b.http.post("/api/session/continue")
    assert scene.wait_text("Practice — this try does not count", 15)
    b.key(1.0)  # held through the countdown: it steers at "go"
    for block in range(2):
        b.wait_phase("questionnaire", 30)
        assert scene.wait_text("Time is up", 5)
        b.http.post("/api/session/answers", json={"predictable": 3 + block})
    state = b.wait_phase("done", 10)
    assert state["completion"] == {"code": "PHASES-OK"}

    pid = _rows(server, Participant)[0].id
    trials = _rows(server, Trial, Trial.participant_id == pid)
    kinds = sorted(t.kind for t in trials)
    assert kinds == ["familiarisation"] * 2 + ["practice"] + ["prediction"] * 2 + ["teleop"] * 2
    preds = _rows(server, Prediction, Prediction.participant_id == pid)
    assert [p.clicked for p in preds] == [pytest.approx([0.1, -0.2]), pytest.approx([0.6, -0.3])]
    for t in trials:
        if t.kind in ("practice", "teleop"):
            steps = _steps(server, t.id)
            limit = 2 * 20 if t.kind == "practice" else 4 * 20
            assert [s.t for s in steps] == list(range(1, limit + 1)) and t.outcome == "timeout"
            assert all(s.user_action[0] == 1.0 for s in steps), "the held key did not steer every step"
    b.close()


def test_a_rollout_watched_in_part_is_shown_again_and_not_counted(server: LiveServer) -> None:
    b = Browser(server, DEMO_STUDY_SLUG)
    b.http.post("/api/session/continue")
    first = b.open_scene()
    assert first.wait_text("Rollout 1 of 20", 15)
    time.sleep(1.0)  # part of the way
    first.close()
    time.sleep(0.5)
    assert not _rows(server, Trial, Trial.kind == "familiarisation"), "a rollout watched in part was logged"
    second = b.open_scene()
    assert second.wait_text("Rollout 1 of 20", 15)
    assert second.wait_text("Rollout 2 of 20", 40)
    with server.platform.sessions() as s:
        pid = _rows(server, Participant)[0].id
        assert len(watched_episodes(s, pid)) == 1
    second.close()
    b.close()


DEMO_STUDY_SLUG = load_study(DEMO_STUDY).slug


def _to(server: LiveServer, b: Browser, phase: str) -> None:
    with server.platform.live(b.token) as live:
        skip_to(live.session, phase)


def test_a_reload_during_the_countdown_starts_the_same_trial_from_its_start(server: LiveServer) -> None:
    b = Browser(server, DEMO_STUDY_SLUG)
    _to(server, b, "teleop")
    first = b.open_scene()
    assert first.wait_text("# 3", 15)
    first.close()  # during the countdown: no step yet
    time.sleep(0.3)
    second = b.open_scene()
    assert second.wait_text("# 2", 15)
    assert not any("(resumed)" in t for t in second.texts()), "a trial with no step is not a resumed one"
    assert second.wait_text("Steer left and right", 10)
    trial = _rows(server, Trial, Trial.kind == "teleop")
    assert len(trial) == 1
    assert second.wait_for(lambda: len(_steps(server, trial[0].id)) >= 5, 10)
    assert [s.t for s in _steps(server, trial[0].id)][:5] == [1, 2, 3, 4, 5]
    second.close()
    b.close()


@pytest.mark.slow
def test_a_reload_after_step_200_continues_the_trial_and_the_robot_moves(server: LiveServer) -> None:
    b = Browser(server, DEMO_STUDY_SLUG)
    _to(server, b, "teleop")
    first = b.open_scene()
    assert first.wait_text("Steer left and right", 15)
    b.key(1.0)
    trial = _rows(server, Trial, Trial.kind == "teleop")[0]
    assert first.wait_for(lambda: len(_steps(server, trial.id)) >= 210, 20)  # past the old 200-step freeze
    first.close()
    time.sleep(0.3)
    before = _steps(server, trial.id)
    second = b.open_scene()
    assert second.wait_text("(resumed)", 15)
    b.key(-1.0)  # steer back from the wall
    assert second.wait_for(lambda: len(_steps(server, trial.id)) >= len(before) + 40, 15)
    after = _steps(server, trial.id)
    assert [s.t for s in after] == list(range(1, len(after) + 1))
    assert after[len(before)].state[:2] == pytest.approx(before[-1].next_state[:2])  # where it stopped
    later = after[len(before) + 20 :]
    assert all(s.next_state[0] < s.state[0] for s in later), "the robot did not move after the reload"
    second.close()
    b.close()


def test_a_trial_whose_last_step_was_logged_before_a_crash_ends_without_a_601st(server: LiveServer) -> None:
    """The process died after step 600 was written and before the trial was closed: the trial comes back ended."""
    b = Browser(server, DEMO_STUDY_SLUG)
    _to(server, b, "teleop")
    with server.platform.live(b.token) as live:
        trial = live.session.start_teleop()
        while not trial.done:
            server.platform.store.steps.submit(trial.tick([1.0, 0.0])[0])
        limit = trial.max_steps
        server.platform.forget(live.session.participant.id)  # as a restart: memory gone, the rows stay
    scene = b.open_scene()
    assert scene.wait_text("Time is up", 15)
    b.wait_phase("teleop")
    assert scene.wait_text("trial 2 of", 10)
    steps = _steps(server, trial.trial_id)
    assert len(steps) == limit and steps[-1].t == limit
    assert _rows(server, Trial, Trial.id == trial.trial_id)[0].outcome == "timeout"
    scene.close()
    b.close()


def test_a_prediction_clicked_before_a_reload_shows_its_outcome_again_and_is_kept_once(server: LiveServer) -> None:
    b = Browser(server)
    _to(server, b, "prediction")
    first = b.open_scene()
    assert first.wait_text("Prediction 1 of 2", 15)
    first.click_plane(0.2, 0.0)
    assert first.wait_text("Here is where the robot actually went", 10)
    first.close()  # before Next
    second = b.open_scene()
    assert second.wait_text("Here is where the robot actually went", 15), "the outcome was not shown again"
    second.press("Next")
    assert second.wait_text("Prediction 2 of 2", 10)
    assert len(_rows(server, Prediction)) == 1
    second.close()
    b.close()


def test_a_restart_on_another_instance_resumes_the_trial(db_file: str, server: LiveServer) -> None:
    b = Browser(server, DEMO_STUDY_SLUG)
    _to(server, b, "teleop")
    first = b.open_scene()
    assert first.wait_text("Steer left and right", 15)
    b.key(-1.0)
    trial = _rows(server, Trial, Trial.kind == "teleop")[0]
    assert first.wait_for(lambda: len(_steps(server, trial.id)) >= 30, 20)
    with live_server(db_file, [DEMO_STUDY.read_text()], ADMIN_TOKEN) as other:
        server.app.state.scene.pause()  # instance 1 stops (as on SIGTERM): the participant is told, steps flushed
        server.platform.writer.flush()
        first.close()
        before = _steps(server, trial.id)
        moved = Browser.__new__(Browser)  # the same browser, its cookie, now answered by the other instance
        moved.server, moved.http = other, httpx.Client(base_url=other.url, cookies={"ioda_token": b.token}, timeout=30)
        moved.token, moved.scene, moved.keys = b.token, None, None
        scene = moved.open_scene()
        assert scene.wait_text("(resumed)", 15)
        moved.key(1.0)
        assert scene.wait_for(lambda: len(_steps(other, trial.id)) >= len(before) + 20, 15)
        after = _steps(other, trial.id)
        assert [s.t for s in after] == list(range(1, len(after) + 1))
        assert after[len(before)].state[:2] == pytest.approx(before[-1].next_state[:2])
        moved.close()
    b.close()


def test_withdrawal_stops_a_connected_participants_scene(server: LiveServer) -> None:
    b = Browser(server, DEMO_STUDY_SLUG)
    _to(server, b, "teleop")
    scene = b.open_scene()
    assert scene.wait_text("Steer left and right", 15)
    trial = _rows(server, Trial, Trial.kind == "teleop")[0]
    assert scene.wait_for(lambda: len(_steps(server, trial.id)) >= 10, 10)
    pid = _rows(server, Participant)[0].id
    admin = httpx.delete(f"{server.url}/admin/participants/{pid}", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"})
    assert admin.status_code == 204, admin.text
    assert scene.wait_text("You have withdrawn from this study", 10)
    time.sleep(0.5)
    server.platform.writer.flush()
    with server.platform.sessions() as s:
        assert s.scalar(select(func.count()).select_from(Step)) == 0  # nothing of theirs, nor written after
    assert not server.app.state.scene.scenes or all(sc.stopped.is_set() for sc in server.app.state.scene.scenes)
    b.close()


def test_the_idle_sweep_spares_connected_and_polling_participants(
    db_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # 3 s of idle time and a sweep every 0.5 s: the real sweep loop, at a test's time scale
    monkeypatch.setenv("IODA_ABANDON_AFTER_MINUTES", "0.05")
    monkeypatch.setenv("IODA_SWEEP_EVERY_S", "0.5")
    with live_server(db_file, [PHASES_STUDY.read_text()], ADMIN_TOKEN) as server:
        connected, polling, gone = (Browser(server) for _ in range(3))
        connected.http.post("/api/session/continue")
        scene = connected.open_scene()  # in the scene, sending nothing over HTTP
        assert scene.wait_text("Rollout", 10)
        deadline = time.monotonic() + 8
        while time.monotonic() < deadline:  # the page's long poll, as an open tab does
            polling.http.get("/api/session", params={"after": 1, "wait": 1})
        with server.platform.sessions() as s:
            status = {
                b.token: crud.get_participant_by_token(session=s, token=b.token).status
                for b in (connected, polling, gone)
            }  # type: ignore[union-attr]
        assert [status[b.token] for b in (connected, polling, gone)] == ["active", "active", "abandoned"], status
        for b in (connected, polling, gone):
            b.close()
