"""The experimenter's console over HTTP (no browser): sign-in, cookies and CSRF, studies, pause, preview, progress,
withdrawal. The browser suite (tests/e2e/test_console_browser.py) walks the same pages in Chromium."""

from __future__ import annotations

import re
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.console.auth import COOKIE, ConsoleSession
from server.db.models import Event, Participant, Seat, Trial
from server.settings import Settings
from tests.server.conftest import ADMIN_TOKEN, DEMO_STUDY

VALID = DEMO_STUDY.read_text().replace("slug: steering-demo", "slug: console-made")
INVALID = VALID.replace("time_limit_s: 30", "time_limit_s: -3")
PAGES = [
    "/console/",
    "/console/studies/new",
    "/console/studies/steering-demo",
    "/console/studies/steering-demo/export",
    "/console/studies/steering-demo/analysis",
    "/console/imports",
    "/console/imports/db",
    "/console/participants/1",
    "/console/participants/1/live",
    "/console/participants/1/withdraw",
    "/console/replay/db/1",
    "/console/scene/",
]
DATA = ["/console/api/studies/steering-demo/progress", "/console/api/studies/steering-demo/analysis"]
WRITES = [
    "/console/studies/new",
    "/console/studies/steering-demo/recruitment",
    "/console/studies/steering-demo/preview",
    "/console/studies/steering-demo/analysis",
    "/console/participants/1/withdraw",
    "/console/api/imports/x.zip",
    "/console/sign-out",
]


@pytest.fixture
def console(client: TestClient, app_settings: Settings) -> TestClient:
    """Signed in."""
    app_settings.console_signin_delay_s = 0.0
    response = client.post("/console/sign-in", data={"token": ADMIN_TOKEN, "next": "/console/"}, follow_redirects=False)
    assert response.status_code == 303
    return client


def csrf(client: TestClient, path: str = "/console/") -> str:
    found = re.search(r'data-csrf="([^"]+)"', client.get(path).text)
    assert found
    return found[1]


def test_sign_in_sets_a_strict_http_only_cookie_with_an_expiry(client: TestClient, app_settings: Settings) -> None:
    response = client.post("/console/sign-in", data={"token": ADMIN_TOKEN}, follow_redirects=False)
    assert response.status_code == 303 and response.headers["location"] == "/console/"
    header = response.headers["set-cookie"].lower()
    assert f"{COOKIE}=" in header and "httponly" in header and "samesite=strict" in header
    assert "max-age=28800" in header and "path=/console" in header and "secure" not in header
    assert client.get("/console/").status_code == 200


def test_the_cookie_is_secure_behind_tls(app_settings: Settings) -> None:
    from server.app import create_app

    app_settings.public_url = "https://study.example.org"
    with TestClient(create_app(app_settings, scene=False)) as c:
        response = c.post("/console/sign-in", data={"token": ADMIN_TOKEN}, follow_redirects=False)
    assert "secure" in response.headers["set-cookie"].lower()


def test_a_wrong_token_waits_and_says_so(client: TestClient, app_settings: Settings) -> None:
    app_settings.console_signin_delay_s = 0.3
    started = time.perf_counter()
    response = client.post("/console/sign-in", data={"token": "not-the-token"}, follow_redirects=False)
    assert time.perf_counter() - started >= 0.3
    assert response.status_code == 401 and "That is not the admin token" in response.text
    assert COOKIE not in response.headers.get("set-cookie", "")
    assert client.get("/console/", follow_redirects=False).status_code == 303


@pytest.mark.parametrize("path", PAGES)
def test_every_console_page_redirects_to_sign_in_without_the_cookie(client: TestClient, path: str) -> None:
    response = client.get(path, follow_redirects=False)
    assert response.status_code == 303
    assert response.headers["location"].startswith("/console/sign-in?needed=1&next=")


@pytest.mark.parametrize("path", DATA)
def test_console_data_needs_the_cookie(client: TestClient, path: str) -> None:
    assert client.get(path).status_code == 401


@pytest.mark.parametrize("path", WRITES)
def test_console_writes_need_the_cookie(client: TestClient, path: str) -> None:
    response = client.post(path, content=b"x", headers={"content-type": "application/octet-stream"})
    assert response.status_code == 401


def test_a_forged_or_expired_cookie_is_refused(client: TestClient, app_settings: Settings) -> None:
    _, good = ConsoleSession.new(app_settings)
    sid, expires, signature = good.split(".")
    forged = [
        f"{sid}.{int(expires) + 3600}.{signature}",  # a later expiry, the old signature
        f"{sid}.{expires}.{signature[:-2]}AA",
        "x.y.z",
    ]
    past = app_settings.model_copy(update={"console_session_hours": -1.0})
    expired = ConsoleSession.new(past)[1]
    other = app_settings.model_copy(
        update={"admin_token": app_settings.admin_token.__class__("another-token-0123456789ab")}
    )  # type: ignore[union-attr]
    for value in [*forged, expired, ConsoleSession.new(other)[1]]:
        client.cookies.set(COOKIE, value, path="/console")
        response = client.get("/console/", follow_redirects=False)
        assert response.status_code == 303 and "expired=1" in response.headers["location"], value
        client.cookies.clear()
    client.cookies.set(COOKIE, good, path="/console")
    assert client.get("/console/", follow_redirects=False).status_code == 200


def test_state_changes_need_the_csrf_token_and_our_origin(console: TestClient) -> None:
    token = csrf(console)
    assert console.post("/console/studies/steering-demo/recruitment", data={"paused": "1"}).status_code == 403
    wrong = console.post("/console/studies/steering-demo/recruitment", data={"paused": "1", "csrf": token + "x"})
    assert wrong.status_code == 403
    other = console.post(
        "/console/studies/steering-demo/recruitment",
        data={"paused": "1", "csrf": token},
        headers={"Origin": "https://evil.example"},
    )
    assert other.status_code == 403
    ok = console.post(
        "/console/studies/steering-demo/recruitment", data={"paused": "1", "csrf": token}, follow_redirects=False
    )
    assert ok.status_code == 303


def test_sign_out_ends_the_session_even_for_a_copy_of_the_cookie(console: TestClient) -> None:
    copy = console.cookies.get(COOKIE)
    response = console.post("/console/sign-out", data={"csrf": csrf(console)}, follow_redirects=False)
    assert response.status_code == 303 and response.headers["location"] == "/console/sign-in?out=1"
    console.cookies.set(COOKIE, copy, path="/console")  # type: ignore[arg-type]
    assert console.get("/console/", follow_redirects=False).status_code == 303
    assert console.get("/console/sign-in?out=1").text.count("You have signed out") == 1


def test_sign_in_never_sends_the_browser_to_another_site(client: TestClient) -> None:
    for given in ("https://evil.example/", "//evil.example/console/", "/console/\\evil"):
        response = client.post("/console/sign-in", data={"token": ADMIN_TOKEN, "next": given}, follow_redirects=False)
        assert response.headers["location"] == "/console/"


def test_an_invalid_yaml_shows_its_problems_at_their_lines_and_creates_nothing(console: TestClient) -> None:
    before = console.get("/admin/studies", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}).json()
    response = console.post("/console/studies/new", data={"yaml": INVALID, "csrf": csrf(console)})
    assert response.status_code == 422
    assert "teleop.time_limit_s" in response.text and "The study was not created" in response.text
    line = next(n for n, text in enumerate(INVALID.splitlines(), start=1) if "time_limit_s: -3" in text)
    assert f'<li id="yaml-line-{line}" class=bad>' in response.text
    after = console.get("/admin/studies", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}).json()
    assert after == before
    malformed = console.post("/console/studies/new", data={"yaml": "slug: [x\n", "csrf": csrf(console)})
    assert malformed.status_code == 422 and "malformed YAML" in malformed.text


def test_a_valid_yaml_creates_the_study(console: TestClient) -> None:
    response = console.post("/console/studies/new", data={"yaml": VALID, "csrf": csrf(console)}, follow_redirects=False)
    assert response.status_code == 303 and response.headers["location"] == "/console/studies/console-made?created=1"
    assert "console-made" in console.get("/console/").text


def test_a_paused_study_turns_new_visitors_away_politely(console: TestClient) -> None:
    console.post("/console/studies/steering-demo/recruitment", data={"paused": "1", "csrf": csrf(console)})
    visitor = TestClient(console.app)
    page = visitor.get("/join/steering-demo", follow_redirects=False, headers={"Accept": "text/html"})
    assert page.status_code == 503 and "not taking new participants right now" in page.text
    assert "ioda_arrival" not in page.headers.get("set-cookie", "")
    console.post("/console/studies/steering-demo/recruitment", data={"paused": "0", "csrf": csrf(console)})
    assert visitor.get("/join/steering-demo", follow_redirects=False).status_code == 303


def test_a_preview_takes_no_seat_and_is_counted_apart(console: TestClient) -> None:
    platform = console.app.state.platform  # type: ignore[attr-defined]
    response = console.post(
        "/console/studies/steering-demo/preview",
        data={"cell": "2", "csrf": csrf(console)},
        follow_redirects=False,
    )
    assert response.status_code == 303 and response.headers["location"] == "/session"
    assert console.post("/api/session/consent").status_code == 200  # the preview walks the study like anyone
    with platform.sessions() as s:
        p = s.scalars(select(Participant)).one()
        assert p.preview and p.seat_index == 2 and p.phase == "instructions"
        assert s.scalars(select(Seat)).all() == []
    data = console.get("/console/api/studies/steering-demo/progress").json()
    assert data["counts"]["previews"] == 1 and data["counts"]["active"] == 0
    assert all(c["taken"] == 0 for c in data["cells"])
    assert data["participants"][0]["preview"] and data["participants"][0]["cell"] is None


def test_progress_names_the_condition_block_and_marks_a_stuck_participant(
    console: TestClient, app_settings: Settings
) -> None:
    platform = console.app.state.platform  # type: ignore[attr-defined]
    row = platform.join("steering-demo")
    with platform.live(row.token) as live:
        live.session.accept()  # consent
    app_settings.console_stuck_after_s = 0.05
    time.sleep(0.1)
    person = console.get("/console/api/studies/steering-demo/progress").json()["participants"][0]
    assert person["phase"] == "instructions" and person["connected"] and person["stuck"]
    assert person["cell"] == 0 and person["order"] == list(row.condition_order)
    app_settings.console_stuck_after_s = 300
    person = console.get("/console/api/studies/steering-demo/progress").json()["participants"][0]
    assert not person["stuck"]


def test_withdrawing_a_completed_participant_says_what_happens_first(console: TestClient) -> None:
    platform = console.app.state.platform  # type: ignore[attr-defined]
    row = platform.join(
        "steering-demo",
    )
    with platform.sessions() as s:
        from server.db import crud

        crud.complete_participant(session=s, participant=row)
    page = console.get(f"/console/participants/{row.id}/withdraw")
    assert f"Withdraw participant {row.id}" in page.text and "their seat stays completed" in page.text
    with platform.sessions() as s:
        assert s.get(Participant, row.id) is not None  # asking deleted nothing
    done = console.post(
        f"/console/participants/{row.id}/withdraw", data={"csrf": csrf(console)}, follow_redirects=False
    )
    assert done.status_code == 303
    with platform.sessions() as s:
        assert s.get(Participant, row.id) is None
        assert s.scalars(select(Seat.status)).one() == "completed"
        assert s.scalars(select(Event.kind).where(Event.kind == "withdraw")).one() == "withdraw"


def test_a_withdrawn_preview_leaves_no_withdrawal_in_the_study(console: TestClient) -> None:
    platform = console.app.state.platform  # type: ignore[attr-defined]
    console.post("/console/studies/steering-demo/preview", data={"csrf": csrf(console)}, follow_redirects=False)
    with platform.sessions() as s:
        pid = s.scalars(select(Participant.id)).one()
    console.post(f"/console/participants/{pid}/withdraw", data={"csrf": csrf(console)})
    with platform.sessions() as s:
        assert s.scalars(select(Event).where(Event.kind == "withdraw")).all() == []


def test_the_participant_page_lists_trials_with_their_replay(console: TestClient) -> None:
    platform = console.app.state.platform  # type: ignore[attr-defined]
    row = platform.join("steering-demo")
    with platform.sessions() as s:
        s.add(Trial(participant_id=row.id, plan_index=3, kind="teleop", condition="ioda", block=0, layout={}))
        s.commit()
        trial_id = s.scalars(select(Trial.id)).one()
    page = console.get(f"/console/participants/{row.id}")
    assert f"/console/replay/db/{trial_id}" in page.text
    assert "console:" in console.get(f"/console/replay/db/{trial_id}").text  # the viewer's ticket
    assert console.get("/console/replay/nothing.zip/1").status_code == 404
