"""The experimenter's admin API under ``/admin``: studies, participants, live sessions, cells, export, withdrawal.

Every route needs ``Authorization: Bearer <ADMIN_TOKEN>`` (the router's dependency). The routes block
on the database, so they are plain ``def`` (FastAPI runs them on its thread pool), or hand off to it.
"""

from __future__ import annotations

import datetime as dt
import json
import tempfile
from collections.abc import Iterator
from typing import IO, Annotated, Any, get_args

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, Field
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server import export
from server.api.problems import BAD_FIELDS, NO_PARTICIPANT, NO_STUDY, STUDY_UPLOAD, UNAUTHORISED, UNAVAILABLE
from server.db import crud
from server.db.models import Participant, ParticipantStatus, Seat, Study
from server.deps import AdminDep, PlatformDep
from server.pages import WITHDRAWN
from server.platform import Platform, PlatformError
from study.definition import StudyDefinition, load_study
from study.design import condition_order, square_size
from study.text import TextError, check_text

router = APIRouter(
    prefix="/admin", tags=["admin"], dependencies=[AdminDep], responses={**UNAUTHORISED, **BAD_FIELDS, **UNAVAILABLE}
)

_YAML_TYPES = {"", "application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml", "text/plain"}
_STUDY_BODY = {
    "requestBody": {
        "required": True,
        "description": 'The study definition: YAML text, or JSON `{"yaml": "..."}`.',
        "content": {
            "application/yaml": {"schema": {"type": "string"}},
            "text/plain": {"schema": {"type": "string"}},
            "application/json": {"schema": {"type": "object", "properties": {"yaml": {"type": "string"}}}},
        },
    }
}


class StudyCreated(BaseModel):
    slug: str
    title: str
    conditions: list[str]
    sha256: str
    created: bool
    """False when the same definition was already installed (then the status is 200, not 201)."""


class StudySummary(BaseModel):
    slug: str
    title: str
    conditions: list[str]
    sha256: str
    created_at: dt.datetime
    archived: bool
    participants: dict[str, int] = Field(description="Participants by status (active, completed, ...).")


class StudyDetail(StudySummary):
    yaml: str = Field(description="The normalised definition, defaults filled in.")


class ParticipantInfo(BaseModel):
    id: int
    seat_index: int
    cell: int | None
    condition_order: list[str]
    status: str
    phase: str
    step_index: int
    step: str | None = Field(description="What the participant sees now, in blind labels ('Robot B — trial 1 of 3').")
    progress: float | None = Field(description="Share of the plan done, 0 to 1.")
    prolific_pid: str | None
    prolific_study_id: str | None
    prolific_session_id: str | None
    created_at: dt.datetime
    last_seen_at: dt.datetime
    completed_at: dt.datetime | None
    live: bool = Field(description="Whether the participant's session is loaded in this server.")


class LiveSessionInfo(BaseModel):
    participant_id: int
    study: str
    phase: str
    step: str
    client_id: str | None = Field(description="The scene connection that owns the session, if one is connected.")


class CellInfo(BaseModel):
    cell: int
    condition_order: list[str]
    open: int = Field(description="Seats offered again (their participant abandoned or withdrew).")
    taken: int = Field(description="Seats held by a participant who has not completed (in the seat table).")
    completed: int = Field(description="Seats completed (in the seat table).")
    participants: dict[str, int] = Field(description="Participants in this cell by status.")


class CellsInfo(BaseModel):
    slug: str
    complete_squares: int = Field(description="Fully balanced sets: the fewest completed participants of any cell.")
    cells: list[CellInfo]


def _study_row(s: Session, slug: str) -> Study:
    row = crud.get_study_by_slug(session=s, slug=slug)
    if row is None:
        raise PlatformError(f"no study {slug!r}", 404)
    return row


def _definition(row: Study) -> StudyDefinition:
    return load_study(row.definition_yaml)


def _summary(row: Study, counts: dict[str, int]) -> dict[str, Any]:
    return {
        "slug": row.slug,
        "title": row.title,
        "conditions": list(_definition(row).conditions),
        "sha256": row.definition_sha256,
        "created_at": row.created_at,
        "archived": row.archived,
        "participants": counts,
    }


def _no_participants() -> dict[str, int]:
    return dict.fromkeys(get_args(ParticipantStatus), 0)


def _status_counts(s: Session, study_ids: list[int]) -> dict[int, dict[str, int]]:
    rows = s.execute(
        select(Participant.study_id, Participant.status, func.count())
        .where(Participant.study_id.in_(study_ids))
        .group_by(Participant.study_id, Participant.status)
    ).all()
    out = {i: _no_participants() for i in study_ids}
    for study_id, state, n in rows:
        out[study_id][state] = n
    return out


async def _study_text(request: Request) -> str:
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    body = await request.body()
    if kind == "application/json":
        try:
            data = json.loads(body)
        except ValueError as exc:
            raise PlatformError(f"malformed JSON body: {exc}", 422) from None
        except RecursionError:  # 200,000 nested "[": json's parser recurses once per level
            raise PlatformError("malformed JSON body: nested too deeply", 422) from None
        if not isinstance(data, dict) or not isinstance(data.get("yaml"), str) or set(data) != {"yaml"}:
            raise PlatformError('a JSON body must be {"yaml": "<the study YAML>"}', 422)
        text: str = data["yaml"]
    elif kind in _YAML_TYPES:
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise PlatformError("the study YAML must be UTF-8 text", 422) from None
    else:
        raise PlatformError(f"send the study as application/yaml, text/plain or application/json, not {kind}", 415)
    try:
        check_text(text, "the study YAML")
    except TextError as exc:
        raise PlatformError(str(exc), 422) from None
    # load_study reads a one-line string ending in .yaml as a file path; a request body is always text
    return text if "\n" in text else text + "\n"


@router.post("/studies", status_code=status.HTTP_201_CREATED, openapi_extra=_STUDY_BODY, responses=STUDY_UPLOAD)
async def create_study(request: Request, response: Response, platform: PlatformDep) -> StudyCreated:
    """Install a study from its YAML; 422 names a bad field, 409 if the slug has another definition."""
    text = await _study_text(request)  # async only to read the body; the work below blocks
    return await run_in_threadpool(_install, platform, text, response)


def _install(platform: Platform, text: str, response: Response) -> StudyCreated:
    definition = load_study(text)  # 422 naming the field, before anything touches the database
    with platform.sessions() as s:
        existed = crud.get_study_by_slug(session=s, slug=definition.slug) is not None
    platform.install_study(text)
    if existed:  # the same definition again: nothing was created
        response.status_code = status.HTTP_200_OK
    return StudyCreated(
        slug=definition.slug,
        title=definition.title,
        conditions=list(definition.conditions),
        sha256=definition.sha256,
        created=not existed,
    )


@router.get("/studies")
def list_studies(platform: PlatformDep) -> list[StudySummary]:
    """Every study, with its participants counted by status."""
    rows = platform.study_rows()
    with platform.sessions() as s:
        counts = _status_counts(s, [r.id for r in rows])
    return [StudySummary(**_summary(r, counts[r.id])) for r in rows]


@router.get("/studies/{slug}", responses=NO_STUDY)
def get_study(slug: str, platform: PlatformDep) -> StudyDetail:
    """One study, with its definition as YAML."""
    with platform.sessions() as s:
        row = _study_row(s, slug)
        counts = _status_counts(s, [row.id])[row.id]
    return StudyDetail(**_summary(row, counts), yaml=row.definition_yaml)


@router.get("/studies/{slug}/participants", responses=NO_STUDY)
def list_participants(
    slug: str, platform: PlatformDep, state: Annotated[ParticipantStatus | None, Query(alias="status")] = None
) -> list[ParticipantInfo]:
    """The study's participants with their assignment and progress; ``?status=`` filters."""
    live = {entry.session.participant.id for entry in platform.live_sessions()}
    with platform.sessions() as s:
        row = _study_row(s, slug)
        plans = export.Plans(row.definition_yaml)
        query = (
            select(Participant, Seat.cell)
            .outerjoin(Seat, (Seat.study_id == Participant.study_id) & (Seat.seat_index == Participant.seat_index))
            .where(Participant.study_id == row.id)
            .order_by(Participant.id)
        )
        if state is not None:
            query = query.where(Participant.status == state)
        found = s.execute(query).all()
    out = []
    for p, cell in found:
        step, progress = plans.position(p)
        info = {"cell": cell, "condition_order": list(plans.order(p) or ()), "live": p.id in live}
        info |= {"step": step.progress if step else None, "progress": progress}
        copied = {f: getattr(p, f) for f in ParticipantInfo.model_fields if f not in info and hasattr(Participant, f)}
        out.append(ParticipantInfo(**copied, **info))
    return out


@router.get("/sessions")
def list_sessions(platform: PlatformDep) -> list[LiveSessionInfo]:
    """The participant sessions loaded in this server, and which scene connection owns each."""
    # Read without the session's lock: a running trial holds it, and a glance at the step is safe.
    return [
        LiveSessionInfo(
            participant_id=entry.session.participant.id,
            study=entry.session.definition.slug,
            phase=entry.session.step.phase,
            step=entry.session.step.progress,
            client_id=entry.client_id,
        )
        for entry in platform.live_sessions()
    ]


class WriterInfo(BaseModel):
    submitted: int = Field(description="Steps handed to the writer since this instance started.")
    written: int = Field(description="Steps committed to the database.")
    pending: int = Field(description="Backlog: submitted, not yet written (rises while the database is slow or down).")
    rejected: int = Field(description="Rows the database refused (reported in the log); 0 in a healthy study.")
    retries: int = Field(description="Failed write attempts while the database was unavailable.")
    overflows: int = Field(description="Steps refused because the backlog was full (IODA_WRITER__MAX_PENDING).")
    healthy: bool = Field(description="False from a failed write until the next successful one.")
    last_error: str | None
    max_latency_seconds: float = Field(description="Longest time from a step to its commit.")


class InstanceStatus(BaseModel):
    ready: bool = Field(description="What /healthz says: migrated, studies loaded, scene running, not stopping.")
    live_sessions: int = Field(description="Participant sessions loaded in this instance.")
    connected: int = Field(description="Participants with a scene connection to this instance.")
    writer: WriterInfo


@router.get("/status")
def instance_status(request: Request, platform: PlatformDep) -> InstanceStatus:
    """This instance (behind a proxy: the one that answered): readiness, sessions and the step writer's backlog."""
    stats = platform.writer.stats()
    sessions = platform.live_sessions()
    return InstanceStatus(
        ready=bool(request.app.state.ready),
        live_sessions=len(sessions),
        connected=sum(entry.client_id is not None for entry in sessions),
        writer=WriterInfo(**{name: getattr(stats, name) for name in WriterInfo.model_fields}),
    )


@router.get("/studies/{slug}/cells", responses=NO_STUDY)
def cell_counts(slug: str, platform: PlatformDep) -> CellsInfo:
    """Seats per counterbalancing cell (Latin-square row) by status, with each cell's condition order."""
    with platform.sessions() as s:
        row = _study_row(s, slug)
        definition = _definition(row)
        rows = square_size(len(definition.conditions))
        counts = crud.cell_counts(session=s, study=row, n_rows=rows)
        seated = s.execute(
            select(Participant.seat_index, Participant.status, func.count())
            .where(Participant.study_id == row.id)
            .group_by(Participant.seat_index, Participant.status)
        ).all()
    people = {c: _no_participants() for c in counts}
    for seat, state, n in seated:
        people.setdefault(seat % rows, _no_participants())[state] += n
    cells = [
        CellInfo(
            cell=c.cell,
            condition_order=list(condition_order(definition, c.cell)),
            open=c.open,
            taken=c.taken,
            completed=c.completed,
            participants=people[c.cell],
        )
        for c in counts.values()
    ]
    # balance is about the data that will be analysed: completed participants, per cell
    squares = min((c.participants["completed"] for c in cells), default=0)
    return CellsInfo(slug=slug, complete_squares=squares, cells=cells)


@router.get(
    "/studies/{slug}/export",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/zip": {}}, "description": "The export zip."}, **NO_STUDY},
)
def export_study(slug: str, platform: PlatformDep) -> StreamingResponse:
    """A zip of the study's tidy tables (CSV and Parquet), its YAML and a manifest."""
    platform.writer.flush()  # buffered steps belong in the export
    spool = tempfile.SpooledTemporaryFile(max_size=32 << 20)  # noqa: SIM115 (closed by the stream)
    try:
        with platform.sessions() as s:
            export.snapshot(s)
            row = _study_row(s, slug)
            export.export_study(s, row.id, spool)
    except BaseException:
        spool.close()
        raise
    spool.seek(0)
    headers = {"Content-Disposition": f'attachment; filename="{slug}-export.zip"'}
    return StreamingResponse(_chunks(spool), media_type="application/zip", headers=headers)


def _chunks(file: IO[bytes], size: int = 1 << 20) -> Iterator[bytes]:
    with file:
        while chunk := file.read(size):
            yield chunk


@router.delete("/participants/{participant_id}", status_code=status.HTTP_204_NO_CONTENT, responses=NO_PARTICIPANT)
def withdraw_participant(participant_id: int, platform: PlatformDep, request: Request) -> Response:
    """Withdraw a participant: delete all their data and reopen their seat (unless they had completed)."""
    with platform.sessions() as s:
        if s.get(Participant, participant_id) is None:
            raise PlatformError(f"no participant {participant_id}", 404)
    scene = getattr(request.app.state, "scene", None)
    if scene is not None:  # first: their trial stops ticking, so no step of theirs is made after the delete
        scene.drop(participant_id, WITHDRAWN)
    platform.writer.flush()  # their buffered steps land first, then go with the cascade, not as rejects
    with platform.sessions() as s:
        row = s.get(Participant, participant_id)
        if row is None:
            raise PlatformError(f"no participant {participant_id}", 404)
        try:
            crud.withdraw_participant(session=s, participant=row)
        except crud.ParticipantNotFoundError as exc:
            raise PlatformError(str(exc), 404) from None
    platform.forget(participant_id)  # after the delete, so no request can reload them in between
    return Response(status_code=status.HTTP_204_NO_CONTENT)
