"""SIGTERM mid-trial (``docker stop``, a rolling restart): no step lost, the participant told, resumed after."""

from __future__ import annotations

import re
from contextlib import ExitStack
from pathlib import Path

import httpx
import pytest
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session
from websockets.sync.client import ClientConnection, connect

from server.bench_platform import LOAD_STUDY, HeadlessParticipant
from server.db.engine import make_engine
from server.db.models import Step, Trial
from server.scene.raw_client import RawViserClient
from server.scene.server import RESTARTING
from tests.deploy.conftest import ioda_serve, nginx_proxy, tool

SHUTDOWN_LIMIT_S = 15.0
"""docker stop waits 10 s by default before it kills; the compose file gives the app 30 s."""
_RECORD = re.compile(r"steps submitted (\d+), written (\d+), rejected (\d+), pending (\d+)")


def _teleop_steps(engine: Engine) -> list[Step]:
    """The steps of the first teleop trial (the test has one participant)."""
    with Session(engine) as s:
        trial = s.scalars(select(Trial).where(Trial.kind == "teleop").order_by(Trial.plan_index)).first()
        if trial is None:
            return []
        return list(s.scalars(select(Step).where(Step.trial_id == trial.id).order_by(Step.t)))


def _scene(base: str, token: str) -> tuple[RawViserClient, ClientConnection]:
    """The participant's scene socket and control socket, through the proxy, steering right."""
    ws = base.replace("http://", "ws://")
    cookie = f"ioda_token={token}"
    control = connect(f"{ws}/scene/control", additional_headers={"Cookie": cookie})
    control.send('{"value": 0.6}')
    return RawViserClient(f"{ws}/scene/ws", token, cookie), control


def test_sigterm_flushes_every_step_tells_the_participant_and_a_restart_resumes(db_url: str, tmp_path: Path) -> None:
    tool("nginx")  # skips now, not after the instance started, if it is missing
    engine = make_engine(db_url)
    with ExitStack() as stack:
        first = stack.enter_context(ioda_serve(db_url, [LOAD_STUDY], tmp_path, "before"))
        first.wait_ready()
        base = stack.enter_context(nginx_proxy([first.url.removeprefix("http://")]))
        person = HeadlessParticipant.join(base, "load-test")
        scene, control = _scene(base, person.token)

        def steps_beyond(n: int) -> bool:
            person.pass_pages()  # the instruction page before teleop, as the participant clicks on
            return len(_teleop_steps(engine)) > n

        assert scene.wait_for(lambda: steps_beyond(20), 30), "the teleop trial did not start"
        code, seconds = first.terminate()
        assert code == 0, first.log.read_text()[-3000:]
        assert seconds < SHUTDOWN_LIMIT_S
        # The participant was told while the socket was still open, and the page shows the pause meanwhile.
        assert scene.wait_text(RESTARTING, 5)
        assert scene.closed.wait(5)
        paused = httpx.get(f"{base}/session", cookies={"ioda_token": person.token}, timeout=10)
        assert paused.status_code == 503 and "paused" in paused.text and paused.headers["Retry-After"] == "15"

        # Every step the server produced is in the database, exactly once and without a gap.
        record = _RECORD.search(first.log.read_text())
        assert record is not None, first.log.read_text()[-3000:]
        submitted, written, rejected, pending = map(int, record.groups())
        before = _teleop_steps(engine)
        ts = [st.t for st in before]
        assert ts == list(range(1, len(ts) + 1))
        with Session(engine) as s:
            logged = len(s.scalars(select(Step.id)).all())
            trial = s.get(Trial, before[0].trial_id)
            assert trial is not None and trial.last_step == ts[-1] and trial.outcome is None  # stopped mid-trial
        assert submitted == written == logged and rejected == pending == 0

        # A restarted instance (same ports, as a container restarts) resumes the trial where it stopped.
        second = stack.enter_context(ioda_serve(db_url, [LOAD_STUDY], tmp_path, "after", ports=first.ports))
        second.wait_ready()
        scene.close()
        control.close()
        scene, control = _scene(base, person.token)
        assert scene.wait_text("(resumed)", 20)
        assert scene.wait_for(lambda: steps_beyond(len(before) + 5), 20)
        after = _teleop_steps(engine)
        assert [st.t for st in after] == list(range(1, len(after) + 1))
        assert after[len(before)].state[:2] == pytest.approx(before[-1].next_state[:2])
        scene.close()
        control.close()
    engine.dispose()
    print(f"\nSIGTERM: {written} steps flushed ({len(before)} of the running trial), exit 0 after {seconds:.2f} s")
