"""``ioda simulate-study`` typed as a user types it, on SQLite and PostgreSQL: the rows it leaves."""

from __future__ import annotations

from collections import Counter

from sqlalchemy import create_engine, func, select

from server.db.models import Answer, Participant, Prediction, Seat, Step, Trial
from study.definition import load_study
from study.design import square_size
from tests.cli import ioda, one_line_error
from tests.server.conftest import DEMO_STUDY


def test_a_full_headless_study_leaves_the_expected_rows(db_url: str) -> None:
    n = 6
    proc = ioda("simulate-study", "--study", str(DEMO_STUDY), "--participants", str(n), "--db", db_url, "--json")
    assert proc.returncode == 0, proc.stderr
    definition = load_study(DEMO_STUDY)
    conditions = len(definition.conditions)
    engine = create_engine(db_url)
    with engine.connect() as c:
        count = lambda model: c.execute(select(func.count()).select_from(model)).scalar_one()  # noqa: E731
        assert count(Participant) == n
        statuses = c.execute(select(Participant.status)).scalars().all()
        assert set(statuses) == {"completed"}
        kinds = Counter(c.execute(select(Trial.kind)).scalars().all())
        assert kinds["familiarisation"] == n * definition.familiarisation.rollouts
        assert kinds["teleop"] == n * conditions * len(definition.teleop.trials)
        assert kinds["practice"] == n  # the demo's practice try, once per participant
        assert count(Prediction) == n * conditions * len(definition.predictions)
        # One row per step of every rollout shown and every teleop and practice trial, none missing: every
        # trial's steps are t = 1..last, with no gap and no repeat, and a trial that timed out ran to its limit.
        steps = c.execute(select(Trial.id, Trial.kind, Trial.outcome, Step.t).join(Step).order_by(Trial.id, Step.t))
        by_trial: dict[int, tuple[str, str, list[int]]] = {}
        for trial_id, kind, outcome, t in steps:
            by_trial.setdefault(trial_id, (kind, outcome, []))[2].append(t)
        assert len(by_trial) == kinds["familiarisation"] + kinds["teleop"] + kinds["practice"]
        for trial_id, (kind, outcome, ts) in by_trial.items():
            assert ts == list(range(1, len(ts) + 1)), f"trial {trial_id} ({kind}): steps {ts[:3]}…{ts[-3:]}"
            limit = definition.teleop.time_limit_s * definition.control_rate_hz
            if kind == "teleop" and outcome == "timeout":
                assert len(ts) == limit, f"trial {trial_id} timed out after {len(ts)} of {limit} steps"
            if kind == "teleop":
                assert len(ts) <= limit
        assert count(Answer) > 0
        orders = c.execute(select(Participant.seat_index, Participant.condition_order)).all()
        cells = Counter(seat % square_size(conditions) for seat, _ in orders)
        assert max(cells.values()) - min(cells.values()) <= 1  # 6 arrivals over a 6-row Williams square
        assert len({tuple(order) for _, order in orders}) == min(n, square_size(conditions))
        assert {s for s in c.execute(select(Seat.status)).scalars()} == {"completed"}
    engine.dispose()


def test_unknown_study_gets_one_line() -> None:
    line = one_line_error(ioda("simulate-study", "--study", "no-such-study", "--participants", "1"))
    assert "no-such-study" in line
