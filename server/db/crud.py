"""Keyword-only helpers for studies, participants and counterbalancing seats. Each helper commits its work.

Seat assignment is made in the database so that several app instances stay balanced: the lowest open seat of the
study is taken first (an abandoned participant's seat is offered again), else a new seat `max + 1` is created.
Two transactions can never hold the same seat. On PostgreSQL a transaction-scoped advisory lock per study makes
the assignments of every app instance take turns, in order of arrival (without it, concurrent arrivals all compute
the same next seat and all but one retry: measured, 40 arrivals on two instances cost about six attempts each);
on SQLite `BEGIN IMMEDIATE` does the same. Underneath, open seats are locked (`FOR UPDATE SKIP LOCKED`) and a new
seat index is guarded by the unique constraint `(study_id, seat_index)`, with a retry, so a writer that bypasses the
lock still cannot take a seat twice.
"""

from __future__ import annotations

import random
import re
import secrets
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from server.db.engine import begin_write
from server.db.models import Event, Participant, Seat, Study, utcnow
from study.text import check_text

__all__ = [
    "CellCount",
    "CrudError",
    "ParticipantExistsError",
    "ParticipantNotFoundError",
    "ProlificIds",
    "SeatAssignmentError",
    "StudyExistsError",
    "abandon_participant",
    "cell_counts",
    "complete_participant",
    "create_participant",
    "create_preview_participant",
    "create_study",
    "get_participant_by_token",
    "get_study_by_slug",
    "set_recruitment",
    "withdraw_participant",
]

_SHA256 = re.compile(r"^[0-9a-f]{64}$")
SEAT_LOCK_NAMESPACE = 0x10DA
"""First key of the PostgreSQL advisory lock `(SEAT_LOCK_NAMESPACE, study_id)` held while a seat is assigned."""
_MAX_ID_LENGTH = 64


class CrudError(Exception):
    """Base class of the domain errors raised here (the API maps them to 4xx responses)."""


class StudyExistsError(CrudError):
    """A study with this slug already exists."""


class ParticipantExistsError(CrudError):
    """This Prolific participant already joined the study; resume them instead of creating a new participant."""


class ParticipantNotFoundError(CrudError):
    """The participant does not exist (any more)."""


class SeatAssignmentError(CrudError):
    """No seat could be assigned after all retries (the database is overloaded or locked)."""


@dataclass(frozen=True, slots=True)
class ProlificIds:
    """Prolific's query parameters (`PROLIFIC_PID`, `STUDY_ID`, `SESSION_ID`), each optional."""

    pid: str | None = None
    study_id: str | None = None
    session_id: str | None = None

    def __post_init__(self) -> None:
        for name in ("pid", "study_id", "session_id"):
            value = getattr(self, name)
            if value is not None and len(value) > _MAX_ID_LENGTH:
                raise ValueError(f"Prolific {name} is longer than {_MAX_ID_LENGTH} characters")
            if value is not None:
                check_text(value, f"Prolific {name}")  # a TextError is a ValueError: the link is not valid


@dataclass(frozen=True, slots=True)
class CellCount:
    """Seats of one Latin-square cell (row) by status."""

    cell: int
    open: int = 0
    taken: int = 0
    completed: int = 0

    @property
    def filled(self) -> int:
        """Seats in use: taken by an active participant or completed."""
        return self.taken + self.completed


def create_study(*, session: Session, slug: str, title: str, definition_yaml: str, sha256: str) -> Study:
    """Store a study definition.

    Raises:
        StudyExistsError: the slug is taken.
        ValueError: `sha256` is not a lowercase hex SHA-256 digest.
    """
    if not _SHA256.match(sha256):
        raise ValueError("sha256 must be 64 lowercase hex characters")
    _begin_write(session)
    study = Study(slug=slug, title=title, definition_yaml=definition_yaml, definition_sha256=sha256)
    session.add(study)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise StudyExistsError(f"a study with slug {slug!r} already exists") from None
    return study


def get_study_by_slug(*, session: Session, slug: str) -> Study | None:
    """Return the study with this slug, or None."""
    return session.scalars(select(Study).where(Study.slug == slug)).one_or_none()


def get_participant_by_token(*, session: Session, token: str) -> Participant | None:
    """Return the participant holding this token, or None."""
    return session.scalars(select(Participant).where(Participant.token == token)).one_or_none()


def create_participant(
    *,
    session: Session,
    study: Study,
    n_rows: int,
    prolific: ProlificIds | None = None,
    order_for_seat: Callable[[int], Sequence[str]] | None = None,
    max_attempts: int = 50,
) -> Participant:
    """Create a participant and assign them a counterbalancing seat, atomically.

    The session's pending changes are committed first, because a retry rolls the session back.

    Args:
        session: Session to work in; it is committed.
        study: The study joined (only its id is read).
        n_rows: Rows of the study's Latin square; seat k sits in cell `k % n_rows`.
        prolific: Prolific ids from the join link, if any.
        order_for_seat: Optional map from seat index to the condition order, stored in the same transaction
            (otherwise the caller sets `participant.condition_order` itself).
        max_attempts: Attempts before giving up under contention.

    Returns:
        The committed participant; `participant.seat_index` is the assigned seat.

    Raises:
        ParticipantExistsError: this Prolific PID already joined the study.
        SeatAssignmentError: no seat after `max_attempts` (database overloaded or locked).
        ValueError: `n_rows` is not positive or differs from the one the study's seats were made with.
    """
    if n_rows < 1:
        raise ValueError("n_rows must be at least 1")
    study_id = study.id
    pid = prolific.pid if prolific is not None else None
    session.commit()  # a retry rolls back, which must not discard the caller's work
    last_error: Exception | None = None
    for attempt in range(max_attempts):
        if pid is not None and _prolific_exists(session, study_id, pid):
            raise ParticipantExistsError(f"Prolific participant {pid!r} already joined this study")
        try:
            begin_write(session)
            participant = _claim_seat(session, study_id, n_rows, prolific, order_for_seat)
            session.commit()
            return participant
        except (IntegrityError, OperationalError) as exc:
            # IntegrityError: another transaction created the same new seat index (or PID); OperationalError:
            # SQLite lock timeout or a PostgreSQL serialization failure. Both are worth a fresh attempt.
            session.rollback()
            last_error = exc
            time.sleep(min(0.2, 0.002 * 2**attempt) * random.random())
        except BaseException:
            session.rollback()  # never leave the write lock (SQLite) or row locks (PostgreSQL) held
            raise
    reason = str(getattr(last_error, "orig", last_error)).splitlines()[0] if last_error else "unknown"
    raise SeatAssignmentError(f"could not assign a seat after {max_attempts} attempts: {reason}")


def create_preview_participant(*, session: Session, study: Study, cell: int, order: Sequence[str]) -> Participant:
    """A test participant of the console's Preview: flagged, with no seat, so the Latin square never counts them
    and the analysis leaves them out. ``cell`` (their ``seat_index``) only names the condition order they walk."""
    study_id = study.id  # before the commit below expires it
    _begin_write(session)
    participant = Participant(
        study_id=study_id, token=secrets.token_urlsafe(32), seat_index=cell, condition_order=list(order), preview=True
    )
    session.add(participant)
    session.commit()
    return participant


def set_recruitment(*, session: Session, study: Study, paused: bool) -> None:
    """Pause or resume recruitment: a paused study's join link turns new visitors away; participants go on."""
    study_id = study.id
    _begin_write(session)
    session.execute(update(Study).where(Study.id == study_id).values(recruitment_paused=paused))
    session.commit()


def _begin_write(session: Session) -> None:
    """Commit what the caller has pending, then open a writer transaction.

    On SQLite a transaction that read first and writes later fails at once ("database is locked") if another
    connection, such as the step writer, committed in between; `BEGIN IMMEDIATE` takes the lock before reading.
    """
    session.commit()
    begin_write(session)


def _prolific_exists(session: Session, study_id: int, pid: str) -> bool:
    found = session.scalar(
        select(Participant.id).where(Participant.study_id == study_id, Participant.prolific_pid == pid)
    )
    session.rollback()  # end the read transaction, so the write below can BEGIN IMMEDIATE
    return found is not None


def _claim_seat(
    session: Session,
    study_id: int,
    n_rows: int,
    prolific: ProlificIds | None,
    order_for_seat: Callable[[int], Sequence[str]] | None,
) -> Participant:
    query = select(Seat).where(Seat.study_id == study_id, Seat.status == "open").order_by(Seat.seat_index).limit(1)
    if session.get_bind().dialect.name == "postgresql":
        # Released at commit or rollback; other studies' arrivals never wait for this one.
        session.execute(select(func.pg_advisory_xact_lock(SEAT_LOCK_NAMESPACE, study_id)))
        query = query.with_for_update(skip_locked=True)  # another transaction's seat: take the next one
    seat = session.scalars(query).first()
    if seat is None:
        last = session.execute(
            select(Seat.seat_index, Seat.cell)
            .where(Seat.study_id == study_id)
            .order_by(Seat.seat_index.desc())
            .limit(1)
        ).first()
        _check_cell(last, n_rows)
        index = 0 if last is None else last.seat_index + 1
        seat = Seat(study_id=study_id, seat_index=index, cell=index % n_rows, status="open")
    else:
        _check_cell(seat, n_rows)

    participant = Participant(
        study_id=study_id,
        token=secrets.token_urlsafe(32),
        seat_index=seat.seat_index,
        condition_order=list(order_for_seat(seat.seat_index)) if order_for_seat is not None else None,
        prolific_pid=prolific.pid if prolific else None,
        prolific_study_id=prolific.study_id if prolific else None,
        prolific_session_id=prolific.session_id if prolific else None,
    )
    session.add(participant)
    session.flush()  # the participant's id, for the seat's foreign key
    seat.participant_id = participant.id
    seat.status = "taken"
    session.add(seat)
    session.flush()  # a new seat index taken concurrently fails here, on the unique constraint
    return participant


def _check_cell(seat: Any, n_rows: int) -> None:
    """Refuse an `n_rows` that would put existing seats in other cells (the Latin square changed)."""
    if seat is not None and seat.cell != seat.seat_index % n_rows:
        raise ValueError(f"n_rows={n_rows} does not match the study's seats (seat {seat.seat_index} is in {seat.cell})")


def abandon_participant(*, session: Session, participant: Participant) -> Participant:
    """Mark an active participant as abandoned and reopen their seat, so the next arrival gets it.

    Completed, abandoned and withdrawn participants are left unchanged.

    Returns:
        The participant as stored now, attached to `session` (use it rather than the object passed in).

    Raises:
        ParticipantNotFoundError: the participant no longer exists (e.g. withdrawn meanwhile).
    """
    current = _lock_participant(session, participant)
    if current.status == "active":
        current.status = "abandoned"
        session.execute(
            update(Seat)
            .where(Seat.participant_id == current.id, Seat.status == "taken")
            .values(status="open", participant_id=None, updated_at=utcnow())
        )
    session.commit()
    return current


def complete_participant(*, session: Session, participant: Participant) -> Participant:
    """Mark a participant as completed; their seat is then never offered again. Idempotent.

    Returns:
        The participant as stored now, attached to `session`.

    Raises:
        ParticipantNotFoundError: the participant no longer exists.
        ValueError: the participant was abandoned (their seat may already belong to someone else).
    """
    current = _lock_participant(session, participant)
    if current.status != "completed":
        if current.status != "active":
            session.rollback()
            raise ValueError(f"participant {current.id} is {current.status}, not active")
        now = utcnow()
        current.status = "completed"
        current.completed_at = now
        session.execute(
            update(Seat).where(Seat.participant_id == current.id).values(status="completed", updated_at=now)
        )
    session.commit()
    return current


def withdraw_participant(*, session: Session, participant: Participant) -> None:
    """Delete a participant and everything they produced, and reopen their seat unless they had completed.

    Trials, steps, predictions, answers and events go through ON DELETE CASCADE. An anonymous `withdraw` event
    (no participant id, no Prolific id) records that a withdrawal happened. Steps of theirs still queued in a
    RecordWriter will be rejected (their trial is gone) and reported.

    Raises:
        ParticipantNotFoundError: the participant no longer exists.
        RuntimeError: on SQLite without foreign keys enforced, where the cascade would silently not happen.
    """
    current = _lock_participant(session, participant)
    connection = session.connection()
    if connection.dialect.name == "sqlite" and not connection.exec_driver_sql("PRAGMA foreign_keys").scalar():
        session.rollback()
        raise RuntimeError("SQLite foreign keys are off; use server.db.engine.make_engine")
    detail = {"study_id": current.study_id, "seat_index": current.seat_index, "status": current.status}
    if current.status != "completed":
        session.execute(
            update(Seat)
            .where(Seat.participant_id == current.id)
            .values(status="open", participant_id=None, updated_at=utcnow())
        )
    session.delete(current)
    if not current.preview:  # a preview was never a participant: the flow of the study does not count it
        session.add(Event(kind="withdraw", participant_id=None, detail=detail))
    session.commit()


def _lock_participant(session: Session, participant: Participant) -> Participant:
    """Open a writer transaction and load the participant's current row into `session`, locked on PostgreSQL.

    The object passed in may be detached or stale (loaded by another request); its id is all that is used.
    """
    participant_id = participant.id
    _begin_write(session)
    current = session.get(Participant, participant_id, populate_existing=True, with_for_update=True)
    if current is None:
        session.rollback()
        raise ParticipantNotFoundError(f"participant {participant_id} does not exist")
    return current


def cell_counts(*, session: Session, study: Study, n_rows: int | None = None) -> dict[int, CellCount]:
    """Count the study's seats per Latin-square cell and status.

    Args:
        session: Session to read with.
        study: The study (only its id is read).
        n_rows: If given, cells without any seat are included with zero counts.

    Returns:
        Cell index -> counts, sorted by cell.
    """
    rows = session.execute(
        select(Seat.cell, Seat.status, func.count()).where(Seat.study_id == study.id).group_by(Seat.cell, Seat.status)
    ).all()
    counts: dict[int, dict[str, int]] = {cell: {} for cell in range(n_rows or 0)}
    for cell, status, n in rows:
        counts.setdefault(cell, {})[status] = n
    return {cell: CellCount(cell=cell, **by_status) for cell, by_status in sorted(counts.items())}
