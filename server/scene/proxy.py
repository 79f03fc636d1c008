"""One public origin for the scene: the viser client page at ``/scene/`` and its websocket.

viser runs its own HTTP+websocket server on a loopback port with no path prefix. The app serves
the client's single self-contained page and forwards ``/scene/ws`` byte for byte to that port, so
a participant's browser only ever talks to the app. A socket without a valid participant token is
closed before anything reaches viser. ``/scene/control`` carries keyboard commands from the page.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from functools import cache
from pathlib import Path

import viser
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, Response

from server.deps import TOKEN_COOKIE
from server.pages import message_page
from server.platform import Platform, PlatformError

router = APIRouter(tags=["scene"])
CLIENT_PAGE = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
CLOSE_UNAUTHORISED = 4401


def _platform(ws: WebSocket) -> Platform:
    return ws.app.state.platform  # type: ignore[no-any-return]


def _origin_ok(ws: WebSocket) -> bool:
    """A browser says which page opened the socket: only the platform's own pages may (no cross-site socket).
    A client without an Origin header is not a browser page (a script, a benchmark), and the token still decides."""
    origin = ws.headers.get("origin")
    return origin is None or origin.rstrip("/").lower() in ws.app.state.settings.origins


def _token_ok(ws: WebSocket) -> str | None:
    if not _origin_ok(ws):
        return None
    token = ws.cookies.get(TOKEN_COOKIE)
    if not token:
        return None
    try:
        with _platform(ws).sessions() as s:
            _platform(ws).participant_row(s, token)
    except PlatformError:
        return None
    return token


@router.get("/scene/", include_in_schema=False)
def scene_page(request: Request) -> Response:
    """The viser client for a participant's own page; anyone else gets the platform's page, not viser's interface."""
    token = request.cookies.get(TOKEN_COOKIE)
    platform: Platform = request.app.state.platform
    try:
        if not token:
            raise PlatformError("no participant token", 401)
        with platform.sessions() as s:
            platform.participant_row(s, token)
    except PlatformError:
        page = message_page(
            "Please use your study link",
            "This page shows a study only when it is opened from your personal study link.",
            "Open the link you were given to join the study.",
        )
        return HTMLResponse(page, status_code=401, headers={"Cache-Control": "no-store"})
    return HTMLResponse(_client_page(), headers={"Cache-Control": "no-cache"})


# Until the scene has set up its own panel, viser's default one (websocket address, "Save Canvas", "Reset View",
# "Dev Settings", the scene tree) would flash: nothing a participant needs. The scene's first GUI message turns the
# panel back on (participant.js marks the document once the scene's own controls exist).
_HOLD_PANEL = (
    '<style id="ioda-hold">html:not(.ioda-ready) [data-testid="floating-panel-handle"],'
    "html:not(.ioda-ready) .mantine-Paper-root { visibility: hidden !important; }</style>"
)


@cache
def _client_page() -> str:
    return CLIENT_PAGE.read_text(encoding="utf-8").replace("</head>", _HOLD_PANEL + "</head>", 1)


@router.websocket("/scene/ws")
async def scene_socket(ws: WebSocket) -> None:
    """Forward the viser protocol to the scene server on loopback, for token holders only."""
    if _token_ok(ws) is None:
        await ws.close(code=CLOSE_UNAUTHORISED, reason="invalid participant token")
        return
    port = ws.app.state.settings.viser_port
    offered = list(ws.scope.get("subprotocols") or [])
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=offered or None, max_size=None, compression=None
        )
    except OSError:
        await ws.close(code=1013, reason="scene server unavailable")
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def downstream() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def upstream_pump() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    tasks = [asyncio.create_task(downstream()), asyncio.create_task(upstream_pump())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await upstream.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):  # already closed by the browser
            await ws.close()


@router.websocket("/scene/control")
async def control_socket(ws: WebSocket) -> None:
    """Keyboard commands from the participant page: ``{"axis": "x", "value": -1..1}`` per change."""
    token = _token_ok(ws)
    if token is None:
        await ws.close(code=CLOSE_UNAUTHORISED, reason="invalid participant token")
        return
    await ws.accept()
    platform = _platform(ws)
    try:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            try:
                text = message.get("text")
                if text is None:  # a binary frame: the page sends text only
                    raise ValueError
                parsed = json.loads(text)
                value = float(parsed["value"])
                if not math.isfinite(value) or abs(value) > 1.0:
                    raise ValueError
            except (ValueError, KeyError, TypeError, RecursionError):
                await ws.send_json({"error": 'a control message is {"value": a number from -1 to 1}, as text'})
                continue
            platform.set_command(token, value, from_keys=True)
    except WebSocketDisconnect:
        pass
    finally:  # however the socket ends, the keys it carried are released: the robot is not left steering
        with contextlib.suppress(PlatformError):
            platform.set_command(token, 0.0, from_keys=True)
