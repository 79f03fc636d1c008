"""Settings of the study server, read from environment variables and `.env`.

Environment names: `DATABASE_URL` and `ADMIN_TOKEN` as the platform issue names them; everything else carries an
`IODA_` prefix (generic names like `HOST` or `DEV` collide with shells and other tools), and nested groups use `__`,
e.g. `IODA_WRITER__BATCH_SIZE=1000`.

Example:
    >>> settings = Settings()  # raises SettingsError with a message naming the variable
    >>> if settings.admin_token_generated:
    ...     print("dev admin token:", settings.admin_token.get_secret_value())
"""

from __future__ import annotations

import secrets
from typing import Any, ClassVar
from urllib.parse import urlsplit

from pydantic import (
    AliasChoices,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    SecretStr,
    ValidationError,
    model_validator,
)
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = [
    "DEFAULT_DATABASE_URL",
    "DatabaseSettings",
    "Settings",
    "SettingsError",
    "WriterSettings",
    "env_name",
]

DEFAULT_DATABASE_URL = "sqlite:///./var/ioda.sqlite3"
ENV_PREFIX = "IODA_"
MIN_ADMIN_TOKEN_LENGTH = 16

# Values that appear in templates, tutorials and .env.example files; whatever their length, they are not secrets.
KNOWN_DEFAULT_TOKENS = frozenset(
    {
        "admin",
        "admin_token",
        "admintoken",
        "changeme",
        "change_me",
        "change-me",
        "changethis",
        "default",
        "dev",
        "letmein",
        "password",
        "secret",
        "test",
        "token",
    }
)
_PLACEHOLDER_WORDS = ("changeme", "changethis", "replaceme", "placeholder", "yourtoken", "yoursecret", "example")

# Field name -> the environment variable documented to users (first alias wins).
_ALIASED_ENV = {"database_url": "DATABASE_URL", "admin_token": "ADMIN_TOKEN"}


class SettingsError(Exception):
    """A setting is missing or invalid; the message names the environment variable to fix.

    It deliberately does not derive from ValueError, so that pydantic lets it through validators unchanged.
    """


def env_name(*loc: str | int) -> str:
    """Return the environment variable that sets the field at `loc`, e.g. `("writer", "batch_size")`."""
    parts = [str(p) for p in loc]
    if parts and parts[0] in _ALIASED_ENV:
        return _ALIASED_ENV[parts[0]]
    return ENV_PREFIX + "__".join(p.upper() for p in parts)


def _describe(exc: ValidationError) -> str:
    """Turn a pydantic error into one line per bad variable, without echoing secret values."""
    lines = [f"{env_name(*err['loc']) if err['loc'] else 'settings'}: {err['msg']}" for err in exc.errors()]
    return "invalid settings:\n  " + "\n  ".join(lines)


class WriterSettings(BaseModel):
    """Tuning of the background step writer (`IODA_WRITER__...`)."""

    model_config = ConfigDict(use_attribute_docstrings=True, extra="forbid")

    flush_interval_ms: int = Field(default=100, ge=10, le=10_000)
    """Longest time a submitted step waits before it is written, in milliseconds. Smaller batches more
    often keep the 20 Hz loop steadier than larger ones (each write holds the GIL for its rows)."""

    batch_size: int = Field(default=500, ge=1, le=100_000)
    """A batch is written as soon as this many steps are waiting."""

    max_pending: int = Field(default=200_000, ge=1)
    """Steps held in memory while the database is slow or down; beyond this, submit raises instead of blocking."""


class DatabaseSettings(BaseSettings):
    """The part of the settings that migrations need (no admin token required)."""

    model_config: ClassVar[SettingsConfigDict] = SettingsConfigDict(
        env_prefix=ENV_PREFIX,
        env_file=".env",
        env_file_encoding="utf-8",
        env_nested_delimiter="__",
        extra="ignore",
        use_attribute_docstrings=True,
        validate_by_name=True,
        validate_by_alias=True,
    )

    database_url: str = Field(
        default=DEFAULT_DATABASE_URL,
        validation_alias=AliasChoices("DATABASE_URL", "IODA_DATABASE_URL"),
        min_length=1,
    )
    """Any SQLAlchemy URL (env `DATABASE_URL`); the default is an SQLite file relative to the working directory.
    PostgreSQL: `postgresql+psycopg://user:password@host:5432/dbname`."""

    def __init__(self, **values: Any) -> None:
        """Load the settings; every problem is reported as a SettingsError naming its variable."""
        try:
            super().__init__(**values)
        except ValidationError as exc:
            raise SettingsError(_describe(exc)) from None


class Settings(DatabaseSettings):
    """Everything `ioda serve` needs. Construct it once per process and pass it down."""

    host: str = Field(default="127.0.0.1", min_length=1)
    """Interface the HTTP server binds to (`IODA_HOST`); `0.0.0.0` listens on every interface."""

    http_port: int = Field(default=8000, ge=1, le=65535)
    """Port of the FastAPI app (`IODA_HTTP_PORT`)."""

    viser_port: int = Field(default=8080, ge=1, le=65535)
    """Port of the viser scene server (`IODA_VISER_PORT`)."""

    public_url: str | None = None
    """Origin participants use (`IODA_PUBLIC_URL`), e.g. `https://study.example.org` behind a proxy.
    Default: `http://<host>:<http_port>`, with `localhost` for a wildcard host."""

    admin_token: SecretStr | None = Field(
        default=None, validation_alias=AliasChoices("ADMIN_TOKEN", "IODA_ADMIN_TOKEN")
    )
    """Bearer token of the `/admin/` API (env `ADMIN_TOKEN`); at least 16 characters and not a template value.
    In dev mode a missing or weak token is replaced by a generated one."""

    dev: bool = False
    """Development mode (`IODA_DEV=1`): generates an admin token instead of refusing to start."""

    abandon_after_minutes: float = Field(default=45.0, gt=0)
    """A participant idle this long, with no scene open, is abandoned and their counterbalancing seat is
    offered to the next arrival (`IODA_ABANDON_AFTER_MINUTES`)."""

    sweep_every_s: float = Field(default=60.0, gt=0, le=3600)
    """How often idle participants are looked for (`IODA_SWEEP_EVERY_S`)."""

    console_session_hours: float = Field(default=8.0, gt=0, le=336)
    """How long a sign-in to the experimenter's console lasts (`IODA_CONSOLE_SESSION_HOURS`): a study day."""

    console_stuck_after_s: float = Field(default=300.0, gt=0)
    """A connected participant whose step has not moved on for this long stands out on the console's progress
    page (`IODA_CONSOLE_STUCK_AFTER_S`)."""

    console_signin_delay_s: float = Field(default=1.0, ge=0, le=30)
    """A wrong admin token on the console's sign-in is answered after this many seconds, against guessing
    (`IODA_CONSOLE_SIGNIN_DELAY_S`)."""

    console_dir: str = Field(default="./var/console", min_length=1)
    """Where the console keeps the exports and backups loaded into it and the analyses it runs (`IODA_CONSOLE_DIR`,
    relative to the working directory)."""

    writer: WriterSettings = Field(default_factory=WriterSettings)
    """Step writer tuning (`IODA_WRITER__FLUSH_INTERVAL_MS`, `IODA_WRITER__BATCH_SIZE`, `IODA_WRITER__MAX_PENDING`)."""

    _admin_token_generated: bool = PrivateAttr(default=False)
    _loopback_origins: bool = PrivateAttr(default=False)

    @property
    def origins(self) -> frozenset[str]:
        """The browser origins the scene's websockets accept: the public URL's, and its loopback spellings when
        the URL was derived from a local bind address (``localhost``, ``127.0.0.1``, ``[::1]``)."""
        assert self.public_url is not None
        parts = urlsplit(self.public_url)
        found = {f"{parts.scheme}://{parts.netloc}".lower()}
        if self._loopback_origins:
            port = f":{self.http_port}"
            found |= {f"http://{name}{port}" for name in ("localhost", "127.0.0.1", "[::1]")}
        return frozenset(found)

    @property
    def admin_token_generated(self) -> bool:
        """True when dev mode generated the admin token, so the caller should print it."""
        return self._admin_token_generated

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.http_port == self.viser_port:
            raise SettingsError(f"IODA_HTTP_PORT and IODA_VISER_PORT must differ (both are {self.http_port}).")
        self._check_admin_token()
        if self.public_url is None:
            self.public_url = _default_public_url(self.host, self.http_port)
            self._loopback_origins = True  # no public URL given: a browser on this machine may say localhost
        else:
            self.public_url = self.public_url.strip().rstrip("/")
            if not self.public_url.startswith(("http://", "https://")):
                raise SettingsError(f"IODA_PUBLIC_URL must start with http:// or https:// (got {self.public_url!r}).")
        return self

    def _check_admin_token(self) -> None:
        token = self.admin_token.get_secret_value().strip() if self.admin_token is not None else ""
        problem = _token_problem(token)
        if problem is None:
            self.admin_token = SecretStr(token)
        elif self.dev:
            self.admin_token = SecretStr(secrets.token_urlsafe(24))
            self._admin_token_generated = True
        else:
            raise SettingsError(
                f"ADMIN_TOKEN {problem}. Set it to a random secret of at least {MIN_ADMIN_TOKEN_LENGTH} characters, "
                "e.g. `python -c 'import secrets; print(secrets.token_urlsafe(24))'`, "
                "or start in dev mode (IODA_DEV=1 or --dev) to have one generated."
            )


def _token_problem(token: str) -> str | None:
    """Say what is wrong with an admin token, or None if it is acceptable."""
    if not token:
        return "is not set"
    lowered = token.lower()
    compact = "".join(ch for ch in lowered if ch.isalnum())
    if (
        lowered in KNOWN_DEFAULT_TOKENS
        or compact in KNOWN_DEFAULT_TOKENS
        or any(w in compact for w in _PLACEHOLDER_WORDS)
    ):
        return "is a known default or placeholder value"
    if len(token) < MIN_ADMIN_TOKEN_LENGTH:
        return f"is too short ({len(token)} characters, at least {MIN_ADMIN_TOKEN_LENGTH} needed)"
    if len(set(token)) < 6:
        return "has too few distinct characters to be a secret"
    return None


def _default_public_url(host: str, port: int) -> str:
    """Derive the participants' origin from the bind address."""
    shown = "localhost" if host in {"0.0.0.0", "::", ""} else host
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"  # a bare IPv6 literal needs brackets in a URL
    return f"http://{shown}:{port}"
