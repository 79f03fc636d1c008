"""The whole platform in a background thread of the test process: uvicorn, the app, the scene."""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import uvicorn

from server.app import UVICORN_OPTIONS, create_app
from server.platform import Platform
from server.settings import Settings
from server.stack import free_port, wait_healthy


@dataclass
class LiveServer:
    url: str
    settings: Settings
    app: object

    @property
    def platform(self) -> Platform:
        return self.app.state.platform  # type: ignore[attr-defined, no-any-return]

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://")


@contextmanager
def live_server(database_url: str, studies: Sequence[str], admin_token: str) -> Iterator[LiveServer]:
    http_port, viser_port = free_port(), free_port()
    settings = Settings(database_url=database_url, admin_token=admin_token, http_port=http_port, viser_port=viser_port)
    app = create_app(settings, list(studies))
    config = uvicorn.Config(app, host="127.0.0.1", port=http_port, log_level="warning", **UVICORN_OPTIONS)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{http_port}"
    wait_healthy(url, 60, alive=thread.is_alive)
    try:
        yield LiveServer(url, settings, app)
    finally:
        app.state.ready = False  # as `ioda serve` does on SIGTERM: open long polls answer now
        server.should_exit = True
        thread.join(30)
