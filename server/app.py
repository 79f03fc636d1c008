"""The FastAPI application: participant pages and API, the admin API, the scene, ``/healthz``.

One process runs uvicorn (this app) and the viser scene server on its own thread and loopback
port; the app forwards ``/scene/`` and its websocket, so participants see one public origin.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from server.db.engine import make_engine
from server.db.migrate import upgrade
from server.db.writer import RecordWriter
from server.platform import Platform, PlatformError
from server.settings import Settings
from study.answers import AnswerError
from study.definition import StudyDefinitionError
from study.session import SessionError

log = logging.getLogger("ioda.server")
MAX_BODY_BYTES = 1_000_000
"""Largest request body accepted: a study YAML or a questionnaire is a few kB."""
UVICORN_OPTIONS = {"ws_per_message_deflate": False}
"""How every server of this app runs: viser's frames are zstd-compressed already, so deflating the
scene socket again would cost CPU at both ends for nothing."""


class BodyLimit:
    """Refuse oversized bodies with 413 before they are read, whatever the route."""

    def __init__(self, app: ASGIApp, limit: int = MAX_BODY_BYTES) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.limit):
            response = JSONResponse({"detail": f"request body larger than {self.limit} bytes"}, status_code=413)
            await response(scope, receive, send)
            return
        seen = 0

        async def limited() -> dict:  # type: ignore[type-arg]
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                raise PlatformError(f"request body larger than {self.limit} bytes", 413)
            return message

        await self.app(scope, limited, send)


async def _sweep(platform: Platform, settings: Settings) -> None:
    """Every minute, abandon idle participants so dropouts do not unbalance the Latin square."""
    idle = dt.timedelta(minutes=settings.abandon_after_minutes)
    while True:
        await asyncio.sleep(60)
        try:
            gone = await asyncio.to_thread(platform.sweep_abandoned, idle)
        except Exception:  # a database hiccup must not end the sweeping
            log.exception("abandon sweep failed")
            continue
        if gone:
            log.info("abandoned idle participants %s; their seats are offered again", gone)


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
        platform = Platform(engine, writer)
        for source in studies:
            platform.install_study(source)
        app.state.platform = platform
        scene_server = None
        if scene:
            from server.scene.server import SceneServer

            scene_server = SceneServer(platform, settings)
            scene_server.start()
        app.state.scene = scene_server
        sweeper = asyncio.create_task(_sweep(platform, settings))
        app.state.ready = True
        try:
            yield
        finally:
            app.state.ready = False
            sweeper.cancel()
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

    @app.get("/healthz", tags=["operations"])
    async def healthz(request: Request) -> JSONResponse:
        """200 once the database is migrated, the studies are loaded and the scene server runs."""
        ready = bool(request.app.state.ready)
        return JSONResponse({"status": "ok" if ready else "starting"}, status_code=200 if ready else 503)

    from server.api import admin, participant
    from server.scene import proxy

    app.include_router(admin.router)
    app.include_router(participant.router)
    app.include_router(proxy.router)
    return app
