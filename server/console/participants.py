"""The console's participant pages: one participant with their trials, and withdrawing them (after a confirmation
that names them and says what will happen)."""

from __future__ import annotations

from html import escape

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse

from server.api import admin
from server.console.auth import PageSession, WriteSession
from server.console.html import csrf_field, link, page, table
from server.console.imports import OWN
from server.console.logs import db_trials
from server.db.models import Participant
from server.deps import PlatformDep
from server.platform import Platform, PlatformError

router = APIRouter(prefix="/console", include_in_schema=False)
ROOT = "/console"


def _participant(platform: Platform, pid: int) -> dict[str, object]:
    with platform.sessions() as s:
        p = s.get(Participant, pid)
        if p is None:
            raise PlatformError(f"no participant {pid} (withdrawn, or never there)", 404)
        return {
            "id": p.id,
            "slug": p.study.slug,
            "status": p.status,
            "phase": p.phase,
            "preview": p.preview,
            "pid": p.prolific_pid,
            "order": list(p.condition_order or ()),
            "seat": p.seat_index,
        }


def name_of(p: dict[str, object]) -> str:
    """How the console names a participant: their id, their Prolific id if any, and preview if they are one."""
    extra = f", Prolific {p['pid']}" if p["pid"] else ""
    return f"participant {p['id']}{extra}{' (preview)' if p['preview'] else ''}"


@router.get("/participants/{pid}")
def participant_page(pid: int, session: PageSession, platform: PlatformDep) -> HTMLResponse:
    """One participant: where they are, their condition order, every trial with its replay."""
    p = _participant(platform, pid)
    with platform.engine.connect() as conn:
        trials = db_trials(conn, pid)
    rows = [
        [
            str(t["plan_index"] + 1),
            escape(t["kind"]),
            escape(t["condition"] or "–"),
            "–" if t["block"] is None else str(t["block"] + 1),
            escape(t["outcome"] or "not ended"),
            str(t["n_steps"]),
            link(f"{ROOT}/replay/{OWN}/{t['id']}", f"Replay trial {t['id']}"),
        ]
        for t in trials
    ]
    slug = str(p["slug"])
    body = (
        f"<p>Study {link(f'{ROOT}/studies/{slug}', slug)} · status <strong>{escape(str(p['status']))}</strong> · "
        f"at <strong>{escape(str(p['phase']))}</strong> · condition order {escape(' → '.join(p['order']))}</p>"  # type: ignore[arg-type]
        f'<p class="actions">{link(f"{ROOT}/participants/{pid}/live", "Watch live", "button primary")} '
        f"{link(f'{ROOT}/participants/{pid}/withdraw', 'Withdraw…', 'button secondary')}</p>"
        + table(
            "Trials",
            ["Plan step", "Kind", "Condition", "Block", "Outcome", "Steps logged", "Replay"],
            rows,
            table_id="trials",
        )
    )
    return page(name_of(p).capitalize(), body, session, page_id="participant")


def _consequence(p: dict[str, object]) -> str:
    if p["preview"]:
        return "This preview and everything it logged will be deleted. It never held a seat."
    what = "Everything they produced (trials, steps, predictions, answers, events) will be deleted"
    if p["status"] == "completed":
        return (
            f"{what}. They had completed the study: their seat stays completed, so the Latin square keeps counting "
            "it and no one is seated there again; the analysis counts them as withdrawn. This cannot be undone."
        )
    return f"{what}, and their seat is offered to the next arrival. This cannot be undone."


@router.get("/participants/{pid}/withdraw")
def confirm_withdraw(pid: int, session: PageSession, platform: PlatformDep) -> HTMLResponse:
    """What withdrawing this participant will do, and the button that does it."""
    p = _participant(platform, pid)
    body = (
        f'<form method="post" action="{ROOT}/participants/{pid}/withdraw" class="card problem" id="withdraw-form" '
        f'aria-describedby="withdraw-what">{csrf_field(session)}'
        f'<p id="withdraw-what"><strong>Withdraw {escape(name_of(p))}</strong> (status {escape(str(p["status"]))}) '
        f"from study {escape(str(p['slug']))}? {escape(_consequence(p))}</p>"
        f'<div class="actions">{link(f"{ROOT}/participants/{pid}", "No, keep them", "button primary")}'
        f'<button type="submit" class="danger">Yes, withdraw {escape(name_of(p))}</button></div></form>'
    )
    return page(f"Withdraw {name_of(p)}", body, session, page_id="withdraw")


@router.post("/participants/{pid}/withdraw")
async def withdraw(pid: int, request: Request, session: WriteSession, platform: PlatformDep) -> RedirectResponse:
    """Withdraw the participant as ``DELETE /admin/participants/{id}`` does; back to the study."""
    slug = str((await run_in_threadpool(_participant, platform, pid))["slug"])
    await run_in_threadpool(admin.withdraw_participant, pid, platform, request)
    return RedirectResponse(f"{ROOT}/studies/{slug}?withdrawn={pid}", status_code=303)
