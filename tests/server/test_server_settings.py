"""Settings: environment and .env, derived defaults, and refusal of missing or default admin tokens."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from pydantic import SecretStr

from server.settings import DEFAULT_DATABASE_URL, DatabaseSettings, Settings, SettingsError
from tests.cli import ioda, one_line_error

GOOD_TOKEN = "k3Jf9-qPzX2vLw7N_aB4cD8e"


@pytest.fixture(autouse=True)
def clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """No settings from the developer's shell or a stray .env."""
    for name in list(os.environ):
        if (name.startswith("IODA_") and name != "IODA_TEST_POSTGRES_URL") or name in {"DATABASE_URL", "ADMIN_TOKEN"}:
            monkeypatch.delenv(name)
    monkeypatch.chdir(tmp_path)


def test_missing_admin_token_is_refused() -> None:
    with pytest.raises(SettingsError, match="ADMIN_TOKEN is not set"):
        Settings()


@pytest.mark.parametrize(
    "token", ["changeme", "admin", "secret", "CHANGEME", "password", "changeme-changeme-changeme", "short-but-ok"]
)
def test_default_or_short_admin_token_is_refused(monkeypatch: pytest.MonkeyPatch, token: str) -> None:
    monkeypatch.setenv("ADMIN_TOKEN", token)
    with pytest.raises(SettingsError, match="ADMIN_TOKEN") as info:
        Settings()
    assert repr(token) not in str(info.value) and f"={token}" not in str(info.value)  # never echo the secret


def test_low_entropy_token_is_refused() -> None:
    with pytest.raises(SettingsError, match="ADMIN_TOKEN has too few distinct"):
        Settings(admin_token=SecretStr("a" * 24))


def test_good_token_is_accepted_and_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ADMIN_TOKEN", f"  {GOOD_TOKEN}\n")
    settings = Settings()
    assert settings.admin_token is not None
    assert settings.admin_token.get_secret_value() == GOOD_TOKEN
    assert not settings.admin_token_generated
    assert GOOD_TOKEN not in repr(settings)


@pytest.mark.parametrize("given", [None, "changeme"])
def test_dev_mode_generates_a_token(monkeypatch: pytest.MonkeyPatch, given: str | None) -> None:
    monkeypatch.setenv("IODA_DEV", "1")
    if given is not None:
        monkeypatch.setenv("ADMIN_TOKEN", given)
    settings = Settings()
    assert settings.dev and settings.admin_token_generated
    assert settings.admin_token is not None
    token = settings.admin_token.get_secret_value()
    assert len(token) >= 32 and token != given
    assert Settings().admin_token != settings.admin_token  # random each time


def test_dev_mode_keeps_a_good_token() -> None:
    settings = Settings(dev=True, admin_token=SecretStr(GOOD_TOKEN))
    assert not settings.admin_token_generated
    assert settings.admin_token is not None and settings.admin_token.get_secret_value() == GOOD_TOKEN


def test_defaults() -> None:
    settings = Settings(admin_token=SecretStr(GOOD_TOKEN))
    assert settings.database_url == DEFAULT_DATABASE_URL == "sqlite:///./var/ioda.sqlite3"
    assert (settings.host, settings.http_port, settings.viser_port) == ("127.0.0.1", 8000, 8080)
    assert settings.public_url == "http://127.0.0.1:8000"
    assert settings.dev is False
    assert settings.writer.flush_interval_ms == 100


def test_environment_names(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DATABASE_URL", "postgresql+psycopg://u@db/ioda")
    monkeypatch.setenv("ADMIN_TOKEN", GOOD_TOKEN)
    monkeypatch.setenv("IODA_HOST", "0.0.0.0")
    monkeypatch.setenv("IODA_HTTP_PORT", "9000")
    monkeypatch.setenv("IODA_VISER_PORT", "9001")
    monkeypatch.setenv("IODA_WRITER__BATCH_SIZE", "64")
    settings = Settings()
    assert settings.database_url == "postgresql+psycopg://u@db/ioda"
    assert settings.public_url == "http://localhost:9000"  # a wildcard bind address is not a link
    assert settings.writer.batch_size == 64
    assert DatabaseSettings().database_url == settings.database_url


def test_dotenv_file_is_read(tmp_path: Path) -> None:
    (tmp_path / ".env").write_text(
        f"ADMIN_TOKEN={GOOD_TOKEN}\nIODA_PUBLIC_URL=https://study.example.org/\nUNRELATED=1\n", encoding="utf-8"
    )
    settings = Settings()
    assert settings.admin_token is not None and settings.admin_token.get_secret_value() == GOOD_TOKEN
    assert settings.public_url == "https://study.example.org"


def test_database_settings_need_no_token() -> None:
    assert DatabaseSettings().database_url == DEFAULT_DATABASE_URL


@pytest.mark.parametrize(
    ("env", "value", "named"),
    [
        ("IODA_HTTP_PORT", "eighty", "IODA_HTTP_PORT"),
        ("IODA_VISER_PORT", "70000", "IODA_VISER_PORT"),
        ("IODA_WRITER__FLUSH_INTERVAL_MS", "0", "IODA_WRITER__FLUSH_INTERVAL_MS"),
        ("IODA_PUBLIC_URL", "study.example.org", "IODA_PUBLIC_URL"),
        ("IODA_VISER_PORT", "8000", "IODA_VISER_PORT"),
    ],
)
def test_invalid_values_name_the_variable(monkeypatch: pytest.MonkeyPatch, env: str, value: str, named: str) -> None:
    monkeypatch.setenv("ADMIN_TOKEN", GOOD_TOKEN)
    monkeypatch.setenv(env, value)
    with pytest.raises(SettingsError, match=named):
        Settings()


def test_serve_with_an_unreachable_database_says_so_in_one_line() -> None:
    proc = ioda("serve", "--dev", env={"DATABASE_URL": "postgresql+psycopg://nobody@127.0.0.1:9/none"})
    assert "cannot connect to the database" in one_line_error(proc)
