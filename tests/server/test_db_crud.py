"""Studies, participants and counterbalancing seats: balanced, never doubled, reopened on dropout."""

from __future__ import annotations

import random
import threading
from collections import Counter

import pytest
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session, sessionmaker

from server.db.crud import (
    ParticipantExistsError,
    ParticipantNotFoundError,
    ProlificIds,
    StudyExistsError,
    abandon_participant,
    cell_counts,
    complete_participant,
    create_participant,
    create_study,
    get_participant_by_token,
    get_study_by_slug,
    withdraw_participant,
)
from server.db.models import Answer, Event, Participant, Prediction, Seat, Step, Study, Trial
from server.db.writer import RecordWriter

N_ROWS = 4


def _join(sessions: sessionmaker[Session], study: Study, **kwargs: object) -> Participant:
    with sessions() as session:
        return create_participant(session=session, study=study, n_rows=N_ROWS, **kwargs)  # type: ignore[arg-type]


def _seats(sessions: sessionmaker[Session], study: Study) -> dict[int, Seat]:
    with sessions() as session:
        return {s.seat_index: s for s in session.scalars(select(Seat).where(Seat.study_id == study.id))}


def test_study_round_trip(sessions: sessionmaker[Session], study: Study) -> None:
    with sessions() as session:
        found = get_study_by_slug(session=session, slug="demo")
        assert found is not None and found.id == study.id and found.title == "Demo study"
        assert found.created_at.tzinfo is not None and not found.archived
        assert get_study_by_slug(session=session, slug="missing") is None
        with pytest.raises(StudyExistsError):
            create_study(session=session, slug="demo", title="again", definition_yaml="", sha256="1" * 64)
        with pytest.raises(ValueError, match="sha256"):
            create_study(session=session, slug="other", title="x", definition_yaml="", sha256="not-a-digest")


def test_seats_follow_arrival_order(sessions: sessionmaker[Session], study: Study) -> None:
    orders = {0: ["naive", "ioda"], 1: ["ioda", "naive"]}
    people = [_join(sessions, study, order_for_seat=lambda k: orders[k % 2]) for _ in range(6)]
    assert [p.seat_index for p in people] == list(range(6))
    assert [p.condition_order for p in people] == [orders[k % 2] for k in range(6)]
    assert len({p.token for p in people}) == 6 and all(len(p.token) >= 43 for p in people)
    seats = _seats(sessions, study)
    assert {k: (s.cell, s.status, s.participant_id) for k, s in seats.items()} == {
        p.seat_index: (p.seat_index % N_ROWS, "taken", p.id) for p in people
    }
    with sessions() as session:
        found = get_participant_by_token(session=session, token=people[3].token)
        assert found is not None and found.id == people[3].id and found.status == "active"
        assert found.created_at.tzinfo is not None


def _arrive_concurrently(sessions: sessionmaker[Session], study: Study, n_threads: int, per_thread: int) -> list[int]:
    """Start `n_threads` threads at once, each with its own session, each joining `per_thread` participants."""
    barrier = threading.Barrier(n_threads)
    seats: list[int] = []
    errors: list[BaseException] = []
    lock = threading.Lock()

    def arrive() -> None:
        try:
            barrier.wait()
            with sessions() as session:
                for _ in range(per_thread):
                    participant = create_participant(session=session, study=study, n_rows=N_ROWS)
                    with lock:
                        seats.append(participant.seat_index)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=arrive) for _ in range(n_threads)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not errors, errors
    return seats


def test_concurrent_arrivals_get_distinct_balanced_seats(sessions: sessionmaker[Session], study: Study) -> None:
    """8 threads x 10 participants: every seat once, no gap, equal cells."""
    seats = _arrive_concurrently(sessions, study, n_threads=8, per_thread=10)
    assert sorted(seats) == list(range(80))
    with sessions() as session:
        counts = cell_counts(session=session, study=study, n_rows=N_ROWS)
        assert {c.cell: c.taken for c in counts.values()} == {cell: 80 // N_ROWS for cell in range(N_ROWS)}
        assert session.scalar(select(func.count()).select_from(Participant)) == 80


def test_concurrent_arrivals_fill_reopened_seats_once(sessions: sessionmaker[Session], study: Study) -> None:
    """Open seats are contended for (SKIP LOCKED on PostgreSQL): each hole goes to exactly one arrival."""
    people = [_join(sessions, study) for _ in range(20)]
    with sessions() as session:
        for person in people[::2]:
            abandon_participant(session=session, participant=person)
    seats = _arrive_concurrently(sessions, study, n_threads=8, per_thread=3)
    assert sorted(seats) == [*range(0, 20, 2), *range(20, 34)]
    with sessions() as session:
        active = session.scalars(select(Participant.seat_index).where(Participant.status == "active")).all()
        assert sorted(active) == list(range(34))
        assert sum(c.open for c in cell_counts(session=session, study=study).values()) == 0


def test_abandoned_seat_is_offered_again(sessions: sessionmaker[Session], study: Study) -> None:
    people = [_join(sessions, study) for _ in range(N_ROWS)]
    with sessions() as session:
        assert abandon_participant(session=session, participant=people[1]).status == "abandoned"
    assert _seats(sessions, study)[1].status == "open"
    assert _seats(sessions, study)[1].participant_id is None
    again = _join(sessions, study)
    assert again.seat_index == 1  # the hole is filled before a new seat is made
    assert _join(sessions, study).seat_index == N_ROWS
    with sessions() as session:
        abandon_participant(session=session, participant=people[1])  # no-op: already abandoned
    assert _seats(sessions, study)[1].participant_id == again.id


def test_balance_holds_over_arrivals_and_dropouts(sessions: sessionmaker[Session], study: Study) -> None:
    rng = random.Random(7)
    active: list[Participant] = []
    for _ in range(60):
        if active and rng.random() < 0.35:
            with sessions() as session:
                abandon_participant(session=session, participant=active.pop(rng.randrange(len(active))))
        else:
            active.append(_join(sessions, study))
    with sessions() as session:
        for person in active[: len(active) // 2]:
            complete_participant(session=session, participant=person)
        n_open = sum(c.open for c in cell_counts(session=session, study=study).values())
    for _ in range(n_open):  # the next arrivals fill every hole
        active.append(_join(sessions, study))
    with sessions() as session:
        counts = cell_counts(session=session, study=study, n_rows=N_ROWS)
    filled = [c.filled for c in counts.values()]
    assert sum(c.open for c in counts.values()) == 0
    assert max(filled) - min(filled) <= 1
    assert sum(filled) == len(active)


def test_complete_keeps_the_seat(sessions: sessionmaker[Session], study: Study) -> None:
    person = _join(sessions, study)
    with sessions() as session:
        done = complete_participant(session=session, participant=person)
        assert done.status == "completed" and done.completed_at is not None
        assert complete_participant(session=session, participant=person).status == "completed"  # idempotent
    with sessions() as session:
        # A late timeout, with a stale object from another request, must not reopen the seat.
        assert abandon_participant(session=session, participant=person).status == "completed"
    assert _seats(sessions, study)[0].status == "completed"
    assert _join(sessions, study).seat_index == 1


def test_abandoned_participant_cannot_complete(sessions: sessionmaker[Session], study: Study) -> None:
    person = _join(sessions, study)
    with sessions() as session:
        abandon_participant(session=session, participant=person)
        with pytest.raises(ValueError, match="abandoned"):
            complete_participant(session=session, participant=person)


def _fill(engine: Engine, sessions: sessionmaker[Session], person: Participant) -> None:
    """Give a participant a bit of everything: trials, steps, a prediction, answers, events."""
    with sessions() as session:
        trial = Trial(participant_id=person.id, plan_index=0, kind="teleop", condition="ioda", layout={})
        session.add(trial)
        session.flush()
        session.add(Prediction(participant_id=person.id, trial_id=trial.id, state_shown=[0.0, 0.1], steps_ahead=5))
        session.add(Answer(participant_id=person.id, questionnaire="final", item_id="q1", value_number=4))
        session.add(Event(participant_id=person.id, kind="connect", client_id="7", detail={"ua": "test"}))
        session.commit()
        trial_id = trial.id
    with RecordWriter(engine, flush_interval=0.05) as writer:
        for t in range(30):
            writer.submit({"trial_id": trial_id, "t": t, "sim_time": t / 20, "state": [t], "executed_action": [0]})


def _rows_of(session: Session, participant_id: int) -> dict[str, int]:
    trial_ids = select(Trial.id).where(Trial.participant_id == participant_id)
    count = func.count()
    return {
        "trial": session.scalar(select(count).where(Trial.participant_id == participant_id)) or 0,
        "step": session.scalar(select(count).select_from(Step).where(Step.trial_id.in_(trial_ids))) or 0,
        "prediction": session.scalar(select(count).where(Prediction.participant_id == participant_id)) or 0,
        "answer": session.scalar(select(count).where(Answer.participant_id == participant_id)) or 0,
        "event": session.scalar(select(count).where(Event.participant_id == participant_id)) or 0,
    }


@pytest.mark.parametrize("completed", [False, True], ids=["active", "completed"])
def test_withdraw_deletes_all_their_data(
    engine: Engine, sessions: sessionmaker[Session], study: Study, completed: bool
) -> None:
    leaving, staying = _join(sessions, study), _join(sessions, study)
    for person in (leaving, staying):
        _fill(engine, sessions, person)
    with sessions() as session:
        assert _rows_of(session, leaving.id) == {"trial": 1, "step": 30, "prediction": 1, "answer": 1, "event": 1}
        if completed:
            complete_participant(session=session, participant=leaving)
        withdraw_participant(session=session, participant=leaving)
    with sessions() as session:
        assert session.get(Participant, leaving.id) is None
        assert set(_rows_of(session, leaving.id).values()) == {0}
        assert session.scalar(select(func.count()).select_from(Step)) == 30  # the other participant's steps
        assert _rows_of(session, staying.id)["answer"] == 1
        withdrawal = session.scalars(select(Event).where(Event.kind == "withdraw")).one()
        assert withdrawal.participant_id is None and withdrawal.detail is not None
        assert withdrawal.detail["seat_index"] == leaving.seat_index
    seat = _seats(sessions, study)[leaving.seat_index]
    assert seat.participant_id is None
    assert seat.status == ("completed" if completed else "open")
    with sessions() as session, pytest.raises(ParticipantNotFoundError):
        withdraw_participant(session=session, participant=leaving)


def test_prolific_ids_are_stored_and_deduplicated(sessions: sessionmaker[Session], study: Study) -> None:
    ids = ProlificIds(pid="5f" * 12, study_id="st" * 12, session_id="se" * 12)
    person = _join(sessions, study, prolific=ids)
    assert (person.prolific_pid, person.prolific_study_id, person.prolific_session_id) == (
        ids.pid,
        ids.study_id,
        ids.session_id,
    )
    with pytest.raises(ParticipantExistsError):
        _join(sessions, study, prolific=ids)
    assert _join(sessions, study, prolific=ProlificIds()).seat_index == 1  # no PID: never a duplicate
    with pytest.raises(ValueError, match="longer than"):
        ProlificIds(pid="x" * 65)


def test_inconsistent_n_rows_is_refused(sessions: sessionmaker[Session], study: Study) -> None:
    people = [_join(sessions, study) for _ in range(N_ROWS + 2)]
    with sessions() as session:
        with pytest.raises(ValueError, match="n_rows"):  # a new seat after seat 5, which sits in cell 1
            create_participant(session=session, study=study, n_rows=N_ROWS + 1)
        abandon_participant(session=session, participant=people[-1])
        with pytest.raises(ValueError, match="n_rows"):  # reopened seat 5
            create_participant(session=session, study=study, n_rows=N_ROWS + 1)
        with pytest.raises(ValueError, match="n_rows"):
            create_participant(session=session, study=study, n_rows=0)


def test_cell_counts_include_empty_cells(sessions: sessionmaker[Session], study: Study) -> None:
    _join(sessions, study)
    with sessions() as session:
        counts = cell_counts(session=session, study=study, n_rows=N_ROWS)
    assert list(counts) == [0, 1, 2, 3]
    assert Counter({c.cell: c.taken for c in counts.values()}) == Counter({0: 1, 1: 0, 2: 0, 3: 0})
