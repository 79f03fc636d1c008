"""The FastAPI application: participant pages and API, the admin API, the scene, ``/healthz``.

One process runs uvicorn (this app) and the viser scene server on its own thread and loopback
port; the app forwards ``/scene/`` and its websocket, so participants see one public origin.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import logging
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse, JSONResponse, Response
from sqlalchemy.exc import DisconnectionError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.api.problems import FieldProblems, Problem, field_problems
from server.db.engine import make_engine
from server.db.migrate import upgrade
from server.db.writer import RecordWriter
from server.memory import trim_memory
from server.pages import PAUSED_PAGE, WITHDRAWN, message_page
from server.platform import Platform, PlatformError
from server.settings import Settings
from study.answers import AnswerError
from study.definition import StudyDefinitionError
from study.session import SessionError

log = logging.getLogger("ioda.server")
MAX_BODY_BYTES = 1_000_000
"""Largest request body accepted: a study YAML or a questionnaire is a few kB."""
JSON_PATHS = ("/api/", "/admin/", "/docs", "/openapi.json", "/healthz")
"""Where a 404 stays JSON whatever the client accepts: the APIs and the operations routes."""
UVICORN_OPTIONS = {"ws_per_message_deflate": False}
"""How every server of this app runs: viser's frames are zstd-compressed already, so deflating the
scene socket again would cost CPU at both ends for nothing."""


class BodyLimit:
    """Refuse oversized bodies with 413, whatever the route, before the app reads any of it.

    A body with a Content-Length is judged by it. One without (chunked) is read here up to the limit and handed
    on whole: raising from inside the app's own read would come out as a 400 "error parsing the body".
    """

    def __init__(self, app: ASGIApp, limit: int = MAX_BODY_BYTES) -> None:
        self.app, self.limit = app, limit

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = JSONResponse({"detail": f"request body larger than {self.limit} bytes"}, status_code=413)
        await response(scope, receive, send)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None:
            if not length.isdigit() or int(length) > self.limit:
                await self._refuse(scope, receive, send)
            else:
                await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        seen = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client left before sending it all
                return
            chunk = message.get("body", b"")
            seen += len(chunk)
            if seen > self.limit:
                await self._refuse(scope, receive, send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        whole = {"type": "http.request", "body": b"".join(chunks), "more_body": False}
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return whole
            return await receive()  # after the body: the disconnect, when it comes

        await self.app(scope, replay, send)


async def _sweep(platform: Platform, settings: Settings) -> None:
    """Every ``sweep_every_s``, abandon idle participants so dropouts do not unbalance the Latin square."""
    idle = dt.timedelta(minutes=settings.abandon_after_minutes)
    while True:
        await asyncio.sleep(settings.sweep_every_s)
        try:
            gone = await asyncio.to_thread(platform.sweep_abandoned, idle)
        except Exception:  # a database hiccup must not end the sweeping
            log.exception("abandon sweep failed")
            continue
        if gone:
            log.info("abandoned idle participants %s; their seats are offered again", gone)
        # Sessions idle for a tenth of the abandon time (at most 5 minutes) leave memory; their rows stay.
        if platform.evict_idle(min(300.0, settings.abandon_after_minutes * 6)):
            trim_memory()


WATCH_EVERY_S = 2.0
"""How often an instance looks for its live participants withdrawn on another instance."""


async def _watch_withdrawals(platform: Platform, scene: Any) -> None:
    """A participant withdrawn through another instance stops here within seconds, and nothing of theirs is kept."""
    while True:
        await asyncio.sleep(WATCH_EVERY_S)
        try:
            gone = await asyncio.to_thread(platform.withdrawn_elsewhere)
        except Exception:  # the database may be down for a moment: look again next time
            log.debug("withdrawal watch failed", exc_info=True)
            continue
        for pid in gone:
            if scene is not None:
                await asyncio.to_thread(scene.drop, pid, WITHDRAWN)
            platform.forget(pid)
            log.info("participant %s was withdrawn on another instance; their scene here is stopped", pid)


def create_app(settings: Settings, studies: Sequence[str] = (), *, scene: bool = True) -> FastAPI:
    """The app; ``studies`` are YAML texts installed at start-up (the demo study by default)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        writer = RecordWriter(
            engine,
            flush_interval=settings.writer.flush_interval_ms / 1000,
            batch_size=settings.writer.batch_size,
            max_pending=settings.writer.max_pending,
        )
        # A page that polls keeps its participant alive: it says so well within the idle time.
        platform = Platform(
            engine, writer, touch_every_s=min(60.0, settings.abandon_after_minutes * 60 / 4), served=scene
        )
        for source in studies:
            platform.install_study(source)
        app.state.platform = platform
        scene_server = None
        if scene:
            from server.scene.server import SceneServer

            scene_server = SceneServer(platform, settings)
            scene_server.start()
        app.state.scene = scene_server
        from server.console import Console  # the experimenter's console: its viewers take console scene connections

        app.state.console = Console(platform, settings)
        app.state.console.attach(scene_server)
        sweeper = asyncio.create_task(_sweep(platform, settings))
        watcher = asyncio.create_task(_watch_withdrawals(platform, scene_server))
        app.state.ready = True
        try:
            yield
        finally:
            app.state.ready = False
            sweeper.cancel()
            watcher.cancel()
            app.state.console.stop()
            if scene_server is not None:
                scene_server.stop()  # ends running trials, so their last steps reach the writer
            writer.close()  # flushes every buffered step
            engine.dispose()

    app = FastAPI(
        title="IODA study platform",
        summary="Partitioned-control user studies with RL policies and IODA.",
        lifespan=lifespan,
        # No OpenTelemetry here: its per-request and per-message provider look-ups were ~7% of the
        # server's time with dozens of participants in teleop.
        telemetry={"tracing": False, "metrics": False, "logs": False},
    )
    app.state.settings = settings
    app.state.ready = False
    app.add_middleware(BodyLimit)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        # The same shape as every other refusal: a sentence in `detail` (the schema says so), the fields beside it.
        return JSONResponse(field_problems(list(exc.errors())), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        # A person who mistypes a link in a browser gets a page, not JSON; API clients keep JSON.
        wants_page = "text/html" in request.headers.get("accept", "") and not request.url.path.startswith(JSON_PATHS)
        if exc.status_code == 404 and request.method == "GET" and wants_page:
            page = message_page("Page not found", "There is nothing at this address.", "Please check the study link.")
            return HTMLResponse(page, status_code=404, headers={"Cache-Control": "no-store"})
        return await http_exception_handler(request, exc)

    @app.exception_handler(OperationalError)
    @app.exception_handler(DisconnectionError)
    async def database_down(request: Request, exc: Exception) -> Response:
        # The database does not answer (an outage, a restart): say "paused", as the proxy does when no instance
        # answers, and let the browser retry. Readiness (/healthz) reports the same state.
        log.warning("database unavailable: %s", str(exc).splitlines()[0])
        headers = {"Retry-After": "10", "Cache-Control": "no-store"}
        if "text/html" in request.headers.get("accept", "") and not request.url.path.startswith(JSON_PATHS):
            return HTMLResponse(PAUSED_PAGE.read_text(encoding="utf-8"), status_code=503, headers=headers)
        return JSONResponse({"detail": "the study database is unavailable; try again shortly"}, 503, headers=headers)

    @app.exception_handler(PlatformError)
    async def platform_error(_: Request, exc: PlatformError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)

    @app.exception_handler(StudyDefinitionError)
    async def definition_error(_: Request, exc: StudyDefinitionError) -> JSONResponse:
        return JSONResponse({"detail": str(exc), "problems": [list(p) for p in exc.problems]}, status_code=422)

    @app.exception_handler(AnswerError)
    async def answer_error(_: Request, exc: AnswerError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(SessionError)
    async def session_error(_: Request, exc: SessionError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.get("/healthz", tags=["operations"], responses={503: {"description": "Starting, stopping or no database"}})
    async def healthz(request: Request) -> JSONResponse:
        """200 once the database is migrated, the studies are loaded and the scene server runs, while the database
        answers; 503 otherwise, so a load balancer sends new arrivals elsewhere."""
        if not request.app.state.ready:
            return JSONResponse({"status": "starting"}, status_code=503)
        if not await asyncio.to_thread(request.app.state.platform.database_answers):
            return JSONResponse({"status": "database unavailable"}, status_code=503)
        return JSONResponse({"status": "ok"}, status_code=200)

    from server import console
    from server.api import admin, participant
    from server.scene import proxy

    app.include_router(console.router)  # /console/...: every /admin path stays the bearer-token API
    app.include_router(admin.router)
    app.include_router(participant.router)
    app.include_router(proxy.router)

    @app.options("/{path:path}", include_in_schema=False)
    async def options(request: Request) -> Response:
        """Which methods a path takes: every route of the path counts (Starlette's 405 names only the first)."""
        methods = allowed_methods(app, request.scope)
        if not methods:
            return JSONResponse({"detail": "Not Found"}, status_code=404)
        return Response(status_code=204, headers={"Allow": ", ".join(sorted({*methods, "OPTIONS"}))})

    app.openapi = lambda: accurate_openapi(app)  # type: ignore[method-assign]
    return app


HTTP_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def allowed_methods(app: FastAPI, scope: Scope) -> set[str]:
    """The methods some route of the app fully matches at the request's path (OPTIONS aside)."""
    found: set[str] = set()
    for method in HTTP_METHODS:
        probe = {**scope, "method": method}
        for route in app.router.routes:
            if getattr(route, "methods", None) == {"OPTIONS"}:
                continue  # the OPTIONS answer itself
            if route.matches(probe)[0] == Match.FULL:
                found.add(method)
                break
    return found


def accurate_openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's schema with its validation-error body replaced by the one this app sends (see server.api.problems)."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
        text = json.dumps(schema).replace(
            "#/components/schemas/HTTPValidationError", "#/components/schemas/FieldProblems"
        )
        schema = json.loads(text)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components.pop("HTTPValidationError", None)
        components.pop("ValidationError", None)
        components.setdefault(
            "FieldProblems", FieldProblems.model_json_schema(ref_template="#/components/schemas/{model}")
        )
        components.setdefault("Problem", Problem.model_json_schema())
        app.openapi_schema = schema
    return app.openapi_schema
