"""The console's pieces without a browser: a trial's log and its gaps, the timeline, a YAML field's line, tickets,
and the same trial read from the database and from its export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from analysis.exported import read_export
from server.console.auth import ConsoleSession, read_ticket, sign_out, ticket
from server.console.fields import field_line
from server.console.logs import TrialLog, db_trial, export_trial, fill
from server.console.replay import timeline
from server.db.models import Step, Trial
from server.settings import Settings
from study.records import StepRecord
from tests.server.conftest import DEMO_STUDY


def log_with(ts: list[int]) -> TrialLog:
    log = TrialLog(1, 1, "teleop", "ioda", 0, "timeout", (0.0, -0.8), (0.0, 0.8), [(0.0, 0.0)], DEMO_STUDY.read_text())
    n = len(ts)
    path = np.stack([np.zeros(n), np.linspace(-0.8, 0.8, n)], axis=1)
    states = np.column_stack([path, np.zeros(n), np.full(n, 0.8)])  # [x, y, goal x, goal y]
    fill(log, t=ts, position=path, states=states, user=np.ones((n, 2)), policy=np.zeros((n, 2)), ood=[False] * n,
         score=np.zeros(n), imagined=np.full((n, 4), np.nan))  # fmt: skip
    return log


@pytest.mark.parametrize(
    ("ts", "gaps"),
    [([1, 2, 3], []), ([1, 2, 6, 7], [(3, 5)]), ([3, 4, 9], [(1, 2), (5, 8)]), ([1, 2, 4], [(3, 3)]), ([], [])],
)
def test_gaps_are_the_missing_step_numbers(ts: list[int], gaps: list[tuple[int, int]]) -> None:
    assert log_with(ts).gaps() == gaps


def test_the_timeline_breaks_at_a_gap_and_marks_the_subgoal() -> None:
    log = log_with([1, 2, 6, 7, 8])
    data, series = timeline(log, 0.5)
    assert len(data) == len(series) == 6
    x = data[0]
    assert list(x) == [1, 2, 3, 6, 7, 8]  # one NaN row opens the gap
    assert np.isnan(data[1][2]) and np.isfinite(data[1][3])
    assert np.nansum(data[5]) == 1.0  # the subgoal at y = 0, reached once
    assert set(data[4][np.isfinite(data[4])]) == {0.5}


def test_a_field_is_found_at_its_line() -> None:
    text = "slug: x\nteleop:\n  time_limit_s: 3\n  trials:\n    - {start: [0, 0]}\n    - {start: [9, 9]}\n"
    assert field_line(text, "teleop.time_limit_s") == 3
    assert field_line(text, "teleop.trials[1].start") == 6
    assert field_line(text, "teleop.missing") == 2  # its nearest parent
    assert field_line(text, "line 4, column 2") == 4
    assert field_line(text, "<study>") is None
    assert field_line("a: [", "a") is None


def test_a_ticket_is_for_its_session_only(client: TestClient, app_settings: Settings) -> None:
    platform = client.app.state.platform  # type: ignore[attr-defined]
    session, _ = ConsoleSession.new(app_settings)
    given = ticket(app_settings, session, {"mode": "live", "participant": 3})
    assert read_ticket(app_settings, platform, given) == {"mode": "live", "participant": 3, "sid": session.id,
                                                          "exp": session.expires}  # fmt: skip
    body, _, signature = given.partition(".")
    assert read_ticket(app_settings, platform, body + "x." + signature) is None
    sign_out(platform, session)
    assert read_ticket(app_settings, platform, given) is None


def test_the_same_trial_from_the_database_and_from_its_export(
    client: TestClient, admin_headers: dict[str, str], tmp_path: Path
) -> None:
    platform = client.app.state.platform  # type: ignore[attr-defined]
    row = platform.join("steering-demo")
    with platform.sessions() as s:
        s.add(Trial(participant_id=row.id, plan_index=9, kind="teleop", condition="ioda", block=1,
                    layout={"start": [0.1, -0.8], "goal": [0.0, 0.8], "subgoals": [[0.5, 0.0]]}))  # fmt: skip
        s.commit()
        trial_id = s.scalars(select(Trial.id)).one()
    for t in (1, 2, 5):
        y = -0.8 + 0.05 * t
        platform.writer.submit(
            StepRecord(
                trial_id=trial_id,
                t=t,
                sim_time=t / 20,
                state=[0.1, y - 0.05, 0.0, 0.8],
                user_action=[0.5, 0.0],
                policy_action=[0.0, 1.0],
                executed_action=[0.5, 1.0],
                condition="ioda",
                ood=t == 5,
                ood_score=0.1 * t,
                imagined_state=[0.3, 0.2, 0.0, 0.8] if t == 5 else None,
                next_state=[0.1, y, 0.0, 0.8],
            )
        )
    platform.writer.flush()
    with platform.engine.connect() as conn:
        from_db = db_trial(conn, trial_id)
    path = tmp_path / "export.zip"
    path.write_bytes(client.get("/admin/studies/steering-demo/export", headers=admin_headers).content)
    study, frames = read_export(path)
    from_export = export_trial(frames, study["definition_yaml"], trial_id)
    for log in (from_db, from_export):
        assert log is not None
        assert log.t.tolist() == [1, 2, 5] and log.gaps() == [(3, 4)]
        assert log.subgoals == [(0.5, 0.0)] and log.block == 1 and log.condition == "ioda"
        assert np.allclose(log.position[:, 1], [-0.75, -0.7, -0.55])
        assert np.isnan(log.imagined[0]).all() and np.allclose(log.imagined[2], [0.3, 0.2, 0.0, 0.8])
        assert log.ood.tolist() == [False, False, True]
    assert from_db.user_axis == 0 and from_db.words == ("checkpoint", "goal")  # type: ignore[union-attr]
    with platform.sessions() as s:
        assert len(s.scalars(select(Step)).all()) == 3
