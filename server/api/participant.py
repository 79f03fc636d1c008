"""The participant's routes: the join link, the session shell page and its JSON API, static files.

``GET /join/{slug}`` sets the participant's token cookie (HttpOnly) and sends them to ``/session``.
The shell page reads ``GET /api/session``, which gives the token back to its owner so the page can
put it into ``localStorage["viser-user:ioda-token"]`` for the scene. Nothing here ever returns a
condition name: steps are described by their blind labels ("Robot B") only.
"""

from __future__ import annotations

import asyncio
import math
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from pydantic import StrictFloat, StrictInt, StrictStr
from sqlalchemy.exc import OperationalError

from server.api.arrival import ARRIVAL_COOKIE, ARRIVAL_MAX_AGE_S, Arrival
from server.api.problems import BAD_FIELDS, BODY, SESSION, UNAVAILABLE, AnswerProblem
from server.db import crud
from server.deps import TOKEN_COOKIE, ConsentedTokenDep, PlatformDep, participant_token_of
from server.pages import SCENE_PHASES, STATIC, ended_content, message_page, page_content, session_page, step_view
from server.platform import LiveSession, Platform, PlatformError
from server.scene.tasks import scene_lines_of
from study.answers import AnswerError
from study.definition import LikertItem, TextItem, TlxSubscale
from study.plan import build_plan
from study.session import SessionError

router = APIRouter(tags=["participant"])
SESSION_ROUTE = {**SESSION, **BAD_FIELDS, **UNAVAILABLE}
ANSWERS_ROUTE = {
    **SESSION_ROUTE,
    **BODY,
    422: {
        "model": AnswerProblem,
        "description": "An answer that does not fit, or a body that is not an object of answers: `item` names the item",
    },
}
COOKIE_MAX_AGE_S = 14 * 24 * 3600
"""A closed browser still resumes within two weeks; a study session is far shorter."""

AnswerValue = StrictInt | StrictFloat | StrictStr | None
HtmlFlag = Annotated[bool, Query(description="Also return the step's HTML fragment (the shell page uses it).")]
OffsetGuard = Annotated[
    int | None, Query(description="The step offset the page shows; a mismatch (a stale tab) is refused with 409.")
]


# -- state -----------------------------------------------------------------------------------------
def _envelope(
    token: str | None,
    title: str,
    phase: str,
    index: int,
    offset: int,
    progress: dict[str, Any],
    page: dict[str, Any],
    completion: dict[str, Any] | None,
    html: bool,
) -> dict[str, Any]:
    state: dict[str, Any] = {
        "token": token,
        "study": {"title": title},
        "phase": phase,
        "index": index,
        "offset": offset,
        "progress": progress,
        "scene": phase in SCENE_PHASES,
        "page": page,
        "completion": completion,
    }
    if html:
        state["html"] = step_view(state)
    return state


def _page(live: LiveSession) -> dict[str, Any]:
    step = live.session.step
    questions = live.session.questions() if step.phase in ("questionnaire", "final_questionnaire") else ()
    definition = live.session.definition
    return page_content(step, questions, definition.vocabulary, scene_lines_of(definition.task))


def _state(live: LiveSession, *, html: bool = False) -> dict[str, Any]:
    session = live.session
    step, at, n = session.step, session.offset + 1, len(session.plan)
    completion = None
    if session.finished:
        c = session.completion
        completion = {"code": c.code} if c.code is not None else {"redirect_url": c.redirect_url}
    progress = {"step": at, "steps": n, "label": step.progress, "text": f"Step {at} of {n} · {step.progress}"}
    title = session.definition.title
    return _envelope(live.token, title, step.phase, step.index, at - 1, progress, _page(live), completion, html)


def _ended_state(token: str | None, title: str, declined: bool, *, html: bool = False) -> dict[str, Any]:
    """The state of a participant who declined consent or whose session was closed (abandoned)."""
    page = ended_content(declined)
    progress = {"step": 0, "steps": 0, "label": page["heading"], "text": page["heading"]}
    return _envelope(token, title, "ended", 0, -1, progress, page, None, html)


def current_state(platform: Platform, token: str, *, html: bool = False) -> dict[str, Any]:
    """The participant's state as ``GET /api/session`` returns it.

    Raises:
        PlatformError: 401 for an unknown or withdrawn token.
    """
    try:
        with platform.live(token) as live:
            return _state(live, html=html)
    except PlatformError as exc:
        if exc.status != 410:
            raise
    # Abandoned (declined at consent, or idle until the seat went to someone else): never restarted.
    with platform.sessions() as s:
        row = crud.get_participant_by_token(session=s, token=token)
        if row is None or row.status != "abandoned":  # withdrawn meanwhile
            raise PlatformError("invalid or expired participant token", 401)
        return _ended_state(token, row.study.title, declined=row.phase == "consent", html=html)


def _check_offset(live: LiveSession, offset: int | None) -> None:
    if offset is not None and offset != live.session.offset:
        raise SessionError(
            f"this page shows step {offset + 1}, but the session is at step {live.session.offset + 1}; "
            "it was probably continued in another tab"
        )


# -- the join link and the pages -------------------------------------------------------------------
def _html(text: str, status: int = 200) -> HTMLResponse:
    return HTMLResponse(text, status_code=status, headers={"Cache-Control": "no-store"})


def _cookie_owner(platform: Platform, token: str | None, slug: str) -> tuple[str, str | None, str] | None:
    """(token, Prolific PID, status) of the cookie's participant if they belong to study ``slug``."""
    if not token:
        return None
    with platform.sessions() as s:
        row = crud.get_participant_by_token(session=s, token=token)
        if row is None or row.status == "withdrawn" or row.study.slug != slug:
            return None  # a stale cookie or another study's: a new arrival
        return token, row.prolific_pid, row.status


def _cookie_options(request: Request) -> dict[str, Any]:
    """The participant token's cookie: HttpOnly, same-site, Secure behind TLS, two weeks."""
    return {
        "max_age": COOKIE_MAX_AGE_S,
        "path": "/",
        "httponly": True,
        "samesite": "lax",
        "secure": request.url.scheme == "https",
    }


def _to_session() -> RedirectResponse:
    return RedirectResponse("/session", status_code=303)


def _arrival(request: Request) -> Arrival:
    arrival = Arrival.decode(request.cookies.get(ARRIVAL_COOKIE))
    if arrival is None:
        raise PlatformError("no participant token: open the study's join link first", 401)
    return arrival


@router.get("/join", include_in_schema=False)
@router.get("/join/", include_in_schema=False)
def join_without_study() -> HTMLResponse:
    """A join link cut short: the study's name is missing."""
    return _html(
        message_page(
            "This link is incomplete",
            "The study link is missing the name of the study.",
            "Please copy the whole link you were given, or open it again from the study's page.",
        ),
        404,
    )


@router.get(
    "/join/{slug}",
    response_class=HTMLResponse,
    responses={
        303: {"description": "On to /session: consent first (nothing is created before it), or resume"},
        404: {"description": "No such study"},
        409: {"description": "This Prolific id joined from another browser"},
    },
)
def join(
    slug: str,
    request: Request,
    platform: PlatformDep,
    prolific_pid: Annotated[str | None, Query(alias="PROLIFIC_PID")] = None,
    study_id: Annotated[str | None, Query(alias="STUDY_ID")] = None,
    session_id: Annotated[str | None, Query(alias="SESSION_ID")] = None,
) -> Response:
    """Open a study's link (Prolific ids remembered for consent), or resume the participant this browser holds."""
    if not platform.database_answers():  # nobody could consent now: the paused page, as the proxy shows it
        raise OperationalError("GET /join", None, ConnectionError("the database does not answer"))
    try:
        platform.study(slug)
    except PlatformError:
        return _html(message_page("Study not found", "There is no study at this link.", "Please check the link."), 404)
    try:
        ids = [(v or "").strip() or None for v in (prolific_pid, study_id, session_id)]
        prolific = crud.ProlificIds(*ids) if any(ids) else None
    except ValueError as exc:
        return _html(message_page("This link is not valid", f"{exc}.", "Please check the link."), 400)
    pid = prolific.pid if prolific else None
    owner = _cookie_owner(platform, request.cookies.get(TOKEN_COOKIE), slug)
    # The same browser resumes; a different Prolific id on this browser is another person.
    if owner is not None and owner[2] != "abandoned" and pid in (None, owner[1]):
        return _to_session()
    with platform.sessions() as s:  # paused from the console: whoever is in goes on, nobody new comes in
        study_row = crud.get_study_by_slug(session=s, slug=slug)
        paused = study_row is not None and study_row.recruitment_paused
    if paused:
        return _html(
            message_page(
                "This study is not taking new participants right now",
                "Recruitment for this study is paused for the moment. Thank you for your interest.",
                "Please try the link again later. On Prolific you can return the study if you cannot wait.",
            ),
            503,
        )
    if pid is not None and platform.prolific_joined(slug, pid):
        return _html(
            message_page(
                "You have already started this study",
                "This Prolific ID has already joined this study in another browser.",
                "Please continue in the browser where you started, or contact the researchers through Prolific.",
            ),
            409,
        )
    # Nothing is created yet: the seat is taken when the visitor consents (server/api/arrival.py).
    response = _to_session()
    response.set_cookie(
        ARRIVAL_COOKIE, Arrival(slug, prolific).encode(), **(_cookie_options(request) | {"max_age": ARRIVAL_MAX_AGE_S})
    )
    if owner is not None:  # a stale cookie of an abandoned session: the visitor starts afresh
        response.delete_cookie(TOKEN_COOKIE, path="/")
    return response


def _visitor_state(platform: Platform, request: Request, *, html: bool = False) -> dict[str, Any]:
    """The state of whoever holds the request's cookies: a participant, or a visitor at consent.

    Raises:
        PlatformError: 401 when the request carries neither a participant's token nor a join link's arrival.
    """
    token = participant_token_of(request)
    if token:
        return current_state(platform, token, html=html)
    arrival = Arrival.decode(request.cookies.get(ARRIVAL_COOKIE))
    if arrival is None:
        raise PlatformError("no participant token: open the study's join link first", 401)
    runtime = platform.study(arrival.slug)  # 404 if the study went away meanwhile
    plan = build_plan(runtime.definition, list(runtime.definition.conditions))  # its length only, no seat yet
    step, n = plan[0], len(plan)
    progress = {"step": 1, "steps": n, "label": step.progress, "text": f"Step 1 of {n} · {step.progress}"}
    page = page_content(step, (), runtime.definition.vocabulary, scene_lines_of(runtime.definition.task))
    return _envelope(None, runtime.definition.title, step.phase, step.index, 0, progress, page, None, html)


@router.get("/session", response_class=HTMLResponse)
def session_shell(request: Request, platform: PlatformDep) -> HTMLResponse:
    """The participant's page: the current step, kept current by its script."""
    try:
        state = _visitor_state(platform, request)
    except PlatformError:
        return _html(
            message_page(
                "Please use your study link",
                "This browser has no active study session.",
                "Open the link you were given to join the study. If you started already, use the same browser.",
            ),
            401,
        )
    return _html(session_page(state))


# -- the JSON API ----------------------------------------------------------------------------------
LONG_POLL_MAX_S = 30.0
LONG_POLL_CHECK_S = 0.1
"""How often a waiting request looks at the session (in memory): the page's heading follows the scene
within this, at the cost of a dict look-up per waiting page."""


async def _wait_past(request: Request, platform: Platform, token: str, after: int, seconds: float) -> None:
    """Until the session has left step offset ``after`` (or ended), ``seconds`` have passed, or the server stops.

    A session not loaded here answers at once: the state read then loads it, and the next poll waits.
    """
    deadline = asyncio.get_running_loop().time() + seconds
    # A stopping server (SIGTERM) answers at once rather than holding its shutdown for the poll.
    while platform.offset(token) == after and request.app.state.ready and asyncio.get_running_loop().time() < deadline:
        await asyncio.sleep(LONG_POLL_CHECK_S)


@router.get("/api/session", responses=SESSION_ROUTE)
async def get_session(
    request: Request,
    platform: PlatformDep,
    html: HtmlFlag = False,
    after: Annotated[
        int | None, Query(description="The step offset the page shows: with `wait`, answer once the session moves on.")
    ] = None,
    wait: Annotated[
        float, Query(ge=0, le=LONG_POLL_MAX_S, description="Seconds to wait for the session to leave step `after`.")
    ] = 0.0,
) -> dict[str, Any]:
    """The participant's current step, progress and page content (and their token, to them only).

    With ``after`` and ``wait`` this is a long poll: during the scene phases the scene moves the session
    on by itself, and the page learns of it at once instead of polling every second.
    """
    token = participant_token_of(request)
    if token is None:  # a visitor at consent: nothing to wait for, nothing to keep alive
        return await run_in_threadpool(_visitor_state, platform, request, html=html)
    if after is not None and wait > 0:
        await _wait_past(request, platform, token, after, wait)
    return await run_in_threadpool(_read_and_touch, platform, token, html)


def _read_and_touch(platform: Platform, token: str, html: bool) -> dict[str, Any]:
    state = current_state(platform, token, html=html)
    platform.touch(token)  # a participant on a questionnaire is not idle
    return state


def _accept(platform: Platform, token: str, offset: int | None, html: bool, phase: str) -> dict[str, Any]:
    with platform.live(token) as live:
        _check_offset(live, offset)
        if live.session.step.phase != phase:
            raise SessionError(f"this needs the {phase} step, but the participant is at {live.session.step.phase}")
        live.session.accept()
        return _state(live, html=html)


@router.post("/api/session/consent", responses=SESSION_ROUTE)
def give_consent(
    request: Request, response: Response, platform: PlatformDep, offset: OffsetGuard = None, html: HtmlFlag = False
) -> Any:
    """Agree to the consent text: a visitor from a join link becomes a participant, with a seat; 409 off consent."""
    token = participant_token_of(request)
    if token is not None:
        return _accept(platform, token, offset, html, "consent")
    arrival = _arrival(request)
    if offset not in (None, 0):
        raise SessionError(f"this page shows step {offset + 1}, but a new visitor is at step 1")
    try:
        row = platform.join(arrival.slug, arrival.prolific)  # the seat is taken now, by someone who consented
    except crud.SeatAssignmentError:
        raise PlatformError("the study is very busy right now; please try again in a minute", 503) from None
    except PlatformError as exc:
        if exc.status != 409:
            raise
        raise PlatformError("this Prolific ID has already joined this study in another browser", 403) from None
    response.set_cookie(TOKEN_COOKIE, row.token, **_cookie_options(request))
    response.delete_cookie(ARRIVAL_COOKIE, path="/")
    state = _accept(platform, row.token, None, html, "consent")
    # Behind a proxy that is sticky on the token, this request (made without one) may have reached another
    # instance than the participant's next ones will: let go here, so one instance only holds them live.
    platform.forget(row.id)
    return state


@router.post("/api/session/decline", responses=SESSION_ROUTE)
def decline_consent(
    request: Request, response: Response, platform: PlatformDep, offset: OffsetGuard = None, html: HtmlFlag = False
) -> Any:
    """Decline consent: the session ends (a visitor's leaves an anonymous record; a participant's seat reopens)."""
    token = participant_token_of(request)
    if token is None:
        arrival = _arrival(request)
        runtime = platform.study(arrival.slug)
        title = runtime.definition.title
        # Anonymous, like a withdrawal: the study, never who (the analysis counts it in the participant flow)
        platform.store.record_event("declined", None, None, study_id=runtime.id, study=arrival.slug)
        response.delete_cookie(ARRIVAL_COOKIE, path="/")
        return _ended_state(None, title, declined=True, html=html)
    with platform.live(token) as live:
        _check_offset(live, offset)
        if live.session.step.phase != "consent":
            raise SessionError("consent can only be declined on the consent page")
        with platform.sessions() as s:
            row = platform.participant_row(s, token)
            crud.abandon_participant(session=s, participant=row)
            pid, title = row.id, row.study.title
        platform.forget(pid)
    return _ended_state(token, title, declined=True, html=html)


@router.post("/api/session/continue", responses=SESSION_ROUTE)
def continue_step(
    platform: PlatformDep, token: ConsentedTokenDep, offset: OffsetGuard = None, html: HtmlFlag = False
) -> Any:
    """Instructions read: go on to the phase they introduce; 409 unless at an instructions step."""
    return _accept(platform, token, offset, html, "instructions")


@router.post("/api/session/answers", responses=ANSWERS_ROUTE)
def submit_answers(
    platform: PlatformDep,
    token: ConsentedTokenDep,
    answers: Annotated[dict[str, AnswerValue], Body(description="Item id -> answer.")],
    offset: OffsetGuard = None,
    html: HtmlFlag = False,
) -> Any:
    """Answer the current questionnaire: 200 with the next step, 422 naming the first bad item."""
    with platform.live(token) as live:
        _check_offset(live, offset)
        questions = live.session.questions()  # 409 when the participant is not at a questionnaire
        try:
            for q in questions:
                _finite(q, answers.get(q.id))
            live.session.submit_answers(answers)
        except AnswerError as exc:
            named = str(exc).partition(":")[0]
            item = named if named in {q.id for q in questions} else None
            return JSONResponse({"detail": str(exc), "item": item}, status_code=422)
        return _state(live, html=html)


def _finite(q: LikertItem | TlxSubscale | TextItem, value: AnswerValue) -> None:
    """Refuse NaN and infinities up front (as numbers or as text), which the range checks cannot order."""
    if isinstance(q, TextItem) or value is None or isinstance(value, int):
        return
    try:
        ok = math.isfinite(float(value))
    except ValueError:
        return  # not a number at all: the item's own check says so
    if not ok:
        raise AnswerError(f"{q.id}: expected a finite number, got {value!r}")


# -- static files ----------------------------------------------------------------------------------
@router.get("/static/{name}", include_in_schema=False)
def static_file(name: str) -> FileResponse:
    """The participant pages' CSS and JavaScript (flat folder, no build step, no CDN)."""
    path = STATIC / name
    if name.startswith(".") or not path.is_file() or path.parent != STATIC:
        raise HTTPException(404, f"no static file {name!r}")
    return FileResponse(path, headers={"Cache-Control": "no-cache"})
