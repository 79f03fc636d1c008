"""The live view and replay pages, the console's own door to the scene server, and the files loaded for replay.

A viewer page writes its ticket where the scene server reads a participant's token (viser's localStorage), then
opens viser's client on ``/console/scene/``, whose socket ``/console/scene/ws`` only a signed-in console
session may open; the scene server hands the connection to :mod:`server.console.viewer`. One viewer per browser tab:
the tabs of one browser share that localStorage, so a tab reads the ticket of the page opened last.
"""

from __future__ import annotations

import asyncio
import contextlib
from html import escape

import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse

from server.console.auth import COOKIE, ApiSession, ConsoleSession, PageSession, WriteSession, signed_out, ticket
from server.console.html import csrf_field, link, notice, page, table
from server.console.imports import CHUNK_BYTES, OWN
from server.console.participants import _participant, name_of
from server.console.runtime import ConsoleDep
from server.deps import PlatformDep, SettingsDep
from server.platform import PlatformError
from server.scene.proxy import CLIENT_PAGE

router = APIRouter(prefix="/console", include_in_schema=False)
ROOT = "/console"
CLOSE_UNAUTHORISED = 4401


def _viewer(value: str, title: str) -> str:
    return (
        f'<div class="viewer" data-ticket="{escape(value)}"><iframe id="viewer" title="{escape(title)}" '
        'allow="fullscreen"></iframe></div>'
        '<p class="muted">Drag to turn the view, scroll to zoom. The controls are in the panel beside the scene.</p>'
    )


@router.get("/participants/{pid}/live")
def live_page(pid: int, session: PageSession, platform: PlatformDep, settings: SettingsDep) -> HTMLResponse:
    """Watch a participant's scene as it happens (read-only; the condition shows here, never to them)."""
    p = _participant(platform, pid)
    body = (
        f"<p>What {escape(name_of(p))} sees, from the step log as it is written (about 0.1 s behind), with the "
        "imagined state the policy acts on drawn as a purple ghost while the state is out of distribution. "
        f"{link(f'{ROOT}/participants/{pid}', 'Their trials')}</p>"
        + _viewer(ticket(settings, session, {"mode": "live", "participant": pid}), f"Live view of {name_of(p)}")
    )
    return page(f"Live: {name_of(p)}", body, session, page_id="viewer")


@router.get("/replay/{source}/{trial_id}")
def replay_page(
    source: str, trial_id: int, session: PageSession, settings: SettingsDep, console: ConsoleDep
) -> HTMLResponse:
    """Replay one logged trial in the scene: play, pause, speed, scrubbing, the timeline."""
    if source != OWN:
        console.imports.path(source)  # 404 for a file that is not loaded
    back = f"{ROOT}/imports/{source}" if source != OWN else f"{ROOT}/"
    body = (
        f"<p>Trial {trial_id} from {escape('the platform database' if source == OWN else source)}. "
        "Play, pause, the speed and the step slider are in the panel; the timeline shows the participant's command, "
        "the policy's action, the OOD score against its threshold and where subgoals were reached. "
        f"{link(back, 'Back')}</p>"
        + _viewer(
            ticket(settings, session, {"mode": "replay", "source": source, "trial": trial_id}),
            f"Replay of trial {trial_id}",
        )
    )
    return page(f"Replay of trial {trial_id}", body, session, page_id="viewer")


# -- the scene server, for console sessions ---------------------------------------------------------
@router.get("/scene/")
def scene_client(session: PageSession) -> HTMLResponse:
    """viser's client page, for the console's viewers."""
    return HTMLResponse(CLIENT_PAGE.read_text(encoding="utf-8"), headers={"Cache-Control": "no-cache"})


def _allowed(ws: WebSocket) -> bool:
    settings, platform = ws.app.state.settings, ws.app.state.platform
    origin = ws.headers.get("origin")
    if origin is not None and origin.rstrip("/").lower() not in settings.origins:
        return False
    session = ConsoleSession.read(settings, ws.cookies.get(COOKIE))
    return session is not None and not signed_out(platform, session)


async def _pump(source: object, sink: object) -> None:
    async for frame in source:  # type: ignore[attr-defined]
        await sink.send(frame)  # type: ignore[attr-defined]


class _Browser:
    """The browser's end as the other end's interface: iterate frames, send frames."""

    def __init__(self, ws: WebSocket) -> None:
        self.ws = ws

    def __aiter__(self) -> _Browser:
        return self

    async def __anext__(self) -> bytes | str:
        message = await self.ws.receive()
        if message["type"] == "websocket.disconnect":
            raise StopAsyncIteration
        data = message.get("bytes")
        return data if data is not None else str(message.get("text", ""))

    async def send(self, frame: bytes | str) -> None:
        await (self.ws.send_bytes(frame) if isinstance(frame, bytes) else self.ws.send_text(frame))


@router.websocket("/scene/ws")
async def scene_socket(ws: WebSocket) -> None:
    """viser's protocol between a console viewer and the scene server, for signed-in console sessions only."""
    if not await asyncio.to_thread(_allowed, ws):
        await ws.close(code=CLOSE_UNAUTHORISED, reason="sign in to the console first")
        return
    offered = list(ws.scope.get("subprotocols") or [])
    try:
        viser_ws = await websockets.connect(
            f"ws://127.0.0.1:{ws.app.state.settings.viser_port}",
            subprotocols=offered or None,
            max_size=None,
            compression=None,
        )
    except OSError:
        await ws.close(code=1013, reason="scene server unavailable")
        return
    await ws.accept(subprotocol=viser_ws.subprotocol)
    browser = _Browser(ws)
    both = [asyncio.create_task(_pump(viser_ws, browser)), asyncio.create_task(_pump(browser, viser_ws))]
    try:
        await asyncio.wait(both, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in both:
            task.cancel()
        await viser_ws.close()
        with contextlib.suppress(Exception):  # already closed by the browser
            await ws.close()


# -- files loaded for replay ------------------------------------------------------------------------
@router.get("/imports")
def imports_page(session: PageSession, console: ConsoleDep) -> HTMLResponse:
    """Replay files: export zips and database backups loaded into the console, and the platform's database."""
    rows = [[link(f"{ROOT}/imports/{OWN}", "The platform's database"), "database", "–"]]
    rows += [
        [link(f"{ROOT}/imports/{f.name}", f.name), f.kind, f"{f.size / 1e6:.1f} MB"] for f in console.imports.files()
    ]
    body = (
        table("Sources of trials to replay", ["File", "Kind", "Size"], rows, table_id="imports")
        + f'<form class="card" id="upload-form" data-chunk="{CHUNK_BYTES}">{csrf_field(session)}'
        '<h2>Load a file</h2><p id="upload-help">An export zip (<code>GET /admin/studies/&lt;slug&gt;/export</code>) '
        "or a backup of a study database (an SQLite file, e.g. "
        "<code>sqlite3 var/ioda.sqlite3 \".backup 'b.sqlite3'\"</code>). "
        f"It is kept in <code>IODA_CONSOLE_DIR/imports</code>; a file copied there is listed too.</p>"
        '<label for="upload-file">File</label>'
        '<input type="file" id="upload-file" required accept=".zip,.sqlite3,.sqlite,.db" '
        'aria-describedby="upload-help">'
        '<div class="actions"><button type="submit" class="primary">Load</button></div>'
        '<p id="upload-status" role="status" aria-live="polite"></p></form>'
    )
    return page("Replay files", body, session, page_id="imports")


@router.get("/imports/{source}")
def import_page(source: str, session: PageSession, console: ConsoleDep) -> HTMLResponse:
    """Every trial of a source, each with its replay."""
    try:
        what, trials = console.imports.trials(source)
    except PlatformError as exc:
        if exc.status == 404:
            raise
        return page("Replay files", notice(str(exc), problem=True), session, page_id="imports", status=exc.status)
    rows = [
        [
            escape(str(t["slug"])),
            str(t["participant_id"]),
            escape(str(t["kind"])),
            escape(str(t["condition"] or "–")),
            escape(str(t["outcome"] or "not ended")),
            str(t["n_steps"]),
            link(f"{ROOT}/replay/{source}/{t['id']}", f"Replay trial {t['id']}"),
        ]
        for t in trials
    ]
    body = f"<p>{escape(what)}: {len(trials)} trials.</p>" + table(
        "Trials",
        ["Study", "Participant", "Kind", "Condition", "Outcome", "Steps logged", "Replay"],
        rows,
        table_id="trials",
    )
    return page(f"Trials of {source if source != OWN else 'the platform database'}", body, session, page_id="imports")


@router.post("/api/imports/{name}")
async def upload(
    name: str, request: Request, session: WriteSession, console: ConsoleDep, offset: int = 0, last: int = 0
) -> dict[str, int]:
    """One chunk of a file loaded into the console (``offset`` in bytes, ``last=1`` on the final chunk)."""
    chunk = await request.body()
    written = await asyncio.to_thread(console.imports.receive, name, offset, chunk, bool(last))
    return {"written": written}


@router.get("/api/tickets")
def tickets(session: ApiSession, settings: SettingsDep, participant: int) -> dict[str, str]:
    """A live view's ticket, for scripts that watch (the platform benchmark's watchers)."""
    return {"ticket": ticket(settings, session, {"mode": "live", "participant": participant})}
