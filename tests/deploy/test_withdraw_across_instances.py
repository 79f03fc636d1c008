"""A participant withdrawn through one instance, while live on another, stops there within seconds.

Two ``ioda serve`` processes on one PostgreSQL database, as the compose stack runs them. The participant steers a
teleop trial on the second instance; the experimenter's DELETE reaches the first. The second instance sees it in
the database, stops the participant's scene (telling them so), and nothing of theirs is written afterwards.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.bench_platform import HeadlessParticipant
from server.db.engine import make_engine
from server.db.models import Participant, Step
from server.pages import WITHDRAWN
from server.scene.raw_client import RawViserClient
from tests.deploy.conftest import ADMIN_TOKEN, ioda_serve

pytestmark = pytest.mark.postgres
STUDY = Path(__file__).with_name("withdraw-study.yaml")


def test_a_withdrawal_on_one_instance_stops_the_scene_on_the_other(postgres_url: str, tmp_path: Path) -> None:
    engine = make_engine(postgres_url)
    with ExitStack() as stack:
        first, second = (
            stack.enter_context(ioda_serve(postgres_url, [STUDY], tmp_path, f"app{i}")) for i in (1, 2)
        )
        first.wait_ready()
        second.wait_ready()
        person = HeadlessParticipant.join(second.url, "withdraw-test")  # consents on the second instance
        scene = RawViserClient(
            f"{second.url.replace('http://', 'ws://')}/scene/ws", person.token, f"ioda_token={person.token}"
        )
        with Session(engine) as s:
            pid = s.scalars(select(Participant.id).where(Participant.token == person.token)).one()

        def steps() -> int:
            with Session(engine) as s:
                return int(s.scalar(select(func.count()).select_from(Step)) or 0)

        deadline = time.monotonic() + 60
        while not any("Steer left and right" in t for t in scene.texts()) and time.monotonic() < deadline:
            person.pass_pages()  # the teleop instructions, once the rollout is watched
            time.sleep(0.3)
        assert scene.wait_text("Steer left and right", 5), scene.texts()[-3:]
        assert scene.wait_for(lambda: steps() > 20, 20), "the trial is not logging steps"
        withdrawn_at = time.monotonic()
        answer = httpx.delete(
            f"{first.url}/admin/participants/{pid}", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}
        )
        assert answer.status_code == 204, answer.text
        assert scene.wait_text(WITHDRAWN, 10), "the other instance kept showing the participant their session"
        stopped_after = time.monotonic() - withdrawn_at
        time.sleep(1.0)  # anything still in the second instance's writer has had its flush
        with Session(engine) as s:
            assert s.get(Participant, pid) is None
        assert steps() == 0, "a step of the withdrawn participant was written after the withdrawal"
        assert pid not in {e["participant_id"] for e in second.admin("sessions")}
        print(f"\nthe second instance stopped the scene {stopped_after:.1f} s after the withdrawal")
        scene.close()
    engine.dispose()
