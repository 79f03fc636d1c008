"""Engines and sessions for SQLite (embedded default) and PostgreSQL.

SQLite gets WAL mode, a busy timeout and foreign keys on every connection, and SQLAlchemy (not the sqlite3
driver) emits BEGIN, so that reads are transactional and SAVEPOINTs work. Writers that read before they write
(seat assignment) start with `BEGIN IMMEDIATE` through `begin_write`, so two of them never race on a stale snapshot.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, Connection, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError
from sqlalchemy.orm import Session, sessionmaker

__all__ = [
    "SQLITE_BEGIN_OPTION",
    "DatabaseUrlError",
    "begin_write",
    "check_connection",
    "make_engine",
    "normalise_url",
    "safe_url",
    "session_factory",
]

# Custom execution option read by the SQLite "begin" hook: the BEGIN mode ("DEFERRED", "IMMEDIATE", "EXCLUSIVE").
SQLITE_BEGIN_OPTION = "ioda_sqlite_begin"
_EXAMPLES = "e.g. sqlite:///./var/ioda.sqlite3 or postgresql+psycopg://user:password@host:5432/dbname"


class DatabaseUrlError(RuntimeError):
    """DATABASE_URL is malformed, names a driver that is not installed, or the database cannot be reached.

    The message is meant to be shown as-is (no traceback); passwords are masked.
    """


def safe_url(url: str | URL) -> str:
    """Render a URL for messages, with the password masked (also for strings that do not parse)."""
    if isinstance(url, URL):
        return url.render_as_string(hide_password=True)
    return re.sub(r"(://[^:/@]*:)[^@]*@", r"\1***@", url)


def normalise_url(url: str | URL) -> URL:
    """Parse a database URL, mapping bare `postgres://` / `postgresql://` to the installed psycopg 3 driver.

    Raises:
        DatabaseUrlError: if the URL cannot be parsed.
    """
    try:
        parsed = url if isinstance(url, URL) else make_url(str(url).strip())
    except (ArgumentError, ValueError) as exc:
        raise DatabaseUrlError(
            f"DATABASE_URL is not a valid database URL ({exc}): {safe_url(url)!r}; {_EXAMPLES}"
        ) from None
    if parsed.drivername in {"postgres", "postgresql"}:
        parsed = parsed.set(drivername="postgresql+psycopg")  # psycopg2, the bare default, is not a dependency
    return parsed


def make_engine(
    url: str | URL,
    *,
    check: bool = True,
    echo: bool = False,
    sqlite_busy_timeout_ms: int = 5000,
    sqlite_foreign_keys: bool = True,
    pool_size: int = 10,
    max_overflow: int = 20,
    connect_timeout_s: int = 10,
) -> Engine:
    """Create an engine configured for this platform.

    Args:
        url: Any SQLAlchemy URL (normally `Settings.database_url`).
        check: Open one connection now, so a bad URL fails at start-up with a clear message.
        echo: Log SQL statements.
        sqlite_busy_timeout_ms: How long an SQLite writer waits for the lock before failing.
        sqlite_foreign_keys: Enforce foreign keys (and ON DELETE CASCADE) on SQLite; migrations turn it off.
        pool_size: PostgreSQL connection pool size.
        max_overflow: PostgreSQL connections allowed beyond `pool_size` under bursts.
        connect_timeout_s: PostgreSQL connect timeout, unless the URL sets one.

    Returns:
        The engine.

    Raises:
        DatabaseUrlError: the URL is malformed, its driver is missing, or (with `check`) the database is unreachable.
    """
    parsed = normalise_url(url)
    kwargs: dict[str, Any] = {"echo": echo}
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        _ensure_sqlite_directory(parsed)
    elif backend == "postgresql":
        kwargs.update(pool_pre_ping=True, pool_size=pool_size, max_overflow=max_overflow)
        if "connect_timeout" not in parsed.query:
            kwargs["connect_args"] = {"connect_timeout": connect_timeout_s}
    try:
        engine = create_engine(parsed, **kwargs)
    except NoSuchModuleError:
        raise DatabaseUrlError(
            f"DATABASE_URL names an unknown database driver {parsed.drivername!r}: {safe_url(parsed)}; {_EXAMPLES}"
        ) from None
    except ImportError as exc:
        raise DatabaseUrlError(
            f"DATABASE_URL needs the Python package {exc.name!r}, which is not installed: {safe_url(parsed)}"
        ) from None
    except (ArgumentError, TypeError, ValueError) as exc:
        raise DatabaseUrlError(f"DATABASE_URL has invalid options ({exc}): {safe_url(parsed)}") from None
    if backend == "sqlite":
        _install_sqlite_hooks(engine, busy_timeout_ms=sqlite_busy_timeout_ms, foreign_keys=sqlite_foreign_keys)
    if check:
        check_connection(engine)
    return engine


def check_connection(engine: Engine) -> None:
    """Open and close one connection.

    Raises:
        DatabaseUrlError: with the driver's one-line reason and the masked URL.
    """
    try:
        with engine.connect() as conn:
            conn.exec_driver_sql("SELECT 1")
    except DBAPIError as exc:
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else type(exc).__name__
        password = engine.url.password
        if password:
            reason = reason.replace(str(password), "***")
        engine.dispose()
        raise DatabaseUrlError(
            f"cannot connect to the database at DATABASE_URL={safe_url(engine.url)}: {reason}"
        ) from None


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """Return a session factory; objects stay readable after commit (no implicit reloads in request handlers)."""
    return sessionmaker(bind=engine, expire_on_commit=False)


def begin_write(session: Session) -> None:
    """Start the session's next transaction as a writer: `BEGIN IMMEDIATE` on SQLite, a plain BEGIN elsewhere.

    Call it when the session has no transaction in progress (e.g. right after commit or rollback).
    """
    session.connection(execution_options={SQLITE_BEGIN_OPTION: "IMMEDIATE"})


def _ensure_sqlite_directory(url: URL) -> None:
    database = url.database or ""
    if database and database != ":memory:" and not database.startswith("file:"):
        Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)


def _install_sqlite_hooks(engine: Engine, *, busy_timeout_ms: int, foreign_keys: bool) -> None:
    in_memory = engine.url.database in (None, "", ":memory:")

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Hand BEGIN over to SQLAlchemy: the legacy sqlite3 mode skips it for SELECT and breaks SAVEPOINT.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            if not in_memory:
                cursor.execute("PRAGMA journal_mode=WAL")  # readers no longer block the writer
            cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
            cursor.execute(f"PRAGMA foreign_keys={'ON' if foreign_keys else 'OFF'}")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        mode = str(conn.get_execution_options().get(SQLITE_BEGIN_OPTION, "")).upper()
        if mode not in {"", "DEFERRED", "IMMEDIATE", "EXCLUSIVE"}:
            raise ValueError(f"unknown SQLite BEGIN mode {mode!r}")
        conn.exec_driver_sql(f"BEGIN {mode}".strip())
