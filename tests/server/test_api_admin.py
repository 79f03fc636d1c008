"""The admin API through the app, on SQLite and PostgreSQL: the token on every route, studies, participants, export."""

from __future__ import annotations

import io
import json
import re
import zipfile

import pandas as pd
import pytest
from fastapi.routing import iter_route_contexts
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from server.db.models import Answer, Participant, Prediction, Seat, Step, Trial
from server.export import COLUMNS, TABLES
from server.platform import Platform, PlatformError
from study.definition import load_study
from study.design import latin_square
from study.headless import ScriptedParticipantConfig, run_participant
from study.session import ParticipantSession
from tests.server.conftest import DEMO_STUDY

SLUG = "steering-demo"
DEMO = DEMO_STUDY.read_text()
ROUTES = [
    ("POST", "/admin/studies"),
    ("GET", "/admin/studies"),
    ("GET", "/admin/studies/{slug}"),
    ("GET", "/admin/studies/{slug}/participants"),
    ("GET", "/admin/sessions"),
    ("GET", "/admin/status"),
    ("GET", "/admin/studies/{slug}/cells"),
    ("GET", "/admin/studies/{slug}/export"),
    ("DELETE", "/admin/participants/{participant_id}"),
]
BAD_HEADERS = [{}, {"Authorization": "Bearer wrong-token"}, {"Authorization": "Basic dGVzdDp0ZXN0"}]


def _url(path: str) -> str:
    return path.format(slug=SLUG, participant_id=1)


def _variant(slug: str, title: str = "Another study") -> str:
    """The demo study under another slug and title."""
    return DEMO.replace(f"slug: {SLUG}", f"slug: {slug}").replace("title: Steering a robot together", f"title: {title}")


def _run(platform: Platform, n: int) -> list[int]:
    """Run ``n`` scripted participants through the whole study; their ids."""
    ids = []
    for i in range(n):
        row = platform.join(SLUG)
        with platform.live(row.token) as live:
            run_participant(live.session, ScriptedParticipantConfig(seed=i))
        ids.append(row.id)
    platform.writer.flush()
    return ids


def _walk(session: ParticipantSession, steps: int) -> None:
    """Take ``steps`` steps of consent, instructions and rollouts."""
    for _ in range(steps):
        if session.step.phase == "familiarisation":
            session.finish_rollout()
        else:
            session.accept()


def _count(platform: Platform, model: type, participant_id: int) -> int:
    with platform.sessions() as s:
        if model is Step:
            query = select(func.count()).select_from(Step).join(Trial).where(Trial.participant_id == participant_id)
        else:
            query = select(func.count()).select_from(model).where(model.participant_id == participant_id)
        return int(s.scalar(query) or 0)


# -- the token --------------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "path"), ROUTES)
def test_every_route_needs_the_admin_token(client: TestClient, method: str, path: str) -> None:
    for headers in BAD_HEADERS:
        response = client.request(method, _url(path), headers=headers, content=DEMO)
        assert response.status_code == 401, (headers, response.text)
        assert "Authorization: Bearer" in response.json()["detail"]
        assert response.headers["www-authenticate"] == "Bearer"


def test_every_admin_route_of_the_app_is_listed_and_guarded(client: TestClient) -> None:
    """A route added under /admin without the dependency, or without a test above, fails here."""
    found = set()
    # FastAPI >= 0.16x keeps included routers lazily in app.routes; iter_route_contexts flattens them
    for route in iter_route_contexts(client.app.routes):
        if route.path and route.path.startswith("/admin"):
            for method in route.methods or ():
                found.add((method, route.path))
                assert client.request(method, _url(route.path)).status_code == 401, route.path
            assert route.endpoint is not None and route.endpoint.__doc__, f"{route.path} needs a docstring"
    assert found == set(ROUTES)


def test_admin_routes_are_documented(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    for method, path in ROUTES:
        operation = spec["paths"][path][method.lower()]
        assert operation["tags"] == ["admin"] and operation["description"], path
    assert "application/yaml" in spec["paths"]["/admin/studies"]["post"]["requestBody"]["content"]


# -- studies ----------------------------------------------------------------------------------
def test_create_list_and_get_studies(client: TestClient, admin_headers: dict[str, str]) -> None:
    yaml_headers = {**admin_headers, "Content-Type": "application/yaml"}
    response = client.post("/admin/studies", content=_variant("second-study"), headers=yaml_headers)
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["slug"] == "second-study" and body["title"] == "Another study" and body["created"] is True
    assert body["conditions"] == ["naive", "ioda", "always-project"]
    assert body["sha256"] == load_study(_variant("second-study")).sha256

    again = client.post("/admin/studies", content=_variant("second-study"), headers=yaml_headers)
    assert again.status_code == 200 and again.json()["created"] is False  # the same definition: a no-op

    as_json = client.post("/admin/studies", json={"yaml": _variant("third-study")}, headers=admin_headers)
    plain = {**admin_headers, "Content-Type": "text/plain; charset=utf-8"}
    as_text = client.post("/admin/studies", content=_variant("fourth-study"), headers=plain)
    assert as_json.status_code == 201 and as_text.status_code == 201

    listed = client.get("/admin/studies", headers=admin_headers).json()
    assert [s["slug"] for s in listed] == [SLUG, "second-study", "third-study", "fourth-study"]
    assert listed[0]["participants"] == {"active": 0, "completed": 0, "abandoned": 0, "withdrawn": 0}

    one = client.get("/admin/studies/second-study", headers=admin_headers).json()
    assert one["title"] == "Another study" and not one["archived"]
    assert load_study(one["yaml"]).sha256 == body["sha256"]  # the YAML reads back as the same definition
    client.app.state.platform.study("fourth-study")  # installed studies are served at once


BAD_STUDIES = [
    pytest.param("slug: [unclosed\n", "malformed YAML", id="malformed-yaml"),
    pytest.param("slug: a\nslug: b\n", "duplicate key", id="duplicate-key"),
    pytest.param(DEMO + "colour: red\n", "colour: unknown field", id="unknown-field"),
    pytest.param(DEMO.replace("  time_limit_s: 30", "  time_limt: 30"), "teleop.time_limt", id="unknown-nested"),
    pytest.param(DEMO.replace("rollouts: 20", "rollouts: -1"), "familiarisation.rollouts", id="bad-value"),
    pytest.param(DEMO.replace("robot_speed: 0.4", "robot_speed: 9"), "pace.robot_speed", id="pace-too-fast"),
    pytest.param(DEMO.replace("robot_speed: 0.4", "robot_speed: 0.01"), "pace.robot_speed", id="pace-too-slow"),
    pytest.param("- just\n- a list\n", "must be a mapping", id="not-a-mapping"),
    pytest.param("", "empty document", id="empty"),
]


@pytest.mark.parametrize(("text", "named"), BAD_STUDIES)
def test_bad_study_yaml_is_422_naming_the_problem(
    client: TestClient, admin_headers: dict[str, str], text: str, named: str
) -> None:
    response = client.post("/admin/studies", content=text, headers={**admin_headers, "Content-Type": "text/yaml"})
    assert response.status_code == 422, response.text
    assert named in response.json()["detail"]
    assert len(client.get("/admin/studies", headers=admin_headers).json()) == 1  # nothing was installed


def test_a_one_line_body_is_yaml_not_a_file_path(client: TestClient, admin_headers: dict[str, str]) -> None:
    """load_study reads a one-line string ending in .yaml as a path; a request body must never open a file."""
    response = client.post("/admin/studies", content=str(DEMO_STUDY), headers=admin_headers)
    assert response.status_code == 422 and "must be a mapping" in response.json()["detail"]


@pytest.mark.parametrize(
    ("content", "content_type", "status", "named"),
    [
        pytest.param(b"{not json", "application/json", 422, "malformed JSON", id="bad-json"),
        pytest.param(b'{"yml": "slug: x"}', "application/json", 422, '{"yaml":', id="json-without-yaml"),
        pytest.param(b'["slug: x"]', "application/json", 422, '{"yaml":', id="json-list"),
        pytest.param(b"slug: \xff\xfe\n", "application/yaml", 422, "UTF-8", id="not-utf8"),
        pytest.param(b"<study/>", "application/xml", 415, "application/yaml", id="wrong-type"),
    ],
)
def test_malformed_payloads_are_4xx(
    client: TestClient, admin_headers: dict[str, str], content: bytes, content_type: str, status: int, named: str
) -> None:
    response = client.post("/admin/studies", content=content, headers={**admin_headers, "Content-Type": content_type})
    assert response.status_code == status, response.text
    assert named in response.json()["detail"]


def test_another_definition_under_the_same_slug_is_409(client: TestClient, admin_headers: dict[str, str]) -> None:
    changed = DEMO.replace("title: Steering a robot together", "title: Changed title")
    response = client.post("/admin/studies", content=changed, headers=admin_headers)
    assert response.status_code == 409 and SLUG in response.json()["detail"]
    assert client.get(f"/admin/studies/{SLUG}", headers=admin_headers).json()["title"] == "Steering a robot together"


def test_an_oversized_body_is_413(client: TestClient, admin_headers: dict[str, str]) -> None:
    big = DEMO + "#" * 1_000_001
    assert client.post("/admin/studies", content=big, headers=admin_headers).status_code == 413

    def chunks():  # no Content-Length: the limit holds while the body streams in
        for _ in range(11):
            yield b"#" * 100_000

    response = client.post("/admin/studies", content=chunks(), headers=admin_headers)
    assert response.status_code == 413 and "larger than" in response.json()["detail"]


@pytest.mark.parametrize("path", [p for m, p in ROUTES if "{slug}" in p])
def test_an_unknown_slug_is_404_naming_it(client: TestClient, admin_headers: dict[str, str], path: str) -> None:
    response = client.get(path.format(slug="no-such-study"), headers=admin_headers)
    assert response.status_code == 404 and "'no-such-study'" in response.json()["detail"]


# -- participants, sessions, cells --------------------------------------------------------------
def test_participants_sessions_and_cells_after_joins(client: TestClient, admin_headers: dict[str, str]) -> None:
    platform: Platform = client.app.state.platform
    (done,) = _run(platform, 1)
    waiting = [platform.join(SLUG).id for _ in range(2)]
    with platform.live(platform.join(SLUG).token) as live:  # a fourth, in the middle of familiarisation
        _walk(live.session, 3)
        started = live.session.participant.id

    people = client.get(f"/admin/studies/{SLUG}/participants", headers=admin_headers).json()
    square = latin_square(["naive", "ioda", "always-project"])
    assert [p["id"] for p in people] == [done, *waiting, started]
    assert [p["seat_index"] for p in people] == [0, 1, 2, 3] and [p["cell"] for p in people] == [0, 1, 2, 3]
    assert [p["condition_order"] for p in people] == [list(square[i]) for i in range(4)]
    assert [p["status"] for p in people] == ["completed", "active", "active", "active"]
    assert people[0]["progress"] == 1.0 and people[0]["phase"] == "done" and people[0]["completed_at"]
    assert people[1]["progress"] == 0.0 and people[1]["phase"] == "consent" and people[1]["step"] == "Consent"
    assert 0.0 < people[3]["progress"] < 1.0 and people[3]["phase"] == "familiarisation"
    assert [p["live"] for p in people] == [True, False, False, True]
    active = client.get(f"/admin/studies/{SLUG}/participants?status=active", headers=admin_headers).json()
    assert [p["id"] for p in active] == [*waiting, started]
    assert client.get(f"/admin/studies/{SLUG}/participants?status=bogus", headers=admin_headers).status_code == 422

    sessions = client.get("/admin/sessions", headers=admin_headers).json()
    assert {s["participant_id"]: s["phase"] for s in sessions} == {done: "done", started: "familiarisation"}
    assert all(s["study"] == SLUG and s["client_id"] is None for s in sessions)

    cells = client.get(f"/admin/studies/{SLUG}/cells", headers=admin_headers).json()
    assert [c["cell"] for c in cells["cells"]] == list(range(6))  # 3 conditions: a 6-row Williams square
    assert [c["condition_order"] for c in cells["cells"]] == [list(row) for row in square]
    assert [c["taken"] + c["completed"] for c in cells["cells"]] == [1, 1, 1, 1, 0, 0]
    assert cells["cells"][0]["participants"]["completed"] == 1 and cells["cells"][1]["participants"]["active"] == 1
    assert cells["complete_squares"] == 0
    listed = client.get("/admin/studies", headers=admin_headers).json()[0]
    assert listed["participants"] == {"active": 3, "completed": 1, "abandoned": 0, "withdrawn": 0}


def test_withdraw_deletes_their_rows_and_reopens_the_seat(client: TestClient, admin_headers: dict[str, str]) -> None:
    platform: Platform = client.app.state.platform
    done, kept = _run(platform, 2)
    row = platform.join(SLUG)
    with platform.live(row.token) as live:  # an active participant who has watched two rollouts
        _walk(live.session, 4)
    platform.writer.flush()
    models = (Trial, Step, Prediction, Answer)
    assert all(_count(platform, m, done) > 0 for m in models)
    kept_before = [_count(platform, m, kept) for m in models]

    assert client.delete(f"/admin/participants/{done}", headers=admin_headers).status_code == 204
    assert [_count(platform, m, done) for m in models] == [0, 0, 0, 0]
    assert [_count(platform, m, kept) for m in models] == kept_before  # nobody else's data
    assert client.delete(f"/admin/participants/{done}", headers=admin_headers).status_code == 404

    assert client.delete(f"/admin/participants/{row.id}", headers=admin_headers).status_code == 204
    assert _count(platform, Trial, row.id) == 0 and _count(platform, Step, row.id) == 0
    assert row.id not in {e.session.participant.id for e in platform.live_sessions()}
    with pytest.raises(PlatformError, match="invalid"), platform.live(row.token):
        pass  # the token is dead
    with platform.sessions() as s:
        assert s.get(Participant, row.id) is None
        seat = s.scalars(select(Seat).where(Seat.seat_index == row.seat_index)).one()
        assert seat.status == "open" and seat.participant_id is None
    newcomer = platform.join(SLUG)
    assert newcomer.seat_index == row.seat_index  # the next arrival takes the reopened seat

    listed = client.get(f"/admin/studies/{SLUG}/participants", headers=admin_headers).json()
    assert [(p["id"], p["status"]) for p in listed] == [(kept, "completed"), (newcomer.id, "active")]
    assert client.delete("/admin/participants/999999", headers=admin_headers).status_code == 404
    assert client.delete("/admin/participants/not-a-number", headers=admin_headers).status_code == 422


# -- export -----------------------------------------------------------------------------------
def test_export_zip_holds_every_table_as_csv_and_parquet(client: TestClient, admin_headers: dict[str, str]) -> None:
    platform: Platform = client.app.state.platform
    ids = _run(platform, 2)
    platform.join(SLUG)  # one who has not started: a participant row without any trial

    response = client.get(f"/admin/studies/{SLUG}/export", headers=admin_headers)
    assert response.status_code == 200 and response.headers["content-type"] == "application/zip"
    assert re.search(rf'attachment; filename="?{SLUG}-export.zip', response.headers["content-disposition"])
    archive = zipfile.ZipFile(io.BytesIO(response.content))
    names = set(archive.namelist())
    assert names == {f"{t}.{ext}" for t in TABLES for ext in ("csv", "parquet")} | {"study.yaml", "manifest.json"}

    with platform.sessions() as s:
        expected = {
            "participants": 3,
            "trials": s.scalar(select(func.count()).select_from(Trial)),
            "steps": s.scalar(select(func.count()).select_from(Step)),
            "predictions": s.scalar(select(func.count()).select_from(Prediction)),
            "answers": s.scalar(select(func.count()).select_from(Answer)),
        }
    assert all(expected[t] > 0 for t in expected)
    manifest = json.loads(archive.read("manifest.json"))
    for table in TABLES:
        csv = pd.read_csv(archive.open(f"{table}.csv"))
        parquet = pd.read_parquet(io.BytesIO(archive.read(f"{table}.parquet")))
        assert list(csv.columns) == list(parquet.columns) == list(COLUMNS[table]), table
        assert len(csv) == len(parquet) == manifest["row_counts"][table] == expected.get(table, len(csv)), table
    steps = pd.read_parquet(io.BytesIO(archive.read("steps.parquet")))
    assert set(steps["participant_id"]) == set(ids)
    assert set(steps["trial_kind"]) == {"familiarisation", "practice", "teleop"}
    teleop = steps[steps["trial_kind"] == "teleop"]
    assert set(teleop["condition"]) == {"naive", "ioda", "always-project"} and teleop["block"].notna().all()
    assert manifest["study"]["sha256"] == load_study(archive.read("study.yaml").decode()).sha256
    assert manifest["study"]["slug"] == SLUG and manifest["software"]["pandas"] == pd.__version__


def test_status_reports_the_writer_backlog(client: TestClient, admin_headers: dict[str, str]) -> None:
    platform: Platform = client.app.state.platform
    _run(platform, 1)
    platform.writer.flush()
    status = client.get("/admin/status", headers=admin_headers).json()
    stats = platform.writer.stats()
    assert status["ready"] is True and status["live_sessions"] == 1 and status["connected"] == 0
    assert status["writer"]["written"] == stats.written == stats.submitted > 0
    assert status["writer"]["pending"] == status["writer"]["rejected"] == 0 and status["writer"]["healthy"]
