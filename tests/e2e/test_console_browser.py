"""The experimenter's console in headless Chromium, as an experimenter uses it on a study day.

Sign in (a wrong token first), create a study from YAML (an invalid one first), preview it, watch a headless
participant live, replay one of their teleop trials to the end (and again with steps cut out of the log), load
the export zip back into the console and replay from it, withdraw the participant, sign out. Every screen is
photographed into ``out/screenshots/``. Without the cookie every console URL sends the browser to sign in, and a
forged or expired cookie is refused.
"""

from __future__ import annotations

import re
import threading
import time
import zipfile
from pathlib import Path

import pytest
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from server.bench_platform import HeadlessParticipant
from server.console.auth import COOKIE, ConsoleSession
from server.db.models import Participant, Step, Trial
from tests.e2e.conftest import ROOT, Shots
from tests.server.conftest import ADMIN_TOKEN
from tests.server.live_server import LiveServer

pytestmark = [pytest.mark.timeout(600)]
STUDY = (
    (ROOT / "frontend_assets" / "studies" / "load-test.yaml")
    .read_text()
    .replace("slug: load-test", "slug: console-e2e")
    .replace("title: Load test", "title: Console test study")
    .replace("time_limit_s: 60", "time_limit_s: 6")
)
BROKEN = STUDY.replace("control_rate_hz: 20", "control_rate_hz: 20\nnot_a_field: 1").replace(
    "goal: [0.2, 0.8]", "goal: [3.0, 0.8]"
)
CONSOLE_URLS = [
    "/console/",
    "/console/studies/new",
    "/console/studies/console-e2e",
    "/console/studies/console-e2e/analysis",
    "/console/imports",
    "/console/participants/1",
    "/console/participants/1/live",
    "/console/replay/db/1",
    "/console/api/studies/console-e2e/progress",
]


def viewer(page):  # type: ignore[no-untyped-def]
    return page.frame_locator("iframe#viewer")


def in_viewer(page, text: str | re.Pattern[str], timeout_s: float = 30) -> None:  # type: ignore[no-untyped-def]
    viewer(page).get_by_text(text).first.wait_for(timeout=timeout_s * 1000)


def first_teleop(server: LiveServer, db: Session, pid: int, ended: bool = True) -> Trial:
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        server.platform.writer.flush()
        db.expire_all()
        trial = db.scalars(
            select(Trial).where(Trial.participant_id == pid, Trial.kind == "teleop").order_by(Trial.plan_index)
        ).first()
        if trial is not None and (trial.ended_at is not None or not ended):
            return trial
        time.sleep(0.3)
    raise AssertionError("the headless participant never finished a teleop trial")


def test_a_study_day_in_the_console(
    page_factory, server: LiveServer, db: Session, shots: Shots, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    page = page_factory()
    # -- sign in, a wrong token first ----------------------------------------------------------------
    page.goto(server.url + "/console/")
    assert "/console/sign-in?needed=1" in page.url
    shots(page, "console-sign-in")
    page.get_by_label("Admin token").fill("not-the-admin-token")
    started = time.monotonic()
    page.get_by_role("button", name="Sign in").click()
    page.get_by_text("That is not the admin token").wait_for()
    assert time.monotonic() - started >= 0.9  # the delay against guessing
    shots(page, "console-wrong-token")
    page.get_by_label("Admin token").fill(ADMIN_TOKEN)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_role("table", name="Studies").wait_for()
    shots(page, "console-studies")

    # -- create a study: an invalid YAML, then a valid one ------------------------------------------
    page.get_by_role("link", name="Create a study from YAML").click()
    page.get_by_label("Study YAML").fill(BROKEN)
    page.get_by_role("button", name="Check and create").click()
    page.get_by_text("The study was not created").wait_for()
    assert page.locator("#yaml-errors li.bad").count() >= 2  # each problem at its line
    assert "not_a_field" in page.locator("#yaml-errors").inner_text()
    shots(page, "console-create-invalid")
    assert server.platform.study_rows()[-1].slug != "console-e2e"  # nothing created
    page.get_by_label("Study YAML").fill(STUDY)
    page.get_by_role("button", name="Check and create").click()
    page.get_by_text("Study 'console-e2e' was created").wait_for()
    page.locator("#participants").wait_for()
    shots(page, "console-study-created")

    # -- preview: a test participant in a new tab, flagged and without a seat -------------------------
    with page.context.expect_page() as popup:
        page.get_by_role("button", name="Preview as a test participant").click()
    preview = popup.value
    preview.get_by_role("button", name="I agree").wait_for()
    shots(preview, "console-preview-consent")
    preview.close()
    db.expire_all()
    assert db.scalars(select(Participant.preview)).all() == [True]

    # -- a headless participant, watched live ---------------------------------------------------------
    person = HeadlessParticipant.join(server.url, "console-e2e")
    stop = threading.Event()
    threading.Thread(target=person.run, args=(stop,), daemon=True).start()
    pid = db.scalars(select(Participant.id).where(Participant.token == person.token)).one()
    first_teleop(server, db, pid, ended=False)
    page.reload()
    row = page.locator(f'#participants tr[data-participant="{pid}"]')
    row.wait_for()
    page.locator("#progress").scroll_into_view_if_needed()
    shots(page, "console-progress")
    row.get_by_role("link", name="Watch live").click()
    in_viewer(page, re.compile(r"Step \d+ · command"))
    time.sleep(1.0)  # a few frames of the trail
    shots(page, "console-live-view")
    trial = first_teleop(server, db, pid)
    stop.set()

    # -- replay one of their teleop trials to the end -------------------------------------------------
    page.goto(f"{server.url}/console/participants/{pid}")
    page.get_by_role("link", name=f"Replay trial {trial.id}").click()
    in_viewer(page, f"Trial {trial.id}")
    viewer(page).get_by_role("button", name="Play").click()
    in_viewer(page, "End of the trial.", timeout_s=40)
    shots(page, "console-replay-end")

    # -- a log with steps missing: the gap is shown, the scene is never blank -------------------------
    db.execute(delete(Step).where(Step.trial_id == trial.id, Step.t.between(30, 50)))
    db.commit()
    page.reload()
    in_viewer(page, "Missing from the log: steps 30–50")
    viewer(page).get_by_role("button", name="Play").click()
    in_viewer(page, "End of the trial.", timeout_s=40)
    shots(page, "console-replay-gap")

    # -- export, and replay from the export loaded back into the console ------------------------------
    page.goto(f"{server.url}/console/studies/console-e2e")
    with page.expect_download() as download:
        page.get_by_role("link", name="Download the export zip").click()
    saved = tmp_path / "console-e2e-export.zip"
    download.value.save_as(saved)
    names = zipfile.ZipFile(saved).namelist()
    assert "steps.parquet" in names and "manifest.json" in names
    page.get_by_role("link", name="Replay files").click()
    page.get_by_label("File").set_input_files(str(saved))
    page.get_by_role("button", name="Load").click()
    page.get_by_role("table", name="Trials").wait_for()
    shots(page, "console-export-loaded")
    page.get_by_role("link", name=f"Replay trial {trial.id}").click()
    in_viewer(page, "Missing from the log: steps 30–50")
    shots(page, "console-replay-from-export")

    # -- withdraw, with a confirmation that names them -------------------------------------------------
    page.goto(f"{server.url}/console/participants/{pid}")
    page.get_by_role("link", name="Withdraw…").click()
    page.get_by_text(f"Withdraw participant {pid}").first.wait_for()
    shots(page, "console-withdraw-confirm")
    page.get_by_role("button", name=f"Yes, withdraw participant {pid}").click()
    page.locator("#participants").wait_for()
    db.expire_all()
    assert db.get(Participant, pid) is None

    # -- sign out; then nothing of the console without the cookie --------------------------------------
    page.get_by_role("button", name="Sign out").click()
    page.get_by_text("You have signed out.").wait_for()
    shots(page, "console-signed-out")
    for path in CONSOLE_URLS:
        response = page.goto(server.url + path)
        assert response is not None
        if "/api/" in path:
            assert response.status == 401, path
        else:
            assert "/console/sign-in?" in page.url and page.get_by_label("Admin token").count() == 1, path


def test_a_forged_or_expired_cookie_is_refused(page_factory, server: LiveServer) -> None:  # type: ignore[no-untyped-def]
    page = page_factory()
    _, good = ConsoleSession.new(server.settings)
    sid, expires, signature = good.split(".")
    expired = ConsoleSession.new(server.settings.model_copy(update={"console_session_hours": -0.01}))[1]
    host = server.url.removeprefix("http://").split(":")[0]
    for value in (f"{sid}.{int(expires) + 999}.{signature}", expired):
        page.context.clear_cookies()
        page.context.add_cookies([{"name": COOKIE, "value": value, "domain": host, "path": "/console"}])
        page.goto(server.url + "/console/")
        assert "/console/sign-in?expired=1" in page.url
        page.get_by_text("Your sign-in has expired or is no longer valid").wait_for()
    page.context.clear_cookies()
    page.context.add_cookies([{"name": COOKIE, "value": good, "domain": host, "path": "/console"}])
    page.goto(server.url + "/console/")
    assert page.url.endswith("/console/")


@pytest.fixture
def page_factory(context):  # type: ignore[no-untyped-def]
    return context.new_page
