"""FastAPI dependencies: the platform, the admin check, the participant's token."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request, status

from server.api.arrival import ARRIVAL_COOKIE
from server.platform import Platform
from server.settings import Settings

TOKEN_COOKIE = "ioda_token"
"""The participant's token, set by the join link; the scene page copies it into viser's localStorage."""


def get_platform(request: Request) -> Platform:
    return request.app.state.platform  # type: ignore[no-any-return]


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


PlatformDep = Annotated[Platform, Depends(get_platform)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def require_admin(settings: SettingsDep, authorization: Annotated[str | None, Header()] = None) -> None:
    """``Authorization: Bearer <ADMIN_TOKEN>``, compared in constant time."""
    expected = settings.admin_token.get_secret_value() if settings.admin_token else None
    scheme, _, given = (authorization or "").partition(" ")
    if not expected or scheme.lower() != "bearer" or not secrets.compare_digest(given.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "admin routes need the header 'Authorization: Bearer <ADMIN_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )


AdminDep = Depends(require_admin)


def participant_token_of(request: Request) -> str | None:
    """The caller's participant token, if any: the ``X-Participant-Token`` header (scripts), else the cookie."""
    return request.headers.get("x-participant-token") or request.cookies.get(TOKEN_COOKIE) or None


def participant_token(request: Request, x_participant_token: Annotated[str | None, Header()] = None) -> str:
    """The caller's participant token: the join cookie, or an ``X-Participant-Token`` header (scripts)."""
    token = x_participant_token or request.cookies.get(TOKEN_COOKIE)
    if not token:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "no participant token: open the study's join link first")
    return token


TokenDep = Annotated[str, Depends(participant_token)]


def consented_token(request: Request, x_participant_token: Annotated[str | None, Header()] = None) -> str:
    """As :func:`participant_token`, but a visitor at consent (a join link's cookie, no participant yet) gets 409."""
    token = x_participant_token or request.cookies.get(TOKEN_COOKIE)
    if token:
        return token
    if request.cookies.get(ARRIVAL_COOKIE):
        raise HTTPException(status.HTTP_409_CONFLICT, "this needs a participant: give consent first")
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, "no participant token: open the study's join link first")


ConsentedTokenDep = Annotated[str, Depends(consented_token)]
