"""The running platform: the studies it serves, joining, and the live participant sessions.

One :class:`Platform` per process. The FastAPI routes, the viser scene adapter and the headless
runner all go through it, so a participant's session has one owner, guarded by its own lock.
"""

from __future__ import annotations

import datetime as dt
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy import Engine, select, update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from server.db import crud
from server.db.engine import begin_write, session_factory
from server.db.models import Participant as ParticipantRow
from server.db.models import Study, utcnow
from server.db.writer import RecordWriter
from server.store import DbSessionStore, watched_episodes
from study.definition import StudyDefinition, load_study
from study.design import condition_order, square_size
from study.plan import PlanPosition
from study.session import Participant, ParticipantSession
from study.task import StudyTask


class PlatformError(Exception):
    """A request the platform refuses; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class StudyRuntime:
    id: int
    definition: StudyDefinition
    task: StudyTask

    @property
    def rows(self) -> int:
        return square_size(len(self.definition.conditions))


@dataclass
class LiveSession:
    """A participant's session while it is in memory; every use holds ``lock``."""

    session: ParticipantSession
    token: str
    lock: threading.RLock = field(default_factory=threading.RLock)
    client_id: str | None = None
    """The scene connection that currently owns the participant (the newest tab)."""
    command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """The participant's latest command per axis, from the slider or the keyboard (one control state)."""
    keys: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """What the keys held on the page say per axis: a trial starts from it, so a key held into a trial steers."""
    from_keys: bool = False
    """Whether the keys (not the slider) set ``command`` last: the slider then shows what they command."""
    touched_at: float = 0.0
    """``time.monotonic()`` when ``last_seen_at`` was last written for this participant."""
    used_at: float = field(default_factory=time.monotonic)
    """``time.monotonic()`` of the last request, key or scene that used the session: idle ones are let go."""

    def __post_init__(self) -> None:
        # One control value per axis of the study's task.
        n = len(self.session.task.partition.axes)
        if len(self.command) != n:
            self.command, self.keys = np.zeros(n), np.zeros(n)

    def set_command(self, value: float, axis: int, *, from_keys: bool = False) -> None:
        self.command[axis] = float(np.clip(value, -1.0, 1.0))
        self.from_keys = from_keys
        if from_keys:
            self.keys[axis] = self.command[axis]


class Platform:
    def __init__(
        self, engine: Engine, writer: RecordWriter, *, touch_every_s: float = 60.0, served: bool = False
    ) -> None:
        self.engine = engine
        self.touch_every_s = touch_every_s
        self.served = served
        """Whether participants reach this platform in a browser: then it takes only studies whose task it can draw."""
        """How often a page's poll writes ``last_seen_at`` (well within the idle time that abandons a seat)."""
        self.sessions = session_factory(engine)
        self.writer = writer
        self.store = DbSessionStore(self.sessions, writer)
        self._studies: dict[str, StudyRuntime] = {}
        self._live: dict[int, LiveSession] = {}
        self._tokens: dict[str, int] = {}
        self._lock = threading.Lock()
        self._db_checked = (-1e9, True)  # (when, whether the database answered)

    def database_answers(self, every_s: float = 1.0) -> bool:
        """Whether the database answers a trivial query (asked at most every ``every_s``; readiness polls often)."""
        now = time.monotonic()
        if now - self._db_checked[0] < every_s:
            return self._db_checked[1]
        try:
            with self.engine.connect() as conn:
                conn.exec_driver_sql("SELECT 1")
            ok = True
        except SQLAlchemyError:
            ok = False
        self._db_checked = (now, ok)
        return ok

    # -- studies -------------------------------------------------------------------------------
    def install_study(self, source: str) -> StudyRuntime:
        """Validate a study's YAML and register it; re-installing the same definition is a no-op.

        Raises:
            StudyDefinitionError: the YAML is malformed or invalid (the message names the field).
            PlatformError: 409 when the slug exists with another definition; 422 on a served platform when the
                study's task has no scene renderer (it runs headless only).
        """
        definition = load_study(source)
        if self.served:
            from server.scene.tasks import NoRenderer, renderer_for

            try:
                renderer_for(definition.task)
            except NoRenderer as exc:
                raise PlatformError(f"task: {exc}", 422) from None
        with self.sessions() as s:
            row = crud.get_study_by_slug(session=s, slug=definition.slug)
            if row is None:
                try:
                    row = crud.create_study(
                        session=s,
                        slug=definition.slug,
                        title=definition.title,
                        definition_yaml=definition.to_yaml(),
                        sha256=definition.sha256,
                    )
                except crud.StudyExistsError:
                    # Another instance, starting at the same moment, stored it first: compare with theirs.
                    row = crud.get_study_by_slug(session=s, slug=definition.slug)
                    if row is None:
                        raise
            if row.definition_sha256 != definition.sha256:
                raise PlatformError(
                    f"study {definition.slug!r} already exists with another definition; use a new slug", 409
                )
            study_id = row.id
        return self._register(study_id, definition)

    def _register(self, study_id: int, definition: StudyDefinition) -> StudyRuntime:
        with self._lock:
            runtime = self._studies.get(definition.slug)
            if runtime is None:
                task = StudyTask.of(definition)
                runtime = self._studies[definition.slug] = StudyRuntime(study_id, definition, task)
            return runtime

    def study(self, slug: str) -> StudyRuntime:
        runtime = self._studies.get(slug)
        if runtime is not None:
            return runtime
        with self.sessions() as s:
            row = crud.get_study_by_slug(session=s, slug=slug)
            if row is None or row.archived:
                raise PlatformError(f"no study {slug!r}", 404)
            return self._register(row.id, load_study(row.definition_yaml))

    def study_rows(self) -> list[Study]:
        with self.sessions() as s:
            return list(s.scalars(select(Study).order_by(Study.id)))

    # -- participants --------------------------------------------------------------------------
    def join(self, slug: str, prolific: crud.ProlificIds | None = None) -> ParticipantRow:
        """A new participant with a counterbalancing seat, assigned in the database in arrival order."""
        runtime = self.study(slug)
        with self.sessions() as s:
            study_row = s.get(Study, runtime.id)
            assert study_row is not None
            try:
                return crud.create_participant(
                    session=s,
                    study=study_row,
                    n_rows=runtime.rows,
                    prolific=prolific,
                    order_for_seat=lambda seat: condition_order(runtime.definition, seat),
                )
            except crud.ParticipantExistsError as exc:
                raise PlatformError(str(exc), 409) from exc

    def prolific_joined(self, slug: str, pid: str) -> bool:
        """Whether this Prolific id already consented to the study (read only: a join link takes no seat)."""
        runtime = self.study(slug)
        with self.sessions() as s:
            found = s.scalar(
                select(ParticipantRow.id).where(
                    ParticipantRow.study_id == runtime.id, ParticipantRow.prolific_pid == pid
                )
            )
        return found is not None

    def participant_row(self, s: Session, token: str) -> ParticipantRow:
        row = crud.get_participant_by_token(session=s, token=token) if token else None
        if row is None or row.status == "withdrawn":
            raise PlatformError("invalid or expired participant token", 401)
        if row.status == "abandoned":
            raise PlatformError("this study session expired after a long pause; its place went to someone else", 410)
        return row

    def evict_idle(self, idle_s: float) -> list[int]:
        """Let go of the sessions nobody has used for ``idle_s`` and that have no scene open: a study day's
        participants come and go, and memory must not keep them all. Everything is in the database, so a
        participant who comes back is loaded (and resumed) again."""
        now = time.monotonic()
        with self._lock:
            idle = [pid for pid, e in self._live.items() if e.client_id is None and now - e.used_at > idle_s]
            for pid in idle:
                entry = self._live.pop(pid)
                self._tokens.pop(entry.token, None)
        return idle

    def sweep_abandoned(self, idle: dt.timedelta) -> list[int]:
        """Abandon active participants idle for ``idle`` with no scene open; their seats reopen."""
        cutoff = utcnow() - idle
        with self._lock:
            connected = {pid for pid, e in self._live.items() if e.client_id is not None}
        with self.sessions() as s:
            rows = s.scalars(
                select(ParticipantRow).where(ParticipantRow.status == "active", ParticipantRow.last_seen_at < cutoff)
            ).all()
            gone = [row for row in rows if row.id not in connected]
            for row in gone:
                crud.abandon_participant(session=s, participant=row)
        for row in gone:
            self.forget(row.id)
        return [row.id for row in gone]

    @contextmanager
    def live(self, token: str) -> Iterator[LiveSession]:
        """The participant's live session, loaded (and resumed) on first use, held under its lock."""
        entry = self._entry(token)
        with entry.lock:
            yield entry

    def _loaded(self, token: str) -> LiveSession | None:
        """The participant's session if it is loaded here: memory only, never the database."""
        with self._lock:
            pid = self._tokens.get(token)
            entry = self._live.get(pid) if pid is not None else None
        if entry is not None:
            entry.used_at = time.monotonic()
        return entry

    def _entry(self, token: str) -> LiveSession:
        known = self._loaded(token)  # the hot path (a command per key press) never touches the database
        if known is not None:
            return known
        with self.sessions() as s:
            row = self.participant_row(s, token)
            pid, slug = row.id, row.study.slug
            entry = self._live.get(pid)
            if entry is not None:
                return entry
            runtime = self.study(slug)
            participant = Participant(
                id=pid,
                condition_order=list(row.condition_order or condition_order(runtime.definition, row.seat_index)),
                position=PlanPosition(row.phase, row.step_index),  # type: ignore[arg-type]
                watched=watched_episodes(s, pid),
            )
        session = ParticipantSession(runtime.definition, runtime.task, participant, self.store)
        with self._lock:
            self._tokens[token] = pid
            return self._live.setdefault(pid, LiveSession(session, token))

    def offset(self, token: str) -> int | None:
        """The step offset of a session loaded here, or None (not loaded, or no longer live).

        Memory only, never the database: the long poll calls it on the event loop, ten times a second
        per waiting page, and reads the offset without the participant's lock (an int read is atomic).
        """
        entry = self._loaded(token)
        return None if entry is None else entry.session.offset

    def set_command(self, token: str, value: float, *, axis: str | None = None, from_keys: bool = False) -> None:
        """The participant's control input (slider, keyboard); the running trial reads it at its next tick."""
        entry = self._entry(token)
        partition = entry.session.task.partition
        name = axis or partition.user_axes[0]
        if name not in partition.user_axes:
            raise PlatformError(f"the participant does not control axis {name!r}", 422)
        entry.set_command(value, partition.axes.index(name), from_keys=from_keys)

    def touch(self, token: str) -> None:
        """Record that the participant is still there (a page poll), at most every ``touch_every_s``."""
        try:
            entry = self._entry(token)
        except PlatformError:
            return  # an ended session has nothing left to keep alive
        now = time.monotonic()
        if now - entry.touched_at < self.touch_every_s:
            return
        entry.touched_at = now
        with self.sessions() as s:
            begin_write(s)
            s.execute(
                update(ParticipantRow)
                .where(ParticipantRow.id == entry.session.participant.id)
                .values(last_seen_at=utcnow())
            )
            s.commit()

    def withdrawn_elsewhere(self) -> list[int]:
        """Participants live here whose row is gone or withdrawn: another instance withdrew them."""
        with self._lock:
            live = list(self._live)
        if not live:
            return []
        with self.sessions() as s:
            kept = set(
                s.scalars(
                    select(ParticipantRow.id).where(ParticipantRow.id.in_(live), ParticipantRow.status != "withdrawn")
                )
            )
        return [pid for pid in live if pid not in kept]

    def live_sessions(self) -> list[LiveSession]:
        with self._lock:
            return list(self._live.values())

    def forget(self, participant_id: int) -> None:
        """Drop a participant's live session (withdrawn); a later use reloads it from the database."""
        with self._lock:
            entry = self._live.pop(participant_id, None)
            if entry is not None:
                self._tokens.pop(entry.token, None)
