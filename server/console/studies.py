"""The console's study pages: the list, creating one from YAML, recruitment, preview, progress, export, analysis."""

from __future__ import annotations

from html import escape
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, StreamingResponse
from sqlalchemy import func, select

from server.api import admin
from server.console.auth import ApiSession, PageSession, WriteSession, form
from server.console.fields import field_line
from server.console.html import csrf_field, link, notice, page, post_button, table
from server.console.progress import progress, study_row
from server.console.runtime import ConsoleDep
from server.db import crud
from server.db.models import Participant, Study
from server.deps import TOKEN_COOKIE, PlatformDep, SettingsDep
from server.platform import Platform, PlatformError
from study.definition import StudyDefinitionError, load_study
from study.design import condition_order, square_size
from study.text import TextError, check_text

router = APIRouter(prefix="/console", include_in_schema=False)
ROOT = "/console"


def _counts(platform: Platform) -> dict[int, dict[str, int]]:
    out: dict[int, dict[str, int]] = {}
    with platform.sessions() as s:
        query = select(Participant.study_id, Participant.status, Participant.preview, func.count())
        for study_id, state, preview, n in s.execute(
            query.group_by(Participant.study_id, Participant.status, Participant.preview)
        ):
            key = "previews" if preview else state
            out.setdefault(study_id, {})[key] = out.get(study_id, {}).get(key, 0) + n
    return out


@router.get("/")
def studies(session: PageSession, platform: PlatformDep) -> HTMLResponse:
    """Every study with its participants by status, recruitment, and its pages."""
    counts = _counts(platform)
    rows = []
    for st in platform.study_rows():
        c = counts.get(st.id, {})
        people = ", ".join(f"{c.get(k, 0)} {k}" for k in ("active", "completed", "abandoned"))
        toggle = post_button(
            session,
            f"{ROOT}/studies/{st.slug}/recruitment",
            "Resume recruitment" if st.recruitment_paused else "Pause recruitment",
            {"paused": "0" if st.recruitment_paused else "1"},
        )
        rows.append(
            [
                link(f"{ROOT}/studies/{st.slug}", st.slug),
                escape(st.title),
                people + (f"; {c['previews']} preview" if c.get("previews") else ""),
                ("<strong>paused</strong>" if st.recruitment_paused else "open") + toggle,
                link(f"{ROOT}/studies/{st.slug}", "Progress")
                + " · "
                + link(f"{ROOT}/studies/{st.slug}/export", "Export zip"),
            ]
        )
    body = (
        f'<p class="actions">{link(f"{ROOT}/studies/new", "Create a study from YAML", "button primary")}</p>'
        + table("Studies", ["Study", "Title", "Participants", "Recruitment", "Pages"], rows, table_id="studies")
    )
    return page("Studies", body, session, page_id="studies")


# -- creating ---------------------------------------------------------------------------------------
def _create_form(session: Any, text: str = "", problems: list[tuple[str, str]] | None = None, message: str = "") -> str:
    errors = ""
    if problems:
        items = []
        for path, msg in problems:
            line = field_line(text, path)
            at = f' <a href="#yaml-line-{line}">line {line}</a>' if line else ""
            items.append(f"<li><code>{escape(path)}</code>: {escape(msg)}{at}</li>")
        listing = []
        marked = {field_line(text, p): m for p, m in problems}
        for n, line_text in enumerate(text.splitlines(), start=1):
            flag = f'<span class="field-error">↑ {escape(marked[n])}</span>' if n in marked else ""
            listing.append(
                f'<li id="yaml-line-{n}"{" class=bad" if flag else ""}>'
                f"<code>{escape(line_text) or ' '}</code>{flag}</li>"
            )
        errors = (
            '<div class="card problem" role="alert" aria-labelledby="errors-title" id="yaml-errors">'
            f'<h2 id="errors-title">The study was not created: {len(problems)} problem{"s" * (len(problems) != 1)}</h2>'
            f'<ul class="problems">{"".join(items)}</ul><h3>Your YAML, with each problem at its field</h3>'
            f'<ol class="yaml-listing">{"".join(listing)}</ol></div>'
        )
    return (
        (notice(message, problem=True) if message else "")
        + errors
        + f'<form method="post" action="{ROOT}/studies/new" class="card" id="create-study">{csrf_field(session)}'
        '<p id="yaml-help">Paste the study YAML, or choose a file '
        "(see <code>frontend_assets/studies/demo.yaml</code>). "
        "It is checked field by field; nothing is created while a problem remains.</p>"
        '<label for="yaml-file">Study file</label><input type="file" id="yaml-file" accept=".yaml,.yml,text/yaml" '
        'aria-describedby="yaml-help">'
        f'<label for="yaml">Study YAML</label><textarea id="yaml" name="yaml" rows="18" required '
        f'aria-describedby="yaml-help{" yaml-errors" if problems else ""}" spellcheck="false">{escape(text)}</textarea>'
        '<div class="actions"><button type="submit" class="primary">Check and create</button></div></form>'
    )


@router.get("/studies/new")
def new_study(session: PageSession) -> HTMLResponse:
    """The form that creates a study from its YAML."""
    return page("Create a study", _create_form(session), session, page_id="create")


@router.post("/studies/new")
async def create_study(request: Request, session: WriteSession, platform: PlatformDep) -> Response:
    """Create a study from YAML: its problems at their fields (422), or on to its progress page."""
    text = (await form(request)).get("yaml", "").replace("\r\n", "\n")
    try:
        check_text(text, "the study YAML")
        if not text.strip():
            raise TextError("the study YAML is empty")
    except TextError as exc:
        return page(
            "Create a study", _create_form(session, text, message=str(exc)), session, page_id="create", status=422
        )
    text = text if "\n" in text else text + "\n"  # a one-line string ending in .yaml would be read as a path
    try:
        definition = load_study(text)
        runtime = await run_in_threadpool(platform.install_study, text)
    except StudyDefinitionError as exc:
        body = _create_form(session, text, exc.problems)
        return page("Create a study", body, session, page_id="create", status=422)
    except PlatformError as exc:
        return page(
            "Create a study",
            _create_form(session, text, message=str(exc)),
            session,
            page_id="create",
            status=exc.status,
        )
    del runtime
    return RedirectResponse(f"{ROOT}/studies/{definition.slug}?created=1", status_code=303)


# -- recruitment and preview ------------------------------------------------------------------------
@router.post("/studies/{slug}/recruitment")
async def recruitment(slug: str, request: Request, session: WriteSession, platform: PlatformDep) -> RedirectResponse:
    """Pause (``paused=1``) or resume (``paused=0``) recruitment."""
    paused = (await form(request)).get("paused") == "1"

    def change() -> None:
        with platform.sessions() as s:
            crud.set_recruitment(session=s, study=study_row(s, slug), paused=paused)

    await run_in_threadpool(change)
    return RedirectResponse(f"{ROOT}/studies/{slug}", status_code=303)


@router.post("/studies/{slug}/preview")
async def preview(slug: str, request: Request, session: WriteSession, platform: PlatformDep) -> RedirectResponse:
    """Walk the study as a test participant (flagged, no seat) in this browser: on to its consent page."""
    given = (await form(request)).get("cell", "0")
    runtime = platform.study(slug)
    rows = square_size(len(runtime.definition.conditions))
    cell = int(given) if given.isdigit() and int(given) < rows else 0

    def make() -> str:
        with platform.sessions() as s:
            row = s.get(Study, runtime.id)
            assert row is not None
            order = condition_order(runtime.definition, cell)
            return crud.create_preview_participant(session=s, study=row, cell=cell, order=order).token

    token = await run_in_threadpool(make)
    response = RedirectResponse("/session", status_code=303)
    secure = request.url.scheme == "https"
    response.set_cookie(
        TOKEN_COOKIE, token, max_age=14 * 24 * 3600, path="/", httponly=True, samesite="lax", secure=secure
    )
    return response


# -- progress ---------------------------------------------------------------------------------------
@router.get("/studies/{slug}")
def study_page(
    slug: str, session: PageSession, platform: PlatformDep, console: ConsoleDep, created: int = 0
) -> HTMLResponse:
    """A study's progress, kept current by the page's script, with its data and preview actions."""
    with platform.sessions() as s:
        st = study_row(s, slug)
        definition = load_study(st.definition_yaml)
        paused = st.recruitment_paused
    rows = square_size(len(definition.conditions))
    options = "".join(
        f'<option value="{c}">row {c + 1}: {escape(" → ".join(condition_order(definition, c)))}</option>'
        for c in range(rows)
    )
    preview_form = (
        f'<form method="post" action="{ROOT}/studies/{slug}/preview" target="_blank" class="inline" id="preview-form">'
        f'{csrf_field(session)}<label for="preview-cell">Condition order</label>'
        f'<select id="preview-cell" name="cell">{options}</select>'
        '<button type="submit" class="primary">Preview as a test participant</button></form>'
    )
    toggle = post_button(
        session,
        f"{ROOT}/studies/{slug}/recruitment",
        "Resume recruitment" if paused else "Pause recruitment",
        {"paused": "0" if paused else "1"},
    )
    analysis = console.jobs.status(slug)
    body = (
        (notice(f"Study {slug!r} was created.") if created else "")
        + '<section class="card" aria-labelledby="data-title"><h2 id="data-title">Recruitment and data</h2>'
        f'<div class="actions"><span>Join link <code>/join/{escape(slug)}</code>: recruitment '
        f'<strong id="recruitment">{"paused" if paused else "open"}</strong></span>{toggle}</div>'
        f'<div class="actions">{preview_form}<span class="muted">A preview is flagged in the database: it takes no '
        "seat of the Latin square and the analysis leaves it out.</span></div>"
        f'<div class="actions">{link(f"{ROOT}/studies/{slug}/export", "Download the export zip", "button secondary")}'
        f"{post_button(session, f'{ROOT}/studies/{slug}/analysis', 'Run the analysis')}"
        f"{link(f'{ROOT}/studies/{slug}/analysis', 'Analysis: ' + analysis['state'])}</div></section>"
        f'<section aria-labelledby="progress-title" id="progress" data-slug="{escape(slug)}">'
        '<h2 id="progress-title">Progress</h2><p id="progress-status" role="status" aria-live="polite">Loading…</p>'
        '<div id="progress-counts"></div><div id="progress-cells"></div><div id="progress-people"></div></section>'
    )
    return page(f"{definition.title}", body, session, page_id="progress", heading=f"{definition.title} ({slug})")


@router.get("/api/studies/{slug}/progress")
def progress_data(slug: str, session: ApiSession, platform: PlatformDep, settings: SettingsDep) -> dict[str, Any]:
    """The progress page's data (it asks every few seconds)."""
    return progress(platform, slug, settings.console_stuck_after_s)


@router.get("/studies/{slug}/export")
def export(slug: str, session: PageSession, platform: PlatformDep) -> StreamingResponse:
    """The study's export zip, as the admin API gives it."""
    return admin.export_study(slug, platform)


# -- analysis ---------------------------------------------------------------------------------------
@router.post("/studies/{slug}/analysis")
def run_analysis(slug: str, session: WriteSession, platform: PlatformDep, console: ConsoleDep) -> RedirectResponse:
    """Start ``ioda analyze`` for the study in the background; on to its progress."""
    platform.study(slug)  # 404 for a study that is not there
    platform.writer.flush()  # what this instance has buffered belongs in it
    console.jobs.start(slug)
    return RedirectResponse(f"{ROOT}/studies/{slug}/analysis", status_code=303)


@router.get("/studies/{slug}/analysis")
def analysis_page(slug: str, session: PageSession, platform: PlatformDep, console: ConsoleDep) -> HTMLResponse:
    """The analysis run's progress; the report once it is written."""
    platform.study(slug)
    body = (
        f'<section class="card" id="analysis" data-slug="{escape(slug)}" aria-labelledby="analysis-title">'
        '<h2 id="analysis-title">ioda analyze</h2>'
        '<p id="analysis-status" role="status" aria-live="polite">Loading…</p>'
        '<progress id="analysis-bar" aria-labelledby="analysis-status"></progress>'
        '<p id="analysis-report" hidden></p>'
        '<pre id="analysis-output" tabindex="0" aria-label="What the analysis printed"></pre>'
        f"<p>{post_button(session, f'{ROOT}/studies/{slug}/analysis', 'Run it again')} "
        f"{link(f'{ROOT}/studies/{slug}', 'Back to the study')}</p></section>"
    )
    return page(f"Analysis of {slug}", body, session, page_id="analysis")


@router.get("/api/studies/{slug}/analysis")
def analysis_status(slug: str, session: ApiSession, console: ConsoleDep) -> dict[str, Any]:
    """The analysis run: state, seconds, what it printed, files written so far."""
    return console.jobs.status(slug)


@router.get("/studies/{slug}/analysis/report.html")
def analysis_report(slug: str, session: PageSession, console: ConsoleDep) -> FileResponse:
    """The analysis's self-contained report."""
    path = console.jobs.out(slug) / "report.html"
    if not path.is_file():
        raise PlatformError(f"no report of {slug!r} yet: run the analysis first", 404)
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})
