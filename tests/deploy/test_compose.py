"""docker-compose.yml validates (Debian's docker-compose: `config` needs no engine), and .env.example covers it."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from server.settings import Settings, WriterSettings, env_name
from tests.deploy.conftest import REPO, tool

COMPOSE = REPO / "docker-compose.yml"
ENV_EXAMPLE = REPO / ".env.example"
INSTALLED_BY = "scripts/test.sh installs Debian's docker-compose when it runs as root"


def _project(tmp_path: Path, **secrets: str) -> Path:
    """A copy of the compose file with a .env made the documented way: .env.example with the secrets filled in."""
    shutil.copy(COMPOSE, tmp_path / COMPOSE.name)
    text = ENV_EXAMPLE.read_text()
    for name, value in secrets.items():
        text, n = re.subn(rf"^{name}=$", f"{name}={value}", text, flags=re.MULTILINE)
        assert n == 1, f".env.example has no empty {name}= line to fill in"
    (tmp_path / ".env").write_text(text)
    return tmp_path


def _config(project: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [tool("docker-compose", INSTALLED_BY), "config", *args],
        cwd=project,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_compose_file_validates(tmp_path: Path) -> None:
    project = _project(tmp_path, ADMIN_TOKEN="a-real-admin-token-3f9c1e", POSTGRES_PASSWORD="Pg-pass_w0rd")
    checked = _config(project, "-q")
    assert checked.returncode == 0, checked.stderr
    config = yaml.safe_load(_config(project).stdout)
    services = config["services"]
    assert set(services) == {"db", "app", "proxy-config", "proxy"}
    assert "pg_isready" in " ".join(services["db"]["healthcheck"]["test"])
    assert "pgdata:/var/lib/postgresql/data" in " ".join(services["db"]["volumes"])
    app = services["app"]
    assert app["environment"]["DATABASE_URL"] == "postgresql+psycopg://ioda:Pg-pass_w0rd@db:5432/ioda"
    assert app["environment"]["ADMIN_TOKEN"] == "a-real-admin-token-3f9c1e"  # from the env file, not the file
    assert app["deploy"]["replicas"] == 2 and app["depends_on"]["db"]["condition"] == "service_healthy"
    ports = services["proxy"]["ports"]
    published = {str(p["target"]) if isinstance(p, dict) else str(p).split("/")[0].rsplit(":", 1)[1] for p in ports}
    assert published == {"80", "443"}
    assert services["proxy"]["depends_on"]["proxy-config"]["condition"] == "service_completed_successfully"
    assert "ports" not in app  # only the proxy is reachable from outside


def test_a_missing_secret_is_named(tmp_path: Path) -> None:
    project = _project(tmp_path, ADMIN_TOKEN="a-real-admin-token-3f9c1e")
    checked = _config(project, "-q")
    assert checked.returncode != 0
    assert "set POSTGRES_PASSWORD in .env" in checked.stderr


def test_env_example_documents_every_setting() -> None:
    documented = set(re.findall(r"^#?\s*([A-Z][A-Z0-9_]+)=", ENV_EXAMPLE.read_text(), flags=re.MULTILINE))
    app = {env_name(name) for name in Settings.model_fields if name != "writer"}
    app |= {env_name("writer", name) for name in WriterSettings.model_fields}
    compose = set(re.findall(r"\$\{([A-Z_]+)", COMPOSE.read_text()))
    proxy = set(re.findall(r"\b(IODA_[A-Z_]+)\b", (REPO / "deploy" / "nginx" / "render.py").read_text()))
    assert not (app | compose | proxy) - documented


def test_the_dockerfile_runs_as_a_user_with_a_healthcheck() -> None:
    # No engine to build it here: these are the properties the deployment relies on.
    text = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim", text, flags=re.MULTILINE)
    assert re.search(r"^USER (?!root)\w+", text, flags=re.MULTILINE)
    assert re.search(r"^HEALTHCHECK .*\n?.*/healthz", text, flags=re.MULTILINE)
    assert "-c requirements.lock" in text and "https://download.pytorch.org/whl/cpu" in text
    ignored = (REPO / ".dockerignore").read_text().split()
    assert ".env" in ignored and "deploy/tls/" in ignored  # secrets never enter the image


@pytest.mark.parametrize("name", ["ADMIN_TOKEN", "POSTGRES_PASSWORD"])
def test_env_example_ships_no_secret(name: str) -> None:
    assert re.search(rf"^{name}=$", ENV_EXAMPLE.read_text(), flags=re.MULTILINE)
