"""``ioda serve`` under uvicorn, with a graceful stop for a running study.

On SIGTERM (``docker stop``, systemd, a rolling restart) uvicorn closes every connection, then runs the app's
lifespan shutdown. By then the participants' sockets are gone, so nothing could tell them what is happening, and
a participant whose proxy fails over to another instance could resume there before their last steps are written.
:class:`GracefulServer` therefore pauses the study first, while the sockets are still open:

1. stop accepting connections, and ``/healthz`` answers 503 (load balancers stop sending new arrivals);
2. every connected participant is told that the study pauses and will resume, and their trial stops ticking;
3. every step already produced is committed (the writer's flush);
4. then uvicorn's own shutdown: connections closed, the lifespan's scene stop and writer close.

A restarted instance (or another one behind the proxy) resumes each participant from the database: a teleop
trial continues from its last logged step. The process then exits 0, as a supervisor expects of a requested stop.
"""

from __future__ import annotations

import asyncio
import copy
import gc
import logging
import signal
import socket
import time
from types import FrameType
from typing import Any

import uvicorn
from fastapi import FastAPI

from server.app import UVICORN_OPTIONS

log = logging.getLogger("ioda.server")
NOTICE_GRACE_S = 0.5
"""Time for the pause notice to travel viser → the app's proxy → the browser before the sockets close."""
FLUSH_TIMEOUT_S = 30.0
"""Longest wait for the database during the pause; the lifespan's writer close keeps trying after it."""
CONNECTIONS_TIMEOUT_S = 10.0
"""Longest wait for open connections to finish once they were asked to close."""
KEEP_ALIVE_S = 65
"""Idle keep-alive connections stay open this long (uvicorn's default is 5 s): longer than the proxy keeps them
(60 s, deploy/nginx), or nginx may send a request on a connection the app is closing, and retry it on another
instance, which then loads the participant a second time."""
GC_THRESHOLDS = (20_000, 20, 50)
"""Python's are (700, 10, 10). At 50 participants in teleop, even with start-up frozen, that meant young-object
collections in 85% of the control loop's rounds (2.3 ms a round) and full ones every ~10 s (30-90 ms each, every
robot halted for that long)."""


async def pause_participants(app: FastAPI) -> int:
    """Steps 1–3 above, for an app made by ``server.app.create_app``; how many participants were told."""
    app.state.ready = False
    scene = getattr(app.state, "scene", None)
    told = await asyncio.to_thread(scene.pause) if scene is not None else 0
    platform = getattr(app.state, "platform", None)
    if platform is not None:
        started = time.perf_counter()
        try:
            await asyncio.to_thread(platform.writer.flush, FLUSH_TIMEOUT_S)
        except TimeoutError as exc:  # the database is down: the writer keeps the rows and retries at close
            log.error("shutdown: %s", exc)
        stats = platform.writer.stats()
        log.info(
            "shutdown: told %d participant(s) the study pauses; steps submitted %d, written %d, rejected %d, "
            "pending %d (flush %.0f ms)",
            told,
            stats.submitted,
            stats.written,
            stats.rejected,
            stats.pending,
            (time.perf_counter() - started) * 1000,
        )
    if told:
        await asyncio.sleep(NOTICE_GRACE_S)
    return told


class GracefulServer(uvicorn.Server):
    """uvicorn's server, pausing the study (see the module) before it closes the connections."""

    def __init__(self, config: uvicorn.Config, app: FastAPI) -> None:
        super().__init__(config)
        self.app = app

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        settle_memory()

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        for server in self.servers:  # no new arrivals while the others are being paused; uvicorn closes again, a no-op
            server.close()
        try:
            await pause_participants(self.app)
        except Exception:  # a failed pause must not stop the shutdown that flushes the writer
            log.exception("shutdown: pausing the participants failed")
        await super().shutdown(sockets)


def settle_memory() -> None:
    """Once started: what start-up loaded (torch, the policies, viser; ~500k objects) lives as long as the process.

    Frozen out of the collector's sight, a full collection no longer walks it (~0.4 s at 50 participants, a
    pause of every participant's robot), and young objects are collected less often (see ``GC_THRESHOLDS``).
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)


def _absorb(signum: int, _frame: FrameType | None) -> None:
    """uvicorn re-raises the SIGTERM it handled; the stop was graceful, so the exit code stays 0."""


def log_config(log_level: str) -> dict[str, Any]:
    """uvicorn's logging, plus the platform's own ``ioda.*`` loggers on the same handler and level.

    Without it they have no handler: their info lines (abandoned seats, the shutdown record) would be lost.
    """
    config = copy.deepcopy(uvicorn.config.LOGGING_CONFIG)
    config["loggers"]["ioda"] = {"handlers": ["default"], "level": log_level.upper(), "propagate": False}
    return config


def serve(app: FastAPI, host: str, port: int, *, log_level: str = "info") -> None:
    """Run ``app`` until SIGINT or SIGTERM; returns normally after a graceful SIGTERM."""
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level=log_level,
        log_config=log_config(log_level),
        timeout_graceful_shutdown=CONNECTIONS_TIMEOUT_S,
        timeout_keep_alive=KEEP_ALIVE_S,
        **UVICORN_OPTIONS,
    )
    previous = signal.signal(signal.SIGTERM, _absorb)
    try:
        GracefulServer(config, app).run()
    finally:
        signal.signal(signal.SIGTERM, previous)
