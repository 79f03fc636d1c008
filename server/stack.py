"""The platform as processes on one host: ``ioda serve`` instances, and nginx in front of several.

This is the compose stack without Docker: each instance is the container's command, and nginx runs the
configuration ``deploy/nginx/render.py`` renders, as the compose proxy does. ``ioda bench-platform`` and
the deployment tests start the platform this way.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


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


@dataclass
class Instance:
    """One ``ioda serve`` process."""

    proc: subprocess.Popen[bytes]
    url: str
    log: Path
    ports: tuple[int, int]
    admin_token: str

    def wait_ready(self, timeout: float = 120.0) -> None:
        try:
            wait_healthy(self.url, timeout, alive=lambda: self.proc.poll() is None)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}; its log:\n{self.log.read_text()[-3000:]}") from None

    def admin(self, path: str) -> Any:
        """``GET /admin/<path>`` of this very instance (not through the proxy)."""
        headers = {"Authorization": f"Bearer {self.admin_token}"}
        response = httpx.get(f"{self.url}/admin/{path}", headers=headers, timeout=10)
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
    database_url: str,
    studies: Sequence[Path],
    log_dir: Path,
    name: str,
    admin_token: str,
    ports: tuple[int, int] | None = None,
    log_level: str = "info",
) -> Iterator[Instance]:
    """``ioda serve`` as a process (``wait_ready`` before use), stopped if still running afterwards.

    ``ports`` (HTTP, viser) default to free ones; a restarted instance passes its predecessor's, as a container does.
    """
    http_port, viser_port = ports or (free_port(), free_port())
    env = {
        **os.environ,
        "DATABASE_URL": database_url,
        "ADMIN_TOKEN": admin_token,
        "IODA_DEV": "0",
        "IODA_HOST": "127.0.0.1",
        "IODA_HTTP_PORT": str(http_port),
        "IODA_VISER_PORT": str(viser_port),
    }
    command = [sys.executable, "-m", "server.cli", "serve", "--log-level", log_level]
    for study in studies:
        command += ["--study", str(study)]
    log = log_dir / f"{name}.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(command, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        yield Instance(proc, f"http://127.0.0.1:{http_port}", log, (http_port, viser_port), admin_token)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _renderer() -> ModuleType:
    """``deploy/nginx/render.py``: a script of the deployment (standard library only), not a package module."""
    spec = importlib.util.spec_from_file_location("ioda_nginx_render", REPO / "deploy" / "nginx" / "render.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def which(name: str) -> str | None:
    """A system tool's path, also in the sbin folders a non-root PATH leaves out (Debian's nginx)."""
    return shutil.which(name) or shutil.which(name, path="/usr/sbin:/usr/bin")


def nginx_path() -> str | None:
    return which("nginx")


@contextmanager
def nginx_proxy(upstreams: Sequence[str], nginx: str) -> Iterator[str]:
    """nginx as a foreground process with the rendered configuration; yields its base URL."""
    render = _renderer()
    port = free_port()
    # Not under a private temporary folder: nginx's workers run as `nobody` when started as root, and must read it.
    prefix = Path(tempfile.mkdtemp(prefix="ioda-nginx-"))
    prefix.chmod(0o755)
    render.write(render.ProxyConfig(upstreams=tuple(upstreams), listen=f"127.0.0.1:{port}"), prefix, main=True)
    log = prefix / "error.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [nginx, "-p", str(prefix), "-c", str(prefix / "nginx.conf"), "-e", "stderr"],
            stdout=subprocess.DEVNULL,
            stderr=out,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        try:
            wait_healthy(base, 20, alive=lambda: proc.poll() is None)
        except RuntimeError as exc:  # only nginx's own start: errors of the caller's block stay theirs
            raise RuntimeError(f"nginx: {exc}: {log.read_text()[-3000:]}") from None
        yield base
    finally:
        proc.terminate()  # SIGTERM: nginx's fast shutdown
        proc.wait(10)
        shutil.rmtree(prefix, ignore_errors=True)
