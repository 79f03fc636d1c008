"""``ioda bench-platform``: concurrent participants in teleop through the real server and database.

The platform runs as its own process (``ioda serve``, SQLite by default). Each headless participant
joins over HTTP, opens the scene websocket through the app's proxy (speaking viser's protocol) and
sends its x command over the control socket at 20 Hz, as the keyboard path does. The control loop's
rate is read back from the database: the wall-clock gaps between consecutive logged steps of each
teleop trial, which are only right if the loop, the writer and the database all kept up.
"""

from __future__ import annotations

import datetime as dt
import json
import secrets
import tempfile
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import TextClause, bindparam, create_engine, text
from websockets.sync.client import connect

from server.scene.raw_client import RawViserClient
from server.stack import ioda_serve, nginx_path, nginx_proxy
from study.definition import load_study as load_definition

LOAD_STUDY = Path(__file__).resolve().parents[1] / "frontend_assets" / "studies" / "load-test.yaml"
LOAD_STUDIES = {"demo": LOAD_STUDY, "watering": LOAD_STUDY.parent / "load-test-watering.yaml"}
"""``--study``: the task whose scene the benchmark's participants are served (the 2-D robot, or the arm)."""


def load_study(study: str) -> tuple[Path, str]:
    """The load study ``study`` names (:data:`LOAD_STUDIES`) and its slug."""
    path = LOAD_STUDIES[study]
    return path, load_definition(path.read_text()).slug


COMMAND_CHANGES_HZ = 5.0
"""How often a headless participant changes their command. The page sends a command only when a key,
the slider or a hold button changes it; a person steering does that a few times a second."""


@dataclass
class HeadlessParticipant:
    base: str
    token: str
    http: httpx.Client
    scene: RawViserClient | None = None
    finished: bool = False
    """Set once the session reached its end (the soak then sends the next participant)."""

    @classmethod
    def join(cls, base: str, slug: str) -> HeadlessParticipant:
        # One connection pool per participant for the whole run, like a browser tab's.
        http = httpx.Client(base_url=base, follow_redirects=False, timeout=30)
        http.get(f"/join/{slug}")  # remembers the study; the seat comes with consent
        response = http.post("/api/session/consent")
        token = response.cookies.get("ioda_token") or http.cookies.get("ioda_token")
        if not token:
            http.close()
            raise RuntimeError(f"consent gave no token (HTTP {response.status_code}: {response.text[:200]})")
        http.headers["X-Participant-Token"] = token
        participant = cls(base, token, http)
        participant.pass_pages()
        return participant

    def pass_pages(self) -> str:
        """Click through consent and instruction pages, as a participant does; the phase reached."""
        while True:
            phase = self.http.get("/api/session").json()["phase"]
            if phase not in ("consent", "instructions"):
                return str(phase)
            route = "consent" if phase == "consent" else "continue"
            self.http.post(f"/api/session/{route}").raise_for_status()

    def follow(self, stop: threading.Event) -> None:
        """What the page does in the scene phases: long-poll the session, pass the pages it lands on."""
        offset = -1
        while not stop.is_set():
            try:
                state = self.http.get("/api/session", params={"after": offset, "wait": 25}).json()
            except httpx.HTTPError:
                return  # closed at the end of the run
            offset = state["offset"]
            if state["phase"] in ("consent", "instructions"):
                self.pass_pages()
            elif state["phase"] in ("done", "ended"):
                self.finished = True
                return

    def run(self, stop: threading.Event) -> None:
        ws_base = self.base.replace("http://", "ws://")
        cookie = f"ioda_token={self.token}"
        self.scene = RawViserClient(f"{ws_base}/scene/ws", self.token, cookie, record=False)
        control = connect(f"{ws_base}/scene/control", additional_headers={"Cookie": cookie})
        threading.Thread(target=self.follow, args=(stop,), daemon=True).start()
        rng = np.random.default_rng(abs(hash(self.token)) % 2**32)
        try:
            while not stop.is_set() and not self.finished:
                control.send(json.dumps({"value": float(np.clip(rng.normal(0, 0.7), -1, 1))}))
                stop.wait(1.0 / COMMAND_CHANGES_HZ)
        finally:
            control.close()
            self.scene.close()
            self.http.close()


def watch(base: str, admin_token: str, participant_ids: list[int]) -> list[RawViserClient]:
    """Console viewers, one per participant: signed in to the console, each watching one participant live."""
    http = httpx.Client(base_url=base, follow_redirects=False, timeout=30)
    http.post("/console/sign-in", data={"token": admin_token})
    cookie = http.cookies.get("ioda_console")
    if not cookie:
        raise PlatformBenchError("the console refused the benchmark's admin token")
    ws_base = base.replace("http://", "ws://")
    viewers = []
    for pid in participant_ids:
        ticket = http.get("/console/api/tickets", params={"participant": pid}).json()["ticket"]
        viewers.append(
            RawViserClient(f"{ws_base}/console/scene/ws", ticket, f"ioda_console={cookie}", record=False)
        )
    http.close()
    return viewers


def _participant_ids(database_url: str, tokens: list[str]) -> list[int]:
    engine = create_engine(database_url)
    with engine.connect() as conn:
        rows = conn.execute(_query("SELECT token, id FROM participant WHERE token IN :tokens"), {"tokens": tokens})
        found = {token: pid for token, pid in rows}
    engine.dispose()
    return [int(found[t]) for t in tokens]


def _window(database_url: str, tokens: list[str], seconds: float) -> dict[str, float]:
    since = time.time()
    time.sleep(seconds)
    gaps = step_intervals(database_url, since, tokens) * 1000
    return {
        "participants": len(tokens),
        "steps": len(gaps),
        "interval_ms_p50": float(np.median(gaps)) if len(gaps) else float("nan"),
        "interval_ms_p99": float(np.percentile(gaps, 99)) if len(gaps) else float("nan"),
        "interval_ms_max": float(gaps.max()) if len(gaps) else float("nan"),
        "steps_per_s": len(gaps) / seconds,
    }


_THEIRS = "JOIN participant p ON p.id = t.participant_id WHERE p.token IN :tokens AND t.kind = 'teleop'"
"""The teleop trials of this run's participants: a reused database (``--db``) holds earlier runs too."""


def _query(sql: str) -> TextClause:
    return text(sql).bindparams(bindparam("tokens", expanding=True))


def step_intervals(database_url: str, since: float, tokens: list[str]) -> np.ndarray:
    """Seconds between consecutive logged steps of the participants' teleop trials, after ``since``."""
    return timed_intervals(database_url, since, tokens)[:, 1]


def timed_intervals(database_url: str, since: float, tokens: list[str]) -> np.ndarray:
    """(when, seconds since the trial's previous step) of every teleop step after ``since``: shape (n, 2)."""
    engine = create_engine(database_url)
    with engine.connect() as conn:
        rows = conn.execute(
            _query(f"SELECT s.trial_id, s.at FROM step s JOIN trial t ON t.id = s.trial_id {_THEIRS} ORDER BY 1, s.t"),
            {"tokens": tokens},
        ).all()
    engine.dispose()
    gaps: list[tuple[float, float]] = []
    last: dict[int, float] = {}
    for trial_id, at in rows:
        when = at if isinstance(at, dt.datetime) else dt.datetime.fromisoformat(str(at))  # SQLite returns text
        stamp = (when if when.tzinfo else when.replace(tzinfo=dt.UTC)).timestamp()
        if stamp < since:
            continue
        if trial_id in last:
            gaps.append((stamp, stamp - last[trial_id]))
        last[trial_id] = stamp
    return np.array(gaps).reshape(-1, 2)


def _wait_in_teleop(database_url: str, tokens: list[str], timeout: float = 120.0) -> None:
    engine = create_engine(database_url)
    query = _query(f"SELECT count(DISTINCT t.participant_id) FROM trial t {_THEIRS} AND t.ended_at IS NULL")
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            with engine.connect() as conn:
                if conn.execute(query, {"tokens": tokens}).scalar_one() >= len(tokens):
                    return
            time.sleep(0.5)
        raise PlatformBenchError(
            f"at {len(tokens)} participants, not all reached teleop within {timeout:.0f} s: the server could not "
            "start that many scenes; measure fewer (--participants)"
        )
    finally:
        engine.dispose()


def run_level(
    base: str,
    database_url: str,
    participants: int,
    seconds: float,
    watchers: int = 0,
    admin_token: str = "",
    slug: str = "load-test",
) -> list[dict[str, float]]:
    """One level: a window of ``seconds`` with no one watching, and with ``watchers`` > 0 a second one, in the same
    process with the same participants, while that many console viewers each watch one of them live."""
    people = [HeadlessParticipant.join(base, slug) for _ in range(participants)]
    tokens = [p.token for p in people]
    stop = threading.Event()
    threads = [threading.Thread(target=p.run, args=(stop,), daemon=True) for p in people]
    for t in threads:
        t.start()
    try:
        # The familiarisation rollout plays first (at 4x speed), and its end writes what was seen: measure
        # only once every participant is steering, so the window holds N participants in teleop throughout.
        _wait_in_teleop(database_url, tokens)
        time.sleep(1.0)
        results = [{**_window(database_url, tokens, seconds), "watchers": 0}]
        if watchers:
            viewers = watch(base, admin_token, _participant_ids(database_url, tokens)[:watchers])
            time.sleep(1.0)  # their scenes are built: the window measures watching, not connecting
            results.append({**_window(database_url, tokens, seconds), "watchers": len(viewers)})
            for viewer in viewers:
                viewer.close()
    finally:  # the participants stop before the server does, also when the level could not be measured
        stop.set()
        for t in threads:
            t.join(10)
    return results


def bench_platform(
    levels: list[int],
    seconds: float,
    database_url: str | None = None,
    instances: int = 1,
    watchers: int = 0,
    study: str = "demo",
) -> list[dict[str, float]]:
    """Fresh server processes (and, by default, a fresh SQLite file) per level of concurrency; ``study`` names the
    load study of :data:`LOAD_STUDIES`.

    With ``instances`` > 1 the platform runs as the compose stack does: that many ``ioda serve`` processes
    on one database, behind nginx, sticky on the participant's token.
    """
    nginx = nginx_path()
    if instances > 1 and nginx is None:
        raise PlatformBenchError("several instances run behind nginx, which is not installed (apt-get install nginx)")
    load, slug = load_study(study)
    results = []
    for n in levels:
        with tempfile.TemporaryDirectory() as tmp, ExitStack() as running:
            url = database_url or f"sqlite:///{tmp}/bench.sqlite3"
            token = secrets.token_urlsafe(24)
            servers = [
                running.enter_context(ioda_serve(url, [load], Path(tmp), f"app{i}", token, log_level="warning"))
                for i in range(instances)
            ]
            for server in servers:
                server.wait_ready()
            base = servers[0].url
            if instances > 1:
                assert nginx is not None
                base = running.enter_context(nginx_proxy([s.url.removeprefix("http://") for s in servers], nginx))
            measured = run_level(base, url, n, seconds, watchers, token, slug)
            results += [{**r, "instances": instances, "study": study} for r in measured]
    return results


class PlatformBenchError(RuntimeError):
    """The benchmark cannot run as asked."""
