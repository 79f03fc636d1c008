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
        assert count(Prediction) == n * conditions * len(definition.predictions)
        # One row per step of every rollout shown and every teleop trial, none missing.
        trial_steps = c.execute(select(Trial.id, func.count(Step.id)).join(Step).group_by(Trial.id)).all()
        assert len(trial_steps) == kinds["familiarisation"] + kinds["teleop"]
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
