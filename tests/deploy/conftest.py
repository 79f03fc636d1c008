"""The deployment stack as processes: ``ioda serve`` instances, nginx in front, the machine's PostgreSQL.

There is no Docker engine on the test machines, so the compose stack runs here as what it is made of: each app
instance is a real ``ioda serve`` process (as the container's command), nginx runs the configuration rendered by
``deploy/nginx/render.py`` (as the compose proxy does), and PostgreSQL is ``IODA_TEST_POSTGRES_URL``, with a fresh
schema per test. ``scripts/test.sh`` installs Debian's nginx and docker-compose; a test that finds one missing
skips, saying so.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from pathlib import Path

import pytest

from server import stack
from server.stack import REPO, Instance

# The database fixtures of the server tests: `db_url` (SQLite and PostgreSQL), `postgres_url` (a fresh schema).
from tests.server.conftest import ADMIN_TOKEN, db_url, postgres_url  # noqa: F401

DEPLOY_STUDY = Path(__file__).with_name("deploy-study.yaml")
__all__ = ["DEPLOY_STUDY", "REPO", "Instance", "ioda_serve", "nginx_proxy", "tool"]


def tool(name: str, installed_by: str = "scripts/test.sh installs it (Debian package, as root)") -> str:
    """The path of a system tool, or skip the test with the reason."""
    found = stack.which(name)
    if found is None:
        pytest.skip(f"{name} is not installed: {installed_by}")
    return found


def ioda_serve(
    database_url: str, studies: Sequence[Path], log_dir: Path, name: str, ports: tuple[int, int] | None = None
) -> AbstractContextManager[Instance]:
    """``ioda serve`` as a process with the tests' admin token (see ``server.stack.ioda_serve``)."""
    return stack.ioda_serve(database_url, studies, log_dir, name, ADMIN_TOKEN, ports)


def nginx_proxy(upstreams: Sequence[str]) -> AbstractContextManager[str]:
    """nginx in front of ``upstreams``, or skip if nginx is not installed."""
    return stack.nginx_proxy(upstreams, tool("nginx"))
