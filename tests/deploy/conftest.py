"""The deployment stack as processes: ``ioda serve`` instances, nginx in front, the machine's PostgreSQL.

There is no Docker engine on the test machines, so the compose stack runs here as what it is made of: each app
instance is a real ``ioda serve`` process (as the container's command), nginx runs the configuration rendered by
``deploy/nginx/render.py`` (as the compose proxy does), and PostgreSQL is ``IODA_TEST_POSTGRES_URL``, with a fresh
schema per test. ``scripts/test.sh`` installs Debian's nginx and docker-compose; a test that finds one missing
skips, saying so.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from deploy.nginx.render import ProxyConfig, write
from server.bench_platform import wait_healthy

# The database fixtures of the server tests: `db_url` (SQLite and PostgreSQL), `postgres_url` (a fresh schema).
from tests.server.conftest import ADMIN_TOKEN, db_url, postgres_url  # noqa: F401
from tests.server.live_server import free_port

REPO = Path(__file__).resolve().parents[2]
DEPLOY_STUDY = Path(__file__).with_name("deploy-study.yaml")
ADMIN_HEADERS = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def tool(name: str, installed_by: str = "scripts/test.sh installs it (Debian package, as root)") -> str:
    """The path of a system tool, or skip the test with the reason."""
    found = shutil.which(name) or shutil.which(name, path="/usr/sbin:/usr/bin")
    if found is None:
        pytest.skip(f"{name} is not installed: {installed_by}")
    return found


@dataclass
class Instance:
    """One ``ioda serve`` process."""

    proc: subprocess.Popen[bytes]
    url: str
    log: Path
    ports: tuple[int, int]

    def wait_ready(self, timeout: float = 120.0) -> None:
        try:
            wait_healthy(self.url, timeout, alive=lambda: self.proc.poll() is None)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}; its log:\n{self.log.read_text()[-3000:]}") from None

    def admin(self, path: str) -> Any:
        """``GET /admin/<path>`` of this very instance (not through the proxy)."""
        response = httpx.get(f"{self.url}/admin/{path}", headers=ADMIN_HEADERS, timeout=10)
        response.raise_for_status()
        return response.json()

    def terminate(self, timeout: float = 60.0) -> tuple[int, float]:
        """SIGTERM, as docker stop sends it; the exit code and the seconds until the process was gone."""
        started = time.perf_counter()
        self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout)
        return code, time.perf_counter() - started


@contextmanager
def ioda_serve(
    database_url: str, studies: Sequence[Path], log_dir: Path, name: str, ports: tuple[int, int] | None = None
) -> Iterator[Instance]:
    """``ioda serve`` as a process (``wait_ready`` before use), stopped if still running afterwards.

    ``ports`` (HTTP, viser) default to free ones; a restarted instance passes its predecessor's, as a container does.
    """
    http_port, viser_port = ports or (free_port(), free_port())
    env = {
        **os.environ,
        "DATABASE_URL": database_url,
        "ADMIN_TOKEN": ADMIN_TOKEN,
        "IODA_DEV": "0",
        "IODA_HOST": "127.0.0.1",
        "IODA_HTTP_PORT": str(http_port),
        "IODA_VISER_PORT": str(viser_port),
    }
    command = [sys.executable, "-m", "server.cli", "serve", "--log-level", "info"]
    for study in studies:
        command += ["--study", str(study)]
    log = log_dir / f"{name}.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(command, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        yield Instance(proc, f"http://127.0.0.1:{http_port}", log, (http_port, viser_port))
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextmanager
def nginx_proxy(upstreams: Sequence[str]) -> Iterator[str]:
    """nginx as a foreground process with the rendered configuration; yields its base URL."""
    nginx = tool("nginx")
    port = free_port()
    # Not under pytest's tmp_path: nginx's workers run as `nobody` when the tests run as root, and must read it.
    prefix = Path(tempfile.mkdtemp(prefix="ioda-nginx-"))
    prefix.chmod(0o755)
    write(ProxyConfig(upstreams=tuple(upstreams), listen=f"127.0.0.1:{port}"), prefix, main=True)
    log = prefix / "error.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [nginx, "-p", str(prefix), "-c", str(prefix / "nginx.conf"), "-e", "stderr"],
            stdout=subprocess.DEVNULL,
            stderr=out,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(base, 20, alive=lambda: proc.poll() is None)
        yield base
    except RuntimeError as exc:
        raise RuntimeError(f"nginx: {exc}: {log.read_text()[-3000:]}") from None
    finally:
        proc.terminate()  # SIGTERM: nginx's fast shutdown
        proc.wait(10)
        shutil.rmtree(prefix, ignore_errors=True)
