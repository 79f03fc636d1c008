"""The rendered nginx configuration passes `nginx -t`, with and without TLS; bad options get one line, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from deploy.nginx.render import ProxyConfig, write
from tests.deploy.conftest import REPO, tool

RENDER = REPO / "deploy" / "nginx" / "render.py"


def _nginx_t(prefix: Path) -> subprocess.CompletedProcess[str]:
    nginx = tool("nginx")
    return subprocess.run(
        [nginx, "-t", "-p", str(prefix), "-c", str(prefix / "nginx.conf"), "-e", "stderr"],
        capture_output=True,
        text=True,
        timeout=30,
    )


def test_http_config_is_valid_and_sticky(tmp_path: Path) -> None:
    config = ProxyConfig(upstreams=("127.0.0.1:8001", "127.0.0.1:8002"), listen="127.0.0.1:8080")
    site = write(config, tmp_path, main=True)
    checked = _nginx_t(tmp_path)
    assert checked.returncode == 0, checked.stderr
    text = site.read_text()
    assert "hash $ioda_participant consistent;" in text and "$cookie_ioda_token" in text
    assert text.count("proxy_set_header Upgrade $http_upgrade;") == 1  # once, for every location
    assert "location ~ ^/scene/(ws|control)$" in text
    assert "ssl_certificate" not in text


def test_tls_config_is_valid_and_redirects_plain_http(tmp_path: Path) -> None:
    openssl = tool("openssl", "install Debian's openssl")
    subprocess.run(
        [
            *(openssl, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=study.example.org"),
            *("-keyout", str(tmp_path / "privkey.pem"), "-out", str(tmp_path / "fullchain.pem")),
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    out = tmp_path / "nginx"
    done = subprocess.run(
        [
            *(sys.executable, str(RENDER), "--upstream", "127.0.0.1:8001", "--out-dir", str(out), "--main"),
            *("--listen", "127.0.0.1:8080", "--tls-listen", "127.0.0.1:8443", "--tls-base", str(tmp_path)),
            *("--tls-certificate", "fullchain.pem", "--tls-certificate-key", "privkey.pem"),
        ],
        capture_output=True,
        text=True,
        env={"IODA_SERVER_NAME": "study.example.org"},
        timeout=30,
    )
    assert done.returncode == 0, done.stderr
    checked = _nginx_t(out)
    assert checked.returncode == 0, checked.stderr
    text = (out / "ioda.conf").read_text()
    assert f"ssl_certificate {tmp_path}/fullchain.pem;" in text and "listen 127.0.0.1:8443 ssl;" in text
    assert "return 301 https://$host$request_uri;" in text and "server_name study.example.org;" in text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--upstream", "app"], "is not host:port"),
        (["--upstream", "app:8000;evil"], "is not host:port"),
        (["--upstream", "app:8000", "--server-name", "a;b"], "IODA_SERVER_NAME"),
        (["--upstream", "app:8000", "--tls-certificate", "c.pem"], "go together"),
        (["--upstream", "app:8000", "--listen", "eighty"], "IODA_PROXY_LISTEN"),
        ([], "at least one app instance"),
    ],
)
def test_bad_options_get_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    done = subprocess.run(
        [sys.executable, str(RENDER), "--out-dir", str(tmp_path), *args],
        capture_output=True,
        text=True,
        env={},
        timeout=30,
    )
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "ioda.conf").exists()
