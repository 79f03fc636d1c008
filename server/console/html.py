"""HTML of the console: the page layout and the small pieces every page uses. Everything shown is escaped here."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from html import escape
from string import Template

from fastapi.responses import HTMLResponse

from server.console.auth import CSRF_FIELD, ConsoleSession
from server.pages import ASSETS

CONSOLE = ASSETS / "console"
STATIC = CONSOLE / "static"


@cache
def _template(name: str) -> Template:
    return Template((CONSOLE / name).read_text(encoding="utf-8"))


def csrf_field(session: ConsoleSession) -> str:
    return f'<input type="hidden" name="{CSRF_FIELD}" value="{escape(session.csrf)}">'


def post_button(
    session: ConsoleSession,
    action: str,
    label: str,
    fields: Mapping[str, str] | None = None,
    *,
    kind: str = "secondary",
    target: str | None = None,
) -> str:
    """A one-button form that POSTs to ``action`` with the session's CSRF token."""
    hidden = "".join(f'<input type="hidden" name="{escape(k)}" value="{escape(v)}">' for k, v in (fields or {}).items())
    to = f' target="{escape(target)}"' if target else ""
    return (
        f'<form method="post" action="{escape(action)}" class="inline"{to}>{csrf_field(session)}{hidden}'
        f'<button type="submit" class="{kind}">{escape(label)}</button></form>'
    )


def link(href: str, text: str, cls: str = "") -> str:
    extra = f' class="{cls}"' if cls else ""
    return f'<a href="{escape(href)}"{extra}>{escape(text)}</a>'


def table(caption: str, headers: Sequence[str], rows: Iterable[Sequence[str]], *, table_id: str = "") -> str:
    """A table with a caption and column headers; cells are HTML already (escape what you put in)."""
    head = "".join(f'<th scope="col">{escape(h)}</th>' for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    ident = f' id="{table_id}"' if table_id else ""
    empty = f'<tr><td colspan="{len(headers)}" class="muted">None yet.</td></tr>' if not body else ""
    return (
        f"<table{ident}><caption>{escape(caption)}</caption><thead><tr>{head}</tr></thead>"
        f"<tbody>{body or empty}</tbody></table>"
    )


def notice(text: str, *, problem: bool = False) -> str:
    role = "alert" if problem else "status"
    return f'<p class="notice{" problem" if problem else ""}" role="{role}">{escape(text)}</p>'


def _nav(session: ConsoleSession | None) -> str:
    if session is None:
        return ""
    links = "".join(
        f"<li>{link(h, t)}</li>" for h, t in (("/console/", "Studies"), ("/console/imports", "Replay files"))
    )
    signout = post_button(session, "/console/sign-out", "Sign out")
    return f'<nav aria-label="Console"><ul>{links}</ul></nav><div class="signout">{signout}</div>'


def page(
    title: str,
    body: str,
    session: ConsoleSession | None,
    *,
    page_id: str = "",
    heading: str | None = None,
    status: int = 200,
) -> HTMLResponse:
    """A whole console page; never cached (it shows live data and a CSRF token)."""
    text = _template("page.html").substitute(
        title=escape(title),
        heading=escape(heading or title),
        page=escape(page_id),
        csrf=escape(session.csrf) if session else "",
        nav=_nav(session),
        body=body,
    )
    return HTMLResponse(text, status_code=status, headers={"Cache-Control": "no-store"})


def sign_in_page(
    message: str, next_path: str, hours: float, *, status: int = 200, problem: bool = False
) -> HTMLResponse:
    body = (
        _template("signin.html")
        .substitute(
            hours=f"{hours:g}",
            message=notice(message, problem=problem) if message else "",
            next=escape(next_path),
            described=" signin-message" if message else "",
        )
        .replace('class="notice', 'id="signin-message" class="notice', 1)
    )
    return page("Sign in", body, None, page_id="signin", heading="Experimenter's console", status=status)
