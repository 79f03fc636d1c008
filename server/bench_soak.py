"""``ioda bench-platform --soak-minutes T``: a study day in miniature, for memory and pace over time.

N participants are in the study at once for T minutes: each joins, consents, watches, steers the load-test
study's trials to the end and leaves, and a new one takes the free place at once. Every 10 s the server's RSS
(``/proc/<pid>/status``), its live sessions and the step writer's backlog are read; the 20 Hz step intervals
come from the database, bucketed by minute. What a study day would do to a process, in an hour.
"""

from __future__ import annotations

import secrets
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.bench_platform import HeadlessParticipant, load_study, timed_intervals
from server.stack import ioda_serve

SAMPLE_EVERY_S = 10.0


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def soak(participants: int, minutes: float, database_url: str | None = None, study: str = "demo") -> dict[str, Any]:
    """Run the soak; the figures of every minute, RSS at its start, middle and end, and the growth after minute 1."""
    load, slug = load_study(study)
    with tempfile.TemporaryDirectory() as tmp:
        url = database_url or f"sqlite:///{tmp}/soak.sqlite3"
        token = secrets.token_urlsafe(24)
        with ioda_serve(url, [load], Path(tmp), "soak", token, log_level="warning") as server:
            server.wait_ready()
            stop = threading.Event()
            tokens: list[str] = []
            finished = [0]
            lock = threading.Lock()

            def seat() -> None:  # one place in the study, taken by one participant after another
                while not stop.is_set():
                    person = HeadlessParticipant.join(server.url, slug)
                    with lock:
                        tokens.append(person.token)
                    person.run(stop)
                    if person.finished:
                        with lock:
                            finished[0] += 1

            samples: list[dict[str, float]] = []
            started = time.time()
            threads = [threading.Thread(target=seat, daemon=True) for _ in range(participants)]
            for thread in threads:
                thread.start()
                time.sleep(0.05)  # arrivals spread over a few seconds, as a recruitment wave
            while time.time() - started < minutes * 60:
                status = server.admin("status")
                samples.append(
                    {
                        "t_s": time.time() - started,
                        "rss_mib": _rss_mib(server.proc.pid),
                        "live_sessions": float(status.get("live_sessions", 0)),
                        "pending": float(status["writer"]["pending"]),
                    }
                )
                stop.wait(SAMPLE_EVERY_S)
            stop.set()
            for thread in threads:
                thread.join(20)
            end_status = server.admin("status")
            time.sleep(1.0)
        with lock:
            all_tokens = list(tokens)
        gaps = timed_intervals(url, started, all_tokens)
    return _summary(participants, minutes, started, samples, gaps, finished[0], end_status)


def _summary(
    participants: int,
    minutes: float,
    started: float,
    samples: list[dict[str, float]],
    gaps: np.ndarray,
    finished: int,
    end_status: dict[str, Any],
) -> dict[str, Any]:
    per_minute = []
    for m in range(int(np.ceil(minutes))):
        in_minute = gaps[(gaps[:, 0] >= started + 60 * m) & (gaps[:, 0] < started + 60 * (m + 1))][:, 1] * 1000
        pending = [s["pending"] for s in samples if 60 * m <= s["t_s"] < 60 * (m + 1)]
        per_minute.append(
            {
                "minute": m + 1,
                "steps": len(in_minute),
                "interval_ms_p99": float(np.percentile(in_minute, 99)) if len(in_minute) else float("nan"),
                "interval_ms_max": float(in_minute.max()) if len(in_minute) else float("nan"),
                "writer_pending_max": max(pending, default=float("nan")),
            }
        )
    after_first = [s for s in samples if s["t_s"] >= 60] or samples
    rss = [s["rss_mib"] for s in after_first]
    middle = min(after_first, key=lambda s: abs(s["t_s"] - 30 * minutes))["rss_mib"]
    return {
        "participants": participants,
        "minutes": minutes,
        "participants_finished": finished,
        "rss_mib_start": rss[0],
        "rss_mib_middle": middle,
        "rss_mib_end": rss[-1],
        "rss_growth_pct_after_minute_1": 100 * (rss[-1] - rss[0]) / rss[0],
        "rss_mib_max": max(s["rss_mib"] for s in samples),
        "live_sessions_at_end": end_status.get("live_sessions"),
        "per_minute": per_minute,
        "worst_p99_after_minute_1_ms": max((m["interval_ms_p99"] for m in per_minute[1:]), default=float("nan")),
    }
