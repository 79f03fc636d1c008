"""``ioda analyze`` for a study, run from the console in the background, one run per study at a time.

It runs as its own process at a lower priority (``nice``): the analysis is CPU-heavy (mixed models, figures), and
in this process it would take the GIL from the participants' 20 Hz loop. The database URL goes through the
environment, never the command line (where ``ps`` would show its password).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.settings import Settings

NICENESS = 10


@dataclass
class Job:
    process: subprocess.Popen[bytes]
    out: Path
    log: Path
    started: float
    ended: float | None = None


class AnalysisJobs:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.folder = Path(settings.console_dir) / "analyses"
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def out(self, slug: str) -> Path:
        return self.folder / slug

    def start(self, slug: str) -> bool:
        """Start the analysis of ``slug`` unless one is running; whether one was started."""
        with self._lock:
            job = self._jobs.get(slug)
            if job is not None and job.process.poll() is None:
                return False
            self.folder.mkdir(parents=True, exist_ok=True)
            out, log = self.out(slug), self.folder / f"{slug}.log"
            env = {**os.environ, "DATABASE_URL": self.settings.database_url}
            command = [sys.executable, "-m", "server.cli", "analyze", "--study", slug, "--out", str(out)]
            with log.open("wb") as sink:
                process = subprocess.Popen(
                    command, stdout=sink, stderr=subprocess.STDOUT, env=env, preexec_fn=lambda: os.nice(NICENESS)
                )
            self._jobs[slug] = Job(process, out, log, time.time())
            return True

    def status(self, slug: str) -> dict[str, Any]:
        """``state`` (none, running, done, failed), seconds, what it printed, and files written so far."""
        with self._lock:
            job = self._jobs.get(slug)
        report = (self.out(slug) / "report.html").is_file()
        if job is None:
            return {
                "state": "done" if report else "none",
                "seconds": None,
                "output": "",
                "written": 0,
                "report": report,
            }
        code = job.process.poll()
        if code is not None and job.ended is None:
            job.ended = time.time()
        staged = [p for d in job.out.parent.glob(f".{job.out.name}.*.partial") for p in d.rglob("*") if p.is_file()]
        output = job.log.read_text(errors="replace")[-2000:] if job.log.exists() else ""
        state = "running" if code is None else "done" if code == 0 else "failed"
        return {
            "state": state,
            "seconds": round((job.ended or time.time()) - job.started, 1),
            "output": output,
            "written": len(staged),
            "report": report and state != "running",
        }

    def stop(self) -> None:
        with self._lock:
            jobs = list(self._jobs.values())
        for job in jobs:
            if job.process.poll() is None:
                job.process.terminate()
