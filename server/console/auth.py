"""Signing in to the console: the session cookie, CSRF tokens, sign-out, and the dependencies that require them.

The cookie is ``<id>.<expiry>.<signature>``: an HMAC under a key derived from the admin token, so every instance
accepts it, a forged or altered one is refused, and a new admin token ends every session. Signing out records a
``console_signout`` event naming the session id (as its ``client_id``), which every instance checks: a copy of the
cookie is dead after sign-out too. The CSRF token of a session is an HMAC of its id; every state-changing request
carries it (a form field or the ``X-CSRF-Token`` header) and a browser's ``Origin``, when sent, must be ours.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import secrets
import time
from dataclasses import dataclass
from typing import Annotated
from urllib.parse import parse_qs, quote

from fastapi import Depends, HTTPException, Request, status
from sqlalchemy import select

from server.db.models import Event
from server.deps import PlatformDep, SettingsDep
from server.platform import Platform
from server.settings import Settings

COOKIE = "ioda_console"
COOKIE_PATH = "/console"
SIGN_IN = "/console/sign-in"
HOME = "/console/"
CSRF_FIELD = "csrf"
CSRF_HEADER = "x-csrf-token"
SIGNOUT_EVENT = "console_signout"


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _key(settings: Settings, purpose: str) -> bytes:
    assert settings.admin_token is not None  # Settings refuses to exist without one
    return hmac.new(
        settings.admin_token.get_secret_value().encode(), f"ioda console {purpose}".encode(), "sha256"
    ).digest()


def _sign(settings: Settings, text: str, purpose: str = "session") -> str:
    return _b64(hmac.new(_key(settings, purpose), text.encode(), hashlib.sha256).digest())


def token_matches(settings: Settings, given: str) -> bool:
    """Whether ``given`` is the admin token, compared in constant time."""
    assert settings.admin_token is not None
    return secrets.compare_digest(given.strip().encode(), settings.admin_token.get_secret_value().encode())


@dataclass(frozen=True)
class ConsoleSession:
    """A signed-in experimenter: the session id and when it ends (seconds since the epoch)."""

    id: str
    expires: int
    csrf: str

    @classmethod
    def new(cls, settings: Settings) -> tuple[ConsoleSession, str]:
        """A fresh session and its cookie value."""
        sid, expires = secrets.token_urlsafe(18), int(time.time() + settings.console_session_hours * 3600)
        body = f"{sid}.{expires}"
        return cls(sid, expires, _sign(settings, sid, "csrf")), f"{body}.{_sign(settings, body)}"

    @classmethod
    def read(cls, settings: Settings, cookie: str | None) -> ConsoleSession | None:
        """The session of a cookie whose signature holds and that has not expired, else None."""
        parts = (cookie or "").split(".")
        if len(parts) != 3 or len(cookie or "") > 200 or not parts[1].isdigit():
            return None
        sid, expires, signature = parts
        if not secrets.compare_digest(signature.encode(), _sign(settings, f"{sid}.{expires}").encode()):
            return None
        if int(expires) <= time.time():
            return None
        return cls(sid, int(expires), _sign(settings, sid, "csrf"))


TICKET_PREFIX = "console:"
"""Viewer tickets start with it; a participant's token never does (it is URL-safe base64, without a colon)."""


def ticket(settings: Settings, session: ConsoleSession, target: dict[str, object]) -> str:
    """What a console page writes into viser's localStorage for its scene: what to show, for this session only."""
    body = _b64(json.dumps({**target, "sid": session.id, "exp": session.expires}, separators=(",", ":")).encode())
    return f"{TICKET_PREFIX}{body}.{_sign(settings, body, 'ticket')}"


def read_ticket(settings: Settings, platform: Platform, text: str) -> dict[str, object] | None:
    """The target of a valid ticket (signed, unexpired, its session not signed out), else None."""
    body, _, signature = text.removeprefix(TICKET_PREFIX).partition(".")
    if len(text) > 2000 or not secrets.compare_digest(signature.encode(), _sign(settings, body, "ticket").encode()):
        return None
    try:
        data = json.loads(base64.urlsafe_b64decode(body + "=" * (-len(body) % 4)))
    except ValueError:
        return None
    session = ConsoleSession(str(data.get("sid")), int(data.get("exp", 0)), "")
    if session.expires <= time.time() or signed_out(platform, session):
        return None
    return dict(data)


def signed_out(platform: Platform, session: ConsoleSession) -> bool:
    with platform.sessions() as s:
        found = s.scalar(select(Event.id).where(Event.kind == SIGNOUT_EVENT, Event.client_id == session.id).limit(1))
    return found is not None


def sign_out(platform: Platform, session: ConsoleSession) -> None:
    platform.store.record_event(SIGNOUT_EVENT, None, session.id)


def cookie_options(request: Request, settings: Settings) -> dict[str, object]:
    """HttpOnly, SameSite=Strict, Secure behind TLS, for the console's paths only, until the session ends."""
    secure = request.url.scheme == "https" or (settings.public_url or "").startswith("https://")
    return {
        "path": COOKIE_PATH,
        "httponly": True,
        "samesite": "strict",
        "secure": secure,
        "max_age": int(settings.console_session_hours * 3600),
    }


def _session(request: Request, settings: Settings, platform: Platform) -> ConsoleSession | None:
    session = ConsoleSession.read(settings, request.cookies.get(COOKIE))
    if session is None or signed_out(platform, session):
        return None
    return session


def current(request: Request, settings: Settings, platform: Platform) -> ConsoleSession | None:
    """The request's console session, if it has a valid one (for the sign-in page itself)."""
    return _session(request, settings, platform)


def require_page(request: Request, settings: SettingsDep, platform: PlatformDep) -> ConsoleSession:
    """A console page: without a valid session, 303 to the sign-in page, which then comes back here."""
    session = _session(request, settings, platform)
    if session is None:
        had = "expired" if request.cookies.get(COOKIE) else "needed"
        back = quote(request.url.path + (f"?{request.url.query}" if request.url.query else ""), safe="")
        raise HTTPException(
            status.HTTP_303_SEE_OTHER, "sign in first", headers={"Location": f"{SIGN_IN}?{had}=1&next={back}"}
        )
    return session


def require_api(request: Request, settings: SettingsDep, platform: PlatformDep) -> ConsoleSession:
    """Console data: without a valid session, 401 (the page's script then sends the browser to sign in)."""
    session = _session(request, settings, platform)
    if session is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "sign in to the console first")
    return session


async def form(request: Request) -> dict[str, str]:
    """A form body (``application/x-www-form-urlencoded``), one value per field; empty for any other body."""
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != "application/x-www-form-urlencoded":
        return {}
    try:
        parsed = parse_qs((await request.body()).decode("utf-8"), keep_blank_values=True, max_num_fields=50)
    except (UnicodeDecodeError, ValueError):
        raise HTTPException(status.HTTP_400_BAD_REQUEST, "the form could not be read") from None
    return {name: values[-1] for name, values in parsed.items()}


def same_origin(request: Request, settings: Settings) -> None:
    """A browser's Origin on a state-changing request must be the platform's own (none: not a browser page)."""
    origin = request.headers.get("origin")
    if origin is not None and origin.rstrip("/").lower() not in settings.origins:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this request came from another site")


async def require_write(request: Request, settings: SettingsDep, platform: PlatformDep) -> ConsoleSession:
    """A state-changing console request: a session (a form without one goes to sign in), our Origin, and the
    session's CSRF token."""
    session = _session(request, settings, platform)
    if session is None:
        if request.headers.get("content-type", "").startswith("application/x-www-form-urlencoded"):
            raise HTTPException(
                status.HTTP_303_SEE_OTHER, "sign in first", headers={"Location": f"{SIGN_IN}?expired=1"}
            )
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "sign in to the console first")
    same_origin(request, settings)
    given = request.headers.get(CSRF_HEADER) or (await form(request)).get(CSRF_FIELD, "")
    if not secrets.compare_digest(given.encode(), session.csrf.encode()):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "the form is out of date (CSRF check failed); reload the page")
    return session


PageSession = Annotated[ConsoleSession, Depends(require_page)]
ApiSession = Annotated[ConsoleSession, Depends(require_api)]
WriteSession = Annotated[ConsoleSession, Depends(require_write)]
