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
from pathlib import Path

import viser
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse

from server.deps import TOKEN_COOKIE
from server.platform import Platform, PlatformError

router = APIRouter(tags=["scene"])
CLIENT_PAGE = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
CLOSE_UNAUTHORISED = 4401


def _platform(ws: WebSocket) -> Platform:
    return ws.app.state.platform  # type: ignore[no-any-return]


def _token_ok(ws: WebSocket) -> str | None:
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
async def scene_page(request: Request) -> FileResponse:
    """The viser client (a static page; it shows nothing until its websocket is accepted)."""
    return FileResponse(CLIENT_PAGE, media_type="text/html", headers={"Cache-Control": "no-cache"})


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
            text = await ws.receive_text()
            try:
                message = json.loads(text)
                value = float(message["value"])
                if not math.isfinite(value) or abs(value) > 1.0:
                    raise ValueError
            except (ValueError, KeyError, TypeError):
                await ws.send_json({"error": 'a control message is {"value": a number from -1 to 1}'})
                continue
            platform.set_command(token, value)
    except WebSocketDisconnect:
        platform.set_command(token, 0.0)
