"""Run the Alembic migrations from code (start-up, tests, `ioda` CLI) without a working-directory dependency.

Example:
    >>> from server.db.migrate import upgrade
    >>> upgrade("sqlite:///./var/ioda.sqlite3")
"""

from __future__ import annotations

import threading
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy.engine import URL, Connection

from server.db.engine import make_engine

__all__ = [
    "ALEMBIC_INI",
    "MIGRATIONS_DIR",
    "alembic_config",
    "current_revision",
    "downgrade",
    "head_revision",
    "upgrade",
]

DB_DIR = Path(__file__).resolve().parent
ALEMBIC_INI = DB_DIR / "alembic.ini"
MIGRATIONS_DIR = DB_DIR / "migrations"
# Alembic keeps the running migration context in module globals: two runs in one process must not overlap.
# Separate processes (app instances) are serialised by the database instead (see env.py).
_ALEMBIC_LOCK = threading.Lock()


def alembic_config(url: str | URL | None = None, *, connection: Connection | None = None) -> Config:
    """Build the Alembic config with an absolute script location.

    Args:
        url: Database URL; when None (and no connection) env.py reads `DATABASE_URL` / `.env`.
        connection: An open connection to migrate instead (the caller owns and commits it).

    Returns:
        A config for `alembic.command` functions.
    """
    config = Config(str(ALEMBIC_INI))
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # Passed as attributes, not main options: ConfigParser would try to interpolate a `%` in a password.
    config.attributes["programmatic"] = True
    if url is not None:
        config.attributes["url"] = url.render_as_string(hide_password=False) if isinstance(url, URL) else str(url)
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def upgrade(url: str | URL | None = None, *, revision: str = "head") -> None:
    """Apply migrations up to `revision` (`alembic upgrade head`); safe to call on every start.

    Raises:
        DatabaseUrlError: the URL is malformed or the database is unreachable.
    """
    with _ALEMBIC_LOCK:
        command.upgrade(alembic_config(url), revision)


def downgrade(url: str | URL | None = None, *, revision: str) -> None:
    """Revert migrations down to `revision` (`"base"` drops every table)."""
    with _ALEMBIC_LOCK:
        command.downgrade(alembic_config(url), revision)


def head_revision() -> str | None:
    """Return the newest revision id shipped with the code."""
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(url: str | URL) -> str | None:
    """Return the revision the database is at, or None for an unmigrated database."""
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    finally:
        engine.dispose()
