"""The study database: one schema for SQLite and PostgreSQL.

Conventions: singular snake_case table names, `_at` timestamps stored as timezone-aware UTC, float vectors as JSON
lists, string options as VARCHAR with a CHECK constraint (no native enums, so both backends migrate the same way).
Everything a participant produced hangs off `participant` with ON DELETE CASCADE, so deleting the participant row
withdraws all their data.

Migrations live in `server/db/migrations/`; a change here needs a new revision there (a test compares the two).
"""

from __future__ import annotations

import datetime as dt
from typing import Any, ClassVar, Literal, get_args

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Dialect,
    Double,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

__all__ = [
    "NAMING_CONVENTION",
    "Answer",
    "Base",
    "Event",
    "Participant",
    "ParticipantStatus",
    "Prediction",
    "Seat",
    "SeatStatus",
    "Step",
    "Study",
    "Trial",
    "TrialKind",
    "UTCDateTime",
    "utcnow",
]

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

SeatStatus = Literal["open", "taken", "completed"]
ParticipantStatus = Literal["active", "completed", "abandoned", "withdrawn"]
TrialKind = Literal["familiarisation", "prediction", "practice", "teleop"]

# SQLite only auto-increments an INTEGER PRIMARY KEY; PostgreSQL gets a 64-bit key for the high-volume tables.
BigIntPK = BigInteger().with_variant(Integer(), "sqlite")


def utcnow() -> dt.datetime:
    """Return the current time as a timezone-aware UTC datetime."""
    return dt.datetime.now(dt.UTC)


def _one_of(column: str, options: Any, name: str) -> CheckConstraint:
    values = ", ".join(f"'{v}'" for v in get_args(options))
    return CheckConstraint(f"{column} IN ({values})", name=name)


class UTCDateTime(TypeDecorator[dt.datetime]):
    """A timestamp that is always timezone-aware UTC in Python, on SQLite (which drops offsets) as on PostgreSQL."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Dialect) -> dt.datetime | None:
        """Refuse naive datetimes (their zone is unknown) and store UTC."""
        if value is None:
            return None
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError(f"naive datetime {value!r}: use a timezone-aware UTC datetime (server.db.models.utcnow)")
        value = value.astimezone(dt.UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: dt.datetime | None, dialect: Dialect) -> dt.datetime | None:
        """Attach UTC to what SQLite returns naive."""
        if value is None:
            return None
        return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


class Base(DeclarativeBase):
    """Declarative base holding the shared metadata and its naming convention."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {dt.datetime: UTCDateTime(), float: Double()}


class Study(Base):
    """A study definition as loaded from YAML, kept verbatim so an export says exactly what ran."""

    __tablename__ = "study"

    id: Mapped[int] = mapped_column(primary_key=True)
    slug: Mapped[str] = mapped_column(String(64), unique=True)
    title: Mapped[str] = mapped_column(String(200))
    definition_yaml: Mapped[str] = mapped_column(Text)
    definition_sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    archived: Mapped[bool] = mapped_column(Boolean, default=False)
    # The experimenter's console pauses recruitment: the join link then says so; participants already in go on.
    recruitment_paused: Mapped[bool] = mapped_column(Boolean, default=False)

    participants: Mapped[list[Participant]] = relationship(back_populates="study", passive_deletes=True)


class Seat(Base):
    """A counterbalancing seat: seat k gets Latin-square row `k % n_rows`. Seats are handed out in the database."""

    __tablename__ = "seat"
    __table_args__ = (
        UniqueConstraint("study_id", "seat_index"),
        Index(None, "study_id", "status", "seat_index"),
        _one_of("status", SeatStatus, "status"),
        CheckConstraint("seat_index >= 0 AND cell >= 0", name="non_negative"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"))
    seat_index: Mapped[int] = mapped_column(Integer)
    cell: Mapped[int] = mapped_column(Integer)
    # SET NULL: withdrawing a completed participant keeps the seat completed but forgets who sat there.
    participant_id: Mapped[int | None] = mapped_column(ForeignKey("participant.id", ondelete="SET NULL"), unique=True)
    status: Mapped[SeatStatus] = mapped_column(String(16), default="open")
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class Participant(Base):
    """One person taking one study, identified by an unguessable token."""

    __tablename__ = "participant"
    __table_args__ = (
        UniqueConstraint("study_id", "prolific_pid"),  # NULLs are distinct: only Prolific arrivals are deduplicated
        Index(None, "study_id", "status"),
        _one_of("status", ParticipantStatus, "status"),
        # A withdrawn participant's id is never reused: exports before and after stay unambiguous.
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id"))
    token: Mapped[str] = mapped_column(String(64), unique=True)
    seat_index: Mapped[int] = mapped_column(Integer)
    condition_order: Mapped[list[str] | None] = mapped_column(JSON)
    prolific_pid: Mapped[str | None] = mapped_column(String(64))
    prolific_study_id: Mapped[str | None] = mapped_column(String(64))
    prolific_session_id: Mapped[str | None] = mapped_column(String(64))
    status: Mapped[ParticipantStatus] = mapped_column(String(16), default="active")
    phase: Mapped[str] = mapped_column(String(32), default="consent")
    step_index: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    last_seen_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    completed_at: Mapped[dt.datetime | None] = mapped_column()
    # A test walk from the console's Preview: no seat (outside the Latin square), left out of the analysis.
    preview: Mapped[bool] = mapped_column(Boolean, default=False)

    study: Mapped[Study] = relationship(back_populates="participants")
    trials: Mapped[list[Trial]] = relationship(
        back_populates="participant", cascade="all, delete-orphan", passive_deletes=True, order_by="Trial.plan_index"
    )


class Trial(Base):
    """One entry of a participant's plan that has started: a rollout watched, a prediction, or a teleop run."""

    __tablename__ = "trial"
    __table_args__ = (
        UniqueConstraint("participant_id", "plan_index", "kind"),
        _one_of("kind", TrialKind, "kind"),
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"))
    plan_index: Mapped[int] = mapped_column(Integer)
    kind: Mapped[TrialKind] = mapped_column(String(16))
    condition: Mapped[str | None] = mapped_column(String(32))
    block: Mapped[int | None] = mapped_column(Integer)
    layout: Mapped[dict[str, Any]] = mapped_column(JSON)
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column()
    outcome: Mapped[str | None] = mapped_column(String(32))
    # Highest step t written so far (kept by the RecordWriter); a resumed teleop trial continues after it.
    last_step: Mapped[int | None] = mapped_column(Integer)
    # Teleop and practice: seconds steered (steps / control rate), without the countdown or the outcome's pause.
    steering_s: Mapped[float | None] = mapped_column(Double)

    participant: Mapped[Participant] = relationship(back_populates="trials")


class Step(Base):
    """One control step of a trial. Written in batches by `server.db.writer.RecordWriter`, never one by one."""

    __tablename__ = "step"
    __table_args__ = (UniqueConstraint("trial_id", "t"),)

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trial.id", ondelete="CASCADE"))
    t: Mapped[int] = mapped_column(Integer)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    sim_time: Mapped[float] = mapped_column()
    state: Mapped[list[float]] = mapped_column(JSON)
    user_action: Mapped[list[float] | None] = mapped_column(JSON)
    policy_action: Mapped[list[float] | None] = mapped_column(JSON)
    executed_action: Mapped[list[float]] = mapped_column(JSON)
    condition: Mapped[str | None] = mapped_column(String(32))
    ood: Mapped[bool] = mapped_column(Boolean, default=False)
    ood_score: Mapped[float | None] = mapped_column()
    imagined_state: Mapped[list[float] | None] = mapped_column(JSON)
    next_state: Mapped[list[float] | None] = mapped_column(JSON)


class Prediction(Base):
    """A participant's click predicting where the robot will be `steps_ahead` steps later, with the truth."""

    __tablename__ = "prediction"
    __table_args__ = (Index(None, "participant_id"), Index(None, "trial_id"))

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"))
    trial_id: Mapped[int | None] = mapped_column(ForeignKey("trial.id", ondelete="CASCADE"))
    condition: Mapped[str | None] = mapped_column(String(32))
    state_shown: Mapped[list[float]] = mapped_column(JSON)
    user_command: Mapped[list[float] | None] = mapped_column(JSON)
    steps_ahead: Mapped[int] = mapped_column(Integer)
    clicked: Mapped[list[float] | None] = mapped_column(JSON)
    true_outcome: Mapped[list[float] | None] = mapped_column(JSON)
    error: Mapped[float | None] = mapped_column()
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Answer(Base):
    """One questionnaire item answered; resubmitting the same item should update the row, not add one."""

    __tablename__ = "answer"
    __table_args__ = (UniqueConstraint("participant_id", "questionnaire", "item_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"))
    questionnaire: Mapped[str] = mapped_column(String(64))  # e.g. "after_block:1" or "final"
    condition: Mapped[str | None] = mapped_column(String(32))
    item_id: Mapped[str] = mapped_column(String(64))
    value_text: Mapped[str | None] = mapped_column(Text)
    value_number: Mapped[float | None] = mapped_column()
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Event(Base):
    """Something that happened to a session or the server: connect, disconnect, takeover, resume, shutdown, ..."""

    __tablename__ = "event"
    __table_args__ = (Index(None, "participant_id", "at"), Index(None, "kind", "at"))

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True)
    participant_id: Mapped[int | None] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32))
    client_id: Mapped[str | None] = mapped_column(String(64))
    detail: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)
