"""Every hole an attacker or an unlucky operator found, reproduced: each now gets a clear 4xx (or 503), never a 500.

Each test sends what the report sent (a 10,000-deep YAML, a lone surrogate, a NUL in a join link, a NaN click, a
binary control frame, a database outage, a chunked 2.5 MB body) and checks the answer and that nothing was
half-written. They run on SQLite and on PostgreSQL where the database matters.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import closing

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session
from websockets.sync.client import connect

from server.db import crud
from server.db.models import Answer, Participant, Prediction, Study
from server.db.writer import RecordWriter
from server.platform import Platform, PlatformError
from server.scene.raw_client import RawViserClient
from study.headless import skip_to
from tests.server.conftest import ADMIN_TOKEN, DEMO_STUDY, postgres_base_url
from tests.server.live_server import LiveServer, live_server

ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
SLUG = "steering-demo"


def _count(client: TestClient, model: type) -> int:
    with client.app.state.platform.sessions() as s:  # type: ignore[attr-defined]
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


def _to_final_questionnaire(client: TestClient) -> dict:  # type: ignore[type-arg]
    client.get(f"/join/{SLUG}")
    client.post("/api/session/consent")
    with client.app.state.platform.live(client.cookies["ioda_token"]) as live:  # type: ignore[attr-defined]
        skip_to(live.session, "final_questionnaire")
    return client.get("/api/session").json()  # type: ignore[no-any-return]


# -- study files -----------------------------------------------------------------------------------
def test_a_deeply_nested_study_yaml_is_a_422(client: TestClient) -> None:
    text = "slug: " + "[" * 10_000 + "]" * 10_000
    started = time.monotonic()
    response = client.post("/admin/studies", content=text, headers={**ADMIN, "Content-Type": "application/yaml"})
    assert response.status_code == 422 and "nested too deeply" in response.json()["detail"], response.text
    assert time.monotonic() - started < 10
    assert _count(client, Study) == 1  # only the demo


def test_a_deeply_nested_json_body_is_a_422(client: TestClient) -> None:
    body = '{"yaml": ' + "[" * 200_000 + "]" * 200_000 + "}"
    response = client.post("/admin/studies", content=body, headers={**ADMIN, "Content-Type": "application/json"})
    assert response.status_code == 422 and "nested too deeply" in response.json()["detail"], response.text


# -- text a person or a link can send ---------------------------------------------------------------
@pytest.mark.parametrize("bad", ["\ud800", "a\x00b", "bell\x07"], ids=["lone-surrogate", "nul", "control"])
def test_text_answers_the_database_cannot_store_are_a_422_naming_the_item(client: TestClient, bad: str) -> None:
    state = _to_final_questionnaire(client)
    assert state["phase"] == "final_questionnaire"
    before = _count(client, Answer)
    good = {"overall_natural": 4, "differences": "fine"}
    body = json.dumps({**good, "differences": bad})  # ASCII JSON: "\ud800" travels as its escape, as in the report
    response = client.post("/api/session/answers", content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == 422, response.text
    assert response.json()["item"] == "differences" and "U+" in response.json()["detail"]
    assert _count(client, Answer) == before
    ok = client.post("/api/session/answers", json={**good, "differences": "line one\nline two\ttabbed — ünïcode ✓"})
    assert ok.status_code == 200 and ok.json()["phase"] == "done"


@pytest.mark.parametrize("pid", ["a%00x", "%ED%A0%80", "tab%09ok", "x%01"])
def test_a_join_link_with_characters_no_database_stores_gets_a_page(client: TestClient, pid: str) -> None:
    response = client.get(f"/join/{SLUG}?PROLIFIC_PID={pid}", follow_redirects=False)
    if pid in ("tab%09ok", "%ED%A0%80"):  # a tab is text; bytes that are not UTF-8 arrive as U+FFFD, storable
        assert response.status_code == 303
        return
    assert response.status_code == 400 and "not valid" in response.text, response.text
    assert "text/html" in response.headers["content-type"]
    assert _count(client, Participant) == 0


def test_a_chunked_body_over_the_limit_is_a_413(client: TestClient) -> None:
    def chunks() -> Iterator[bytes]:
        for _ in range(25):
            yield b"x" * 100_000  # 2.5 MB, no Content-Length

    response = client.post("/api/session/answers", content=chunks(), headers={"Content-Type": "application/json"})
    assert response.status_code == 413, response.text
    small = client.post("/admin/studies", content=iter([b"slug: [x\n"]), headers={**ADMIN, "Content-Type": "text/yaml"})
    assert small.status_code == 422  # a small chunked body still reaches the route whole


# -- the OpenAPI schema -----------------------------------------------------------------------------
def test_the_schema_lists_what_the_routes_really_answer(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for path, ops in paths.items():
        for method, op in ops.items():
            codes = set(op["responses"])
            if path.startswith("/admin/"):
                assert "401" in codes, (method, path)
            if "{slug}" in path:
                assert "404" in codes, (method, path)
            if path.startswith("/api/session"):
                assert {"401", "409"} <= codes, (method, path)
    assert {"200", "201", "409", "413", "415", "422"} <= set(paths["/admin/studies"]["post"]["responses"])
    problems = spec["components"]["schemas"]["FieldProblems"]
    assert problems["properties"]["detail"]["type"] == "string"
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    # what the routes send matches: detail is a string for FastAPI's own 422s too
    bogus = client.get(f"/admin/studies/{SLUG}/participants", params={"status": "bogus"}, headers=ADMIN)
    assert bogus.status_code == 422 and isinstance(bogus.json()["detail"], str) and bogus.json()["problems"]
    assert client.get("/admin/studies").status_code == 401
    allowed = client.options("/admin/studies")
    assert allowed.status_code == 204 and set(allowed.headers["allow"].split(", ")) == {"GET", "POST", "OPTIONS"}


# -- the live scene ---------------------------------------------------------------------------------
@pytest.fixture
def live(tmp_path) -> Iterator[LiveServer]:  # type: ignore[no-untyped-def]
    with live_server(f"sqlite:///{tmp_path}/hard.sqlite3", [DEMO_STUDY.read_text()], ADMIN_TOKEN) as s:
        yield s


def test_a_nan_or_far_click_is_refused_and_the_scene_goes_on(live: LiveServer) -> None:
    row = live.platform.join(SLUG)
    with live.platform.live(row.token) as session:
        skip_to(session.session, "prediction")
    scene = RawViserClient(f"{live.ws_url}/scene/ws", row.token, f"ioda_token={row.token}")
    assert scene.wait_text("Prediction 1 of", 15)
    scene.click_ray((0.0, 0.0, 5.0), (float("nan"), 0.0, -1.0))  # a NaN ray
    scene.click_plane(7.5, 0.0)  # beyond ±4 m on the plane
    time.sleep(1.0)
    with live.platform.sessions() as s:
        assert s.scalar(select(func.count()).select_from(Prediction)) == 0
    scene.click_plane(0.3, 0.1)  # a good click still counts: the scene kept going
    assert scene.wait_text("Here is where the robot actually went", 10)
    with live.platform.sessions() as s:
        clicked = s.scalars(select(Prediction.clicked)).all()
    assert clicked == [pytest.approx([0.3, 0.1])]
    scene.close()


def test_a_binary_control_frame_is_answered_and_the_keys_are_released_however_the_socket_ends(
    live: LiveServer,
) -> None:
    row = live.platform.join(SLUG)
    ws = connect(f"{live.ws_url}/scene/control", additional_headers={"Cookie": f"ioda_token={row.token}"})
    ws.send('{"value": 1}')
    ws.send(b"\x00\x01binary")
    assert "as text" in ws.recv(timeout=5)  # answered, and the socket stays open
    ws.send('{"value": 0.5}')
    time.sleep(0.2)
    with live.platform.live(row.token) as entry:
        assert entry.command[0] == 0.5
    ws.close()
    time.sleep(0.3)
    with live.platform.live(row.token) as entry:
        assert entry.command[0] == 0.0


def test_websockets_from_another_origin_are_refused(live: LiveServer) -> None:
    from websockets.exceptions import InvalidStatus

    row = live.platform.join(SLUG)
    cookie = {"Cookie": f"ioda_token={row.token}"}
    for path in ("/scene/control", "/scene/ws"):
        with pytest.raises(InvalidStatus):
            connect(f"{live.ws_url}{path}", additional_headers={**cookie, "Origin": "https://evil.example"})
    ok = connect(f"{live.ws_url}/scene/control", additional_headers={**cookie, "Origin": live.url})
    ok.close()
    local = live.url.replace("127.0.0.1", "localhost")  # the same machine's other spelling, no public URL set
    connect(f"{live.ws_url}/scene/control", additional_headers={**cookie, "Origin": local}).close()


# -- a database outage ------------------------------------------------------------------------------
class Gate:
    """A TCP forwarder in front of PostgreSQL that the test can shut (an outage) and open again."""

    def __init__(self, host: str, port: int) -> None:
        self.target = (host, port)
        self.open = True
        self.loop = asyncio.new_event_loop()
        self.links: set[asyncio.StreamWriter] = set()
        with closing(socket.socket()) as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        ready = threading.Event()
        threading.Thread(target=self._run, args=(ready,), daemon=True).start()
        ready.wait(5)

    def _run(self, ready: threading.Event) -> None:
        async def pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            try:
                while data := await reader.read(65536):
                    writer.write(data)
                    await writer.drain()
            except (ConnectionError, OSError):
                pass
            finally:
                writer.close()

        async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            if not self.open:
                writer.close()
                return
            up_reader, up_writer = await asyncio.open_connection(*self.target)
            self.links |= {writer, up_writer}
            await asyncio.gather(pipe(reader, up_writer), pipe(up_reader, writer))

        async def main() -> None:
            await asyncio.start_server(handle, "127.0.0.1", self.port)
            ready.set()
            await asyncio.Event().wait()

        self.loop.run_until_complete(main())

    def shut(self) -> None:
        self.open = False

        def cut() -> None:
            for w in list(self.links):
                w.close()
            self.links.clear()

        self.loop.call_soon_threadsafe(cut)


@pytest.mark.postgres
def test_during_a_database_outage_new_arrivals_get_the_paused_page_and_readiness_says_not_ready(
    postgres_url: str,
) -> None:
    base = make_url(postgres_base_url())
    gate = Gate(base.host or "127.0.0.1", base.port or 5432)
    gated = make_url(postgres_url).set(host="127.0.0.1", port=gate.port).render_as_string(hide_password=False)
    with live_server(gated, [DEMO_STUDY.read_text()], ADMIN_TOKEN) as server:
        page = {"Accept": "text/html"}
        assert httpx.get(f"{server.url}/healthz").status_code == 200
        assert httpx.get(f"{server.url}/join/{SLUG}", headers=page).status_code == 303
        gate.shut()
        time.sleep(1.2)  # past the readiness check's one-second memory
        health = httpx.get(f"{server.url}/healthz", timeout=30)
        assert health.status_code == 503 and health.json()["status"] == "database unavailable"
        joined = httpx.get(f"{server.url}/join/{SLUG}", headers=page, timeout=30)
        assert joined.status_code == 503 and "paused for a moment" in joined.text and joined.headers["retry-after"]
        api = httpx.get(f"{server.url}/api/session", cookies={"ioda_token": "x"}, timeout=30)
        assert api.status_code == 503 and "unavailable" in api.json()["detail"]
        gate.open = True
        time.sleep(1.2)
        assert httpx.get(f"{server.url}/healthz", timeout=30).status_code == 200
        assert httpx.get(f"{server.url}/join/{SLUG}", headers=page, timeout=30).status_code == 303


# -- instances starting at once ---------------------------------------------------------------------


def test_two_instances_installing_one_study_at_the_same_moment_both_start(
    engine: Engine, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The other instance stores the study between this one's look-up and its insert (seen in CI on PostgreSQL)."""
    source = DEMO_STUDY.read_text()
    writer = RecordWriter(engine)
    first, second = Platform(engine, writer), Platform(engine, writer)
    look_up = crud.get_study_by_slug
    calls = 0

    def late_look_up(*, session: Session, slug: str) -> Study | None:
        nonlocal calls
        calls += 1
        if calls == 1:
            second.install_study(source)  # lands in between: the first still sees no study
            return None
        return look_up(session=session, slug=slug)

    try:
        monkeypatch.setattr(crud, "get_study_by_slug", late_look_up)
        runtime = first.install_study(source)
        monkeypatch.setattr(crud, "get_study_by_slug", look_up)
        assert runtime.id == second.install_study(source).id
        with pytest.raises(PlatformError) as info:
            first.install_study(source.replace("title:", "title: Another", 1))
        assert info.value.status == 409
    finally:
        writer.close()
