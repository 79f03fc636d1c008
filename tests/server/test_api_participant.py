"""The participant routes: join and resume, the session shell, the JSON API and its refusals.

Scene phases are advanced by driving the live session directly, as the scene server would; every
other step goes through HTTP, on SQLite and on PostgreSQL (the ``client`` fixture).
"""

from __future__ import annotations

import datetime as dt
import json
import re
import threading
import time
from html.parser import HTMLParser
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from policies.users import ScriptedUser, UserConfig
from server.db import crud
from server.db.models import Answer, Event, Participant
from server.deps import TOKEN_COOKIE
from server.pages import SCENE_PHASES, render_markdown, step_view
from study.headless import drive_teleop
from tests.server.conftest import ADMIN_TOKEN

SLUG = "steering-demo"
CONDITION_NAMES = re.compile(r"\b(naive|ioda|always-project)\b", re.IGNORECASE)
SCENE = SCENE_PHASES  # the phases the scene server drives (the practice try among them)


# -- helpers ---------------------------------------------------------------------------------------
class Controls(HTMLParser):
    """Collects form controls, labels, headings and the page language from an HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.controls: list[dict[str, str | None]] = []
        self.label_for: set[str] = set()
        self.h1 = 0
        self.lang: str | None = None
        self._in_label = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "html":
            self.lang = a.get("lang")
        elif tag == "h1":
            self.h1 += 1
        elif tag == "label":
            self._in_label += 1
            if a.get("for"):
                self.label_for.add(a["for"] or "")
        elif tag in ("input", "textarea", "select") and a.get("type") not in ("hidden", "submit", "button"):
            self.controls.append({**a, "_wrapped": "yes" if self._in_label else None})

    def handle_endtag(self, tag: str) -> None:
        if tag == "label":
            self._in_label -= 1

    def unlabelled(self) -> list[dict[str, str | None]]:
        return [c for c in self.controls if not c["_wrapped"] and c.get("id") not in self.label_for]


def parse(html: str) -> Controls:
    parser = Controls()
    parser.feed(html)
    return parser


def join(client: TestClient, query: str = "") -> None:
    """Open the join link: the browser holds the study's arrival cookie, and no participant exists yet."""
    response = client.get(f"/join/{SLUG}{query}", follow_redirects=False)
    assert response.status_code == 303, response.text
    assert response.headers["location"] == "/session"
    assert TOKEN_COOKIE not in response.cookies


def consent(client: TestClient, query: str = "") -> str:
    """Open the join link and consent: the participant's token (their seat is taken now)."""
    join(client, query)
    assert client.post("/api/session/consent").status_code == 200
    return client.cookies[TOKEN_COOKIE]


def drive_scene(client: TestClient, token: str) -> None:
    """Do what the scene server does, from the current step to the next non-scene step."""
    user = ScriptedUser(UserConfig(seed=0))
    with client.app.state.platform.live(token) as live:  # type: ignore[attr-defined]
        session = live.session
        while session.step.phase in SCENE:
            if session.step.phase == "familiarisation":
                session.finish_rollout()
            elif session.step.phase == "prediction":
                session.submit_prediction(list(session.prediction().trial.start))
            else:
                trial = session.start_teleop()
                user.reset()
                drive_teleop(trial, user, session.store.steps)
                session.finish_teleop(trial)


def answers_for(state: dict[str, Any]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in state["page"]["items"]:
        out[item["id"]] = {"likert": 4, "tlx_subscale": 35, "text": "It was fine."}[item["kind"]]
    return out


def advance_to(client: TestClient, phase: str) -> dict[str, Any]:
    """Walk the flow (questionnaires answered) until the participant is at ``phase``."""
    state = client.get("/api/session").json()
    while state["phase"] != phase:
        if state["phase"] == "consent":
            state = client.post("/api/session/consent").json()
        elif state["phase"] == "instructions":
            state = client.post("/api/session/continue").json()
        elif state["phase"] in SCENE:
            drive_scene(client, client.cookies[TOKEN_COOKIE])
            state = client.get("/api/session").json()
        elif state["phase"] in ("questionnaire", "final_questionnaire"):
            state = client.post("/api/session/answers", json=answers_for(state)).json()
        else:
            raise AssertionError(f"never reached {phase}")
    return state


def participant(client: TestClient, token: str) -> Participant:
    with client.app.state.platform.sessions() as s:  # type: ignore[attr-defined]
        row = crud.get_participant_by_token(session=s, token=token)
        assert row is not None
        return row


def count(client: TestClient, model: type) -> int:
    with client.app.state.platform.sessions() as s:  # type: ignore[attr-defined]
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


# -- joining ---------------------------------------------------------------------------------------
def test_join_sets_an_httponly_cookie_records_prolific_ids_and_resumes(client: TestClient) -> None:
    response = client.get(f"/join/{SLUG}?PROLIFIC_PID=pid-1&STUDY_ID=st-1&SESSION_ID=se-1", follow_redirects=False)
    assert response.status_code == 303 and response.headers["location"] == "/session"
    cookie = response.headers["set-cookie"].lower()
    assert "ioda_arrival=" in cookie and "httponly" in cookie and "samesite=lax" in cookie and "path=/" in cookie
    assert count(client, Participant) == 0  # a bare join link holds no seat
    consented = client.post("/api/session/consent")
    cookie = consented.headers["set-cookie"].lower()
    assert f"{TOKEN_COOKIE}=" in cookie and "httponly" in cookie and "samesite=lax" in cookie and "path=/" in cookie
    token = client.cookies[TOKEN_COOKIE]
    row = participant(client, token)
    assert (row.prolific_pid, row.prolific_study_id, row.prolific_session_id) == ("pid-1", "st-1", "se-1")
    assert row.seat_index == 0 and consented.json()["phase"] == "instructions"

    # The same browser again, with or without its Prolific id: the same participant, no new cookie.
    for query in ("", "?PROLIFIC_PID=pid-1&STUDY_ID=st-1&SESSION_ID=se-1"):
        again = client.get(f"/join/{SLUG}{query}", follow_redirects=False)
        assert again.status_code == 303 and "set-cookie" not in again.headers
    assert count(client, Participant) == 1
    assert client.get("/api/session").json()["token"] == token

    # The same Prolific id from another browser: a clear 409 page, and still one participant.
    client.cookies.clear()
    refused = client.get(f"/join/{SLUG}?PROLIFIC_PID=pid-1", follow_redirects=False)
    assert refused.status_code == 409 and "already" in refused.text and "text/html" in refused.headers["content-type"]
    assert count(client, Participant) == 1


def test_a_hundred_bare_join_links_leave_the_latin_square_as_it_was(client: TestClient) -> None:
    """Link previewers, crawlers and double clicks: cookie-less GETs create nothing and take no seat."""
    admin = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    before = client.get(f"/admin/studies/{SLUG}/cells", headers=admin).json()
    for _ in range(100):
        client.cookies.clear()
        assert client.get(f"/join/{SLUG}", follow_redirects=False).status_code == 303
        assert client.get("/session").status_code == 200  # the consent page, as a person would see it
    client.cookies.clear()
    assert client.get(f"/admin/studies/{SLUG}/cells", headers=admin).json() == before
    assert count(client, Participant) == 0
    consent(client)  # the first person who consents takes the first seat
    assert participant(client, client.cookies[TOKEN_COOKIE]).seat_index == 0


def test_join_pages_for_unknown_studies_and_bad_links(client: TestClient) -> None:
    missing = client.get("/join/no-such-study", follow_redirects=False)
    assert missing.status_code == 404 and "Study not found" in missing.text
    too_long = client.get(f"/join/{SLUG}?PROLIFIC_PID={'x' * 65}", follow_redirects=False)
    assert too_long.status_code == 400 and "<h1" in too_long.text
    # A stale cookie (unknown token) is a new arrival, not an error.
    stale = client.get(f"/join/{SLUG}", headers={"Cookie": f"{TOKEN_COOKIE}=not-a-token"}, follow_redirects=False)
    assert stale.status_code == 303 and "not-a-token" not in stale.headers["set-cookie"]


# -- the flow --------------------------------------------------------------------------------------
def test_whole_flow_reaches_the_completion_code_with_blind_labels_only(client: TestClient) -> None:
    join(client)
    seen: list[str] = []  # every JSON body and page, checked for condition names at the end
    phases: list[str] = []
    state = client.get("/api/session").json()
    while True:
        phases.append(state["phase"])
        assert state["progress"]["text"].startswith(f"Step {state['offset'] + 1} of {state['progress']['steps']}")
        page = client.get("/session")
        assert page.status_code == 200
        doc = parse(page.text)
        assert doc.lang == "en" and doc.h1 == 1 and not doc.unlabelled(), doc.unlabelled()
        assert state["progress"]["label"] in page.text
        with_html = client.get("/api/session", params={"html": True}).json()
        assert with_html["html"] in page.text
        seen += [json.dumps(state), page.text, json.dumps(with_html)]
        offset = state["offset"]
        if state["phase"] == "consent":
            assert "<strong>20 minutes</strong>" in state["page"]["html"]
            state = client.post("/api/session/consent", params={"offset": offset}).json()
        elif state["phase"] == "instructions":
            state = client.post("/api/session/continue", params={"offset": offset}).json()
        elif state["phase"] in SCENE:
            assert state["scene"] and 'iframe id="scene"' in page.text
            drive_scene(client, client.cookies[TOKEN_COOKIE])
            state = client.get("/api/session").json()
        elif state["phase"] in ("questionnaire", "final_questionnaire"):
            assert len(doc.controls) >= len(state["page"]["items"])  # every item has its labelled controls
            kinds = {item["kind"] for item in state["page"]["items"]}
            assert kinds <= {"likert", "tlx_subscale", "text"}
            if state["phase"] == "questionnaire":
                assert re.fullmatch(r"Robot [A-C] — questionnaire", state["progress"]["label"])
                tlx = next(i for i in state["page"]["items"] if i["kind"] == "tlx_subscale")
                assert (tlx["min"], tlx["max"], tlx["step"], len(tlx["anchors"])) == (0, 100, 5, 2)
            state = client.post("/api/session/answers", params={"offset": offset}, json=answers_for(state)).json()
        else:
            break
    assert state["phase"] == "done" and state["completion"] == {"code": "IODADEMO"}
    done = client.get("/session").text
    assert 'id="completion-code"' in done and "IODADEMO" in done and 'data-action="copy"' in done
    assert phases.count("questionnaire") == 3 and "final_questionnaire" in phases
    token = client.cookies[TOKEN_COOKIE]
    assert participant(client, token).status == "completed"
    assert count(client, Answer) == 3 * (2 + 6) + 2
    for text in seen:
        assert not CONDITION_NAMES.search(text.replace(token, "")), CONDITION_NAMES.search(text.replace(token, ""))
    # Done is done: nothing more to post.
    assert client.post("/api/session/continue").status_code == 409


def test_decline_ends_politely_and_takes_no_seat(client: TestClient) -> None:
    join(client)
    state = client.post("/api/session/decline", params={"html": True}).json()
    assert state["phase"] == "ended" and "chose not to take part" in state["html"]
    assert count(client, Participant) == 0  # nobody was created: a visitor who declines leaves an anonymous record
    with client.app.state.platform.sessions() as s:  # type: ignore[attr-defined]
        events = s.scalars(select(Event).where(Event.kind == "declined")).all()
        assert [(e.participant_id, e.detail["study"]) for e in events] == [(None, SLUG)]
    assert client.post("/api/session/consent").status_code == 401  # the link's cookie is gone with the decline
    consent(client)  # opening the link again is a fresh start
    assert client.get("/api/session").json()["phase"] == "instructions"


def test_a_participant_who_declines_frees_their_seat(client: TestClient) -> None:
    """A participant created at consent-less step (an experimenter's preview, the API) declining: seat reopened."""
    platform = client.app.state.platform  # type: ignore[attr-defined]
    row = platform.join(SLUG)
    client.cookies.set(TOKEN_COOKIE, row.token)
    state = client.post("/api/session/decline").json()
    assert state["phase"] == "ended" and participant(client, row.token).status == "abandoned"
    assert client.get("/api/session").json()["phase"] == "ended"
    assert "chose not to take part" in client.get("/session").text
    assert client.post("/api/session/consent").status_code == 410  # gone: the seat is offered again
    assert platform.join(SLUG).seat_index == row.seat_index


def test_an_idle_participant_swept_away_sees_that_the_session_ended(client: TestClient) -> None:
    token = consent(client)
    assert client.app.state.platform.sweep_abandoned(dt.timedelta(0)) == [participant(client, token).id]  # type: ignore[attr-defined]
    state = client.get("/api/session").json()
    assert state["phase"] == "ended" and state["page"]["heading"] == "This session has ended"
    assert client.post("/api/session/continue").status_code == 410


# -- refusals --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/api/session"),
        ("POST", "/api/session/consent"),
        ("POST", "/api/session/continue"),
        ("POST", "/api/session/decline"),
        ("POST", "/api/session/answers"),
    ],
)
def test_missing_or_invalid_token_is_401(client: TestClient, method: str, path: str) -> None:
    body = {} if path.endswith("answers") else None
    assert client.request(method, path, json=body).status_code == 401
    client.cookies.set(TOKEN_COOKIE, "forged-token")
    response = client.request(method, path, json=body)
    assert response.status_code == 401 and "detail" in response.json()
    page = client.get("/session")
    assert page.status_code == 401 and "study link" in page.text and parse(page.text).h1 == 1


def test_stale_posts_are_409(client: TestClient) -> None:
    join(client)
    assert client.post("/api/session/continue").status_code == 409  # at consent: no participant yet
    assert client.post("/api/session/answers", json={}).status_code == 409
    assert client.post("/api/session/consent", params={"offset": 5}).status_code == 409  # another tab's step
    assert client.post("/api/session/consent", params={"offset": 0}).status_code == 200
    stale = client.post("/api/session/consent", params={"offset": 0})
    assert stale.status_code == 409 and "another tab" in stale.json()["detail"]
    assert client.get("/api/session").json()["phase"] == "instructions"


def test_bad_answers_are_refused_naming_the_item_and_nothing_is_written(client: TestClient) -> None:
    consent(client)
    state = advance_to(client, "questionnaire")
    good = answers_for(state)
    before = count(client, Answer)
    for bad, item in [
        ({"predictable": 9}, "predictable"),
        ({"predictable": 2.5}, "predictable"),
        ({"predictable": "NaN"}, "predictable"),
        ({"tlx.mental": 33}, "tlx.mental"),
        ({"tlx.effort": float("inf")}, "tlx.effort"),
        ({"easy": None}, "easy"),
    ]:
        body = json.dumps({**good, **bad})  # allow_nan: Infinity is what a careless client might send
        response = client.post("/api/session/answers", content=body, headers={"content-type": "application/json"})
        assert response.status_code == 422, (bad, response.text)
        assert response.json()["item"] == item and item in response.json()["detail"]
    unknown = client.post("/api/session/answers", json={**good, "who": 1})
    assert unknown.status_code == 422 and "who" in unknown.json()["detail"]
    assert client.post("/api/session/answers", json=[1, 2]).status_code == 422
    assert client.post("/api/session/answers", json={**good, "easy": True}).status_code == 422
    malformed = client.post("/api/session/answers", content=b"{not json", headers={"content-type": "application/json"})
    assert malformed.status_code == 422
    huge = client.post("/api/session/answers", json={"predictable": "x" * 1_100_000})
    assert huge.status_code == 413
    assert count(client, Answer) == before
    assert client.get("/api/session").json()["offset"] == state["offset"]
    assert client.post("/api/session/answers", json=good).status_code == 200


# -- pages -----------------------------------------------------------------------------------------
def test_markdown_subset_escapes_everything() -> None:
    html = render_markdown("# Title\n\nHello <script>alert(1)</script> **bold** *it*\n\n- one\n- two\n\n1. first\n")
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert "<h2>Title</h2>" in html and "<strong>bold</strong>" in html and "<em>it</em>" in html
    assert "<ul><li>one</li><li>two</li></ul>" in html and "<ol><li>first</li></ol>" in html
    assert render_markdown('<img src=x onerror="alert(1)">') == "<p>&lt;img src=x onerror=&quot;alert(1)&quot;&gt;</p>"


def test_done_page_with_a_redirect_shows_a_link() -> None:
    state = {
        "phase": "done",
        "offset": 9,
        "page": {"heading": "Thank you!", "message": "Done."},
        "completion": {"redirect_url": "https://app.prolific.com/submissions/complete?cc=X&y=<1>"},
    }
    html = step_view(state)
    assert (
        'href="https://app.prolific.com/submissions/complete?cc=X&amp;y=&lt;1&gt;"' in html and "data-redirect" in html
    )


def test_static_assets_are_served(client: TestClient) -> None:
    css = client.get("/static/participant.css")
    assert css.status_code == 200 and "#0072B2" in css.text
    assert client.get("/static/participant.js").status_code == 200
    assert client.get("/static/nothing.js").status_code == 404


def test_long_poll_answers_when_the_scene_moves_the_session_on(client: TestClient) -> None:
    token = consent(client)
    state = advance_to(client, "familiarisation")
    at = state["offset"]
    platform = client.app.state.platform  # type: ignore[attr-defined]

    start = time.monotonic()
    assert client.get("/api/session", params={"after": at, "wait": 0.4}).json()["offset"] == at
    assert time.monotonic() - start >= 0.35, "a long poll on the current step waits for the time given"

    start = time.monotonic()
    assert client.get("/api/session", params={"after": at - 1, "wait": 10}).json()["offset"] == at
    assert time.monotonic() - start < 2, "a page behind the session is answered at once"

    def scene_moves_on() -> None:
        time.sleep(0.3)
        with platform.live(token) as live:
            live.session.finish_rollout()

    mover = threading.Thread(target=scene_moves_on)
    mover.start()
    start = time.monotonic()
    moved = client.get("/api/session", params={"after": at, "wait": 10}).json()
    mover.join()
    assert moved["offset"] == at + 1
    assert time.monotonic() - start < 2, "the answer follows the change, not the time-out"

    for bad in ({"after": at, "wait": 31}, {"after": at, "wait": -1}, {"after": "x", "wait": 1}):
        assert client.get("/api/session", params=bad).status_code == 422
