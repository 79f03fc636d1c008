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
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import create_engine, text
from websockets.sync.client import connect

from server.scene.raw_client import RawViserClient

LOAD_STUDY = Path(__file__).resolve().parents[1] / "frontend_assets" / "studies" / "load-test.yaml"


COMMAND_CHANGES_HZ = 5.0
"""How often a headless participant changes their command. The page sends a command only when a key,
the slider or a hold button changes it; a person steering does that a few times a second."""


@dataclass
class HeadlessParticipant:
    base: str
    token: str
    http: httpx.Client
    scene: RawViserClient | None = None

    @classmethod
    def join(cls, base: str, slug: str) -> HeadlessParticipant:
        # One connection pool per participant for the whole run, like a browser tab's.
        http = httpx.Client(base_url=base, follow_redirects=False, timeout=30)
        response = http.get(f"/join/{slug}")
        token = response.cookies.get("ioda_token") or http.cookies.get("ioda_token")
        if not token:
            http.close()
            raise RuntimeError(f"join gave no token (HTTP {response.status_code})")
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

    def run(self, stop: threading.Event) -> None:
        ws_base = self.base.replace("http://", "ws://")
        cookie = f"ioda_token={self.token}"
        self.scene = RawViserClient(f"{ws_base}/scene/ws", self.token, cookie, record=False)
        control = connect(f"{ws_base}/scene/control", additional_headers={"Cookie": cookie})
        threading.Thread(target=self.follow, args=(stop,), daemon=True).start()
        rng = np.random.default_rng(abs(hash(self.token)) % 2**32)
        try:
            while not stop.is_set():
                control.send(json.dumps({"value": float(np.clip(rng.normal(0, 0.7), -1, 1))}))
                stop.wait(1.0 / COMMAND_CHANGES_HZ)
        finally:
            control.close()
            self.scene.close()
            self.http.close()


def step_intervals(database_url: str, since: float) -> np.ndarray:
    """Seconds between consecutive logged steps of every teleop trial started after ``since``."""
    engine = create_engine(database_url)
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT s.trial_id, s.at FROM step s JOIN trial t ON t.id = s.trial_id "
                "WHERE t.kind = 'teleop' ORDER BY s.trial_id, s.t"
            )
        ).all()
    engine.dispose()
    gaps: list[float] = []
    last: dict[int, float] = {}
    for trial_id, at in rows:
        when = at if isinstance(at, dt.datetime) else dt.datetime.fromisoformat(str(at))  # SQLite returns text
        stamp = (when if when.tzinfo else when.replace(tzinfo=dt.UTC)).timestamp()
        if stamp < since:
            continue
        if trial_id in last:
            gaps.append(stamp - last[trial_id])
        last[trial_id] = stamp
    return np.array(gaps)


def _wait_in_teleop(database_url: str, participants: int, timeout: float = 120.0) -> None:
    engine = create_engine(database_url)
    query = text("SELECT count(DISTINCT participant_id) FROM trial WHERE kind = 'teleop' AND ended_at IS NULL")
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            with engine.connect() as conn:
                if conn.execute(query).scalar_one() >= participants:
                    return
            time.sleep(0.5)
        raise RuntimeError(f"not all {participants} participants reached teleop within {timeout:.0f} s")
    finally:
        engine.dispose()


def run_level(base: str, database_url: str, participants: int, seconds: float) -> dict[str, float]:
    people = [HeadlessParticipant.join(base, "load-test") for _ in range(participants)]
    stop = threading.Event()
    threads = [threading.Thread(target=p.run, args=(stop,), daemon=True) for p in people]
    for t in threads:
        t.start()
    # The familiarisation rollout plays first (at 4x speed), and its end writes what was seen: measure
    # only once every participant is steering, so the window holds N participants in teleop throughout.
    _wait_in_teleop(database_url, participants)
    time.sleep(1.0)
    since = time.time()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join(10)
    gaps = step_intervals(database_url, since) * 1000
    return {
        "participants": participants,
        "steps": len(gaps),
        "interval_ms_p50": float(np.median(gaps)) if len(gaps) else float("nan"),
        "interval_ms_p99": float(np.percentile(gaps, 99)) if len(gaps) else float("nan"),
        "steps_per_s": len(gaps) / seconds,
    }


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def bench_platform(levels: list[int], seconds: float, database_url: str | None = None) -> list[dict[str, float]]:
    """One fresh server process (and, by default, SQLite file) per level of concurrency."""
    results = []
    for n in levels:
        with tempfile.TemporaryDirectory() as tmp:
            url = database_url or f"sqlite:///{tmp}/bench.sqlite3"
            http_port, viser_port = _free_port(), _free_port()
            env = {
                **os.environ,
                "DATABASE_URL": url,
                "IODA_HTTP_PORT": str(http_port),
                "IODA_VISER_PORT": str(viser_port),
            }
            server = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "server.cli",
                    "serve",
                    "--dev",
                    "--study",
                    str(LOAD_STUDY),
                    "--log-level",
                    "warning",
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                cwd=Path(__file__).resolve().parents[1],
            )
            base = f"http://127.0.0.1:{http_port}"
            try:
                wait_healthy(base, alive=lambda proc=server: proc.poll() is None)
                results.append(run_level(base, url, n, seconds))
            finally:
                server.terminate()
                server.wait(30)
    return results


def wait_healthy(base: str, timeout: float = 90.0, alive: Callable[[], bool] = lambda: True) -> None:
    """Until ``GET /healthz`` answers 200; ``alive`` false means the server died while starting."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not alive():
            raise RuntimeError("the server exited while starting")
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"the server did not become healthy within {timeout:.0f} s")
