"""Two app instances share one PostgreSQL database behind nginx, as the compose stack runs them.

40 headless participants join through the proxy at once, are split across the instances by their token
cookie, and go through the study (familiarisation, then one teleop trial per condition over the scene socket
and the control socket). The counterbalancing stays balanced across instances, no seat is handed out twice,
and every step the instances produced is in the database exactly once, and every participant finishes.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.bench_platform import HeadlessParticipant
from server.db.engine import make_engine
from server.db.models import Participant, Seat, Step, Trial
from study.definition import load_study
from study.design import condition_order, square_size
from tests.deploy.conftest import DEPLOY_STUDY, ioda_serve, nginx_proxy, tool

PARTICIPANTS = 40
pytestmark = pytest.mark.postgres


def test_forty_participants_split_across_two_instances_stay_balanced(postgres_url: str, tmp_path: Path) -> None:
    tool("nginx")  # skips now, not after the instances started, if it is missing
    started = time.perf_counter()
    definition = load_study(DEPLOY_STUDY.read_text())
    engine = make_engine(postgres_url)

    def completed() -> set[int]:
        with Session(engine) as s:
            return set(s.scalars(select(Participant.id).where(Participant.status == "completed")))

    with ExitStack() as stack:
        # Both start at once, so they also migrate the empty schema at once (an advisory lock orders them).
        instances = [stack.enter_context(ioda_serve(postgres_url, [DEPLOY_STUDY], tmp_path, f"app{i}")) for i in (1, 2)]
        for instance in instances:
            instance.wait_ready()
        base = stack.enter_context(nginx_proxy([i.url.removeprefix("http://") for i in instances]))

        with ThreadPoolExecutor(PARTICIPANTS) as pool:  # every arrival at once: the seat assignment's worst case
            people = list(pool.map(lambda _: HeadlessParticipant.join(base, definition.slug), range(PARTICIPANTS)))
        stop = threading.Event()
        threads = [threading.Thread(target=p.run, args=(stop,), daemon=True) for p in people]
        for thread in threads:
            thread.start()
        deadline = time.monotonic() + 90
        while len(completed()) < PARTICIPANTS and time.monotonic() < deadline:
            time.sleep(0.5)
        stop.set()
        for thread in threads:
            thread.join(15)
        statuses = [i.admin("status") for i in instances]
        sessions = [{e["participant_id"] for e in i.admin("sessions")} for i in instances]
        with Session(engine) as s:
            rows = {row.token: row for row in s.scalars(select(Participant))}

        # Take-over: with the first instance stopped, its participants' requests reach the second one,
        # which loads them from the database.
        codes = [instances[0].terminate()[0]]
        moved = rows[next(p.token for p in people if rows[p.token].id in sessions[0])]
        state = httpx.get(f"{base}/api/session", cookies={"ioda_token": moved.token}, timeout=30)
        assert state.status_code == 200 and state.json()["phase"] == moved.phase
        assert moved.id in {e["participant_id"] for e in instances[1].admin("sessions")}
        codes.append(instances[1].terminate()[0])
    errors = [line for i in instances for line in i.log.read_text().splitlines() if line.startswith("ERROR")]
    assert codes == [0, 0], errors  # SIGTERM under load: both exit cleanly

    participants = list(rows.values())
    assert len(participants) == PARTICIPANTS
    # Sticky: every participant's requests and sockets reached one instance only, and both took a share.
    split = [len(ids) for ids in sessions]
    assert not sessions[0] & sessions[1]
    assert sessions[0] | sessions[1] == {p.id for p in participants}
    assert min(split) >= PARTICIPANTS // 5, split

    with Session(engine) as s:
        # No seat twice, arrival order without gaps, and the Latin square's cells as even as 40 arrivals allow.
        seats = s.scalars(select(Seat)).all()
        assert sorted(seat.seat_index for seat in seats) == list(range(PARTICIPANTS))
        assert sorted(p.seat_index for p in participants) == list(range(PARTICIPANTS))
        assert len({seat.participant_id for seat in seats}) == PARTICIPANTS
        square = square_size(len(definition.conditions))
        cells = Counter(seat.cell for seat in seats)
        assert cells == {c: PARTICIPANTS // square + (c < PARTICIPANTS % square) for c in range(square)}
        for p in participants:
            assert p.condition_order == condition_order(definition, p.seat_index)

        # Steps: every teleop trial holds t = 1..last exactly once, a finished one ended by its goal or its
        # time limit, and the instances wrote exactly what they produced.
        done = completed()
        max_steps = round(definition.teleop.time_limit_s * definition.control_rate_hz)
        teleop = s.scalars(select(Trial).where(Trial.kind == "teleop")).all()
        assert Counter(t.participant_id for t in teleop if t.participant_id in done) == dict.fromkeys(
            done, len(definition.conditions)
        )
        for trial in teleop:
            ts = s.scalars(select(Step.t).where(Step.trial_id == trial.id).order_by(Step.t)).all()
            assert ts == list(range(1, len(ts) + 1)) and (ts[-1] if ts else None) == trial.last_step, trial.id
            if trial.participant_id in done:
                assert trial.outcome == "success" or (trial.outcome == "timeout" and len(ts) == max_steps), trial.id
        logged = s.scalar(select(func.count()).select_from(Step))
    engine.dispose()
    writers = [status["writer"] for status in statuses]
    assert all(w["rejected"] == 0 and w["pending"] == 0 for w in writers), writers
    assert sum(w["written"] for w in writers) == sum(w["submitted"] for w in writers) == logged

    stuck = PARTICIPANTS - len(done)
    print(f"\n{PARTICIPANTS} participants: {split} per instance, cells {dict(sorted(cells.items()))}, ", end="")
    print(f"{logged} steps logged = written, {stuck} unfinished, {time.perf_counter() - started:.1f} s")
    assert not stuck, f"{stuck} participant(s) did not finish within 90 s; the instances' errors: {errors}"
