"""Signing in (``/console/sign-in``) and out, and the console's static files (no data in them, so no sign-in needed)."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, RedirectResponse, Response

from server.console.auth import (
    COOKIE,
    COOKIE_PATH,
    HOME,
    SIGN_IN,
    ConsoleSession,
    WriteSession,
    cookie_options,
    current,
    form,
    same_origin,
    sign_out,
    token_matches,
)
from server.console.html import STATIC, sign_in_page
from server.deps import PlatformDep, SettingsDep

router = APIRouter(include_in_schema=False)
_one_at_a_time = asyncio.Lock()
"""Guesses queue behind each other's delay, so parallel requests guess no faster than one after another."""


def _back_to(path: str | None) -> str:
    """Where to go after signing in: a console page of this site, never another site (``//host``, ``\\``)."""
    if path and path.startswith(HOME) and "//" not in path and "\\" not in path:
        return path
    return HOME


@router.get("/console/sign-in")
def sign_in_form(
    request: Request, settings: SettingsDep, platform: PlatformDep, expired: int = 0, needed: int = 0, out: int = 0
) -> Response:
    """The sign-in page (already signed in: on to the console)."""
    back = _back_to(request.query_params.get("next"))
    if current(request, settings, platform) is not None:
        return RedirectResponse(back, status_code=303)
    message = (
        "You have signed out."
        if out
        else "Your sign-in has expired or is no longer valid. Please sign in again."
        if expired
        else "Please sign in to see that page."
        if needed
        else ""
    )
    return sign_in_page(message, back, settings.console_session_hours, status=200)


@router.post("/console/sign-in")
async def sign_in(request: Request, settings: SettingsDep, platform: PlatformDep) -> Response:
    """Check the admin token: a session cookie and on to the console, or (after a delay) the form again."""
    same_origin(request, settings)
    data = await form(request)
    back = _back_to(data.get("next"))
    async with _one_at_a_time:
        right = token_matches(settings, data.get("token", ""))
        if not right:
            await asyncio.sleep(settings.console_signin_delay_s)
    if not right:
        return sign_in_page(
            "That is not the admin token. Check it (it is ADMIN_TOKEN of the server) and try again.",
            back,
            settings.console_session_hours,
            status=401,
            problem=True,
        )
    session, value = ConsoleSession.new(settings)
    await run_in_threadpool(platform.store.record_event, "console_signin", None, session.id)
    response = RedirectResponse(back, status_code=303)
    response.set_cookie(COOKIE, value, **cookie_options(request, settings))  # type: ignore[arg-type]
    return response


@router.post("/console/sign-out")
async def sign_out_route(session: WriteSession, platform: PlatformDep) -> RedirectResponse:
    """End the session on every instance, and forget the cookie."""
    await run_in_threadpool(sign_out, platform, session)
    response = RedirectResponse(f"{SIGN_IN}?out=1", status_code=303)
    response.delete_cookie(COOKIE, path=COOKIE_PATH)
    return response


@router.get("/console/assets/{name}")
def asset(name: str) -> FileResponse:
    """The console's CSS and JavaScript (a flat folder, no build step, no CDN)."""
    path = STATIC / name
    if name.startswith(".") or not path.is_file() or path.parent != STATIC:
        raise HTTPException(404, f"no console file {name!r}")
    return FileResponse(path, headers={"Cache-Control": "no-cache"})
