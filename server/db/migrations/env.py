"""Alembic environment: the models' metadata, and a URL passed by `server.db.migrate` or read from the settings.

Programmatic callers put the URL (or an open connection) in `config.attributes`; the alembic CLI falls back to
`DATABASE_URL` / `.env` through `DatabaseSettings`, which needs no admin token.
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context
from sqlalchemy import text
from sqlalchemy.engine import Connection

from server.db.engine import SQLITE_BEGIN_OPTION, make_engine, normalise_url
from server.db.models import Base

# Any constant shared by all instances: concurrent `upgrade` calls on one PostgreSQL database run one at a time.
MIGRATION_LOCK_KEY = 0x10DA_0001

config = context.config
target_metadata = Base.metadata

if config.config_file_name is not None and not config.attributes.get("programmatic", False):
    fileConfig(config.config_file_name, disable_existing_loggers=False)


def _url() -> str:
    url = config.attributes.get("url") or config.get_main_option("sqlalchemy.url")
    if not url:
        from server.settings import DatabaseSettings

        url = DatabaseSettings().database_url
    return str(url)


def _configure(**kwargs: object) -> None:
    context.configure(target_metadata=target_metadata, compare_type=True, **kwargs)  # type: ignore[arg-type]


def run_migrations_offline() -> None:
    """Emit SQL to stdout (`alembic upgrade head --sql`) instead of executing it."""
    url = normalise_url(_url())
    _configure(url=url, literal_binds=True, render_as_batch=url.get_backend_name() == "sqlite")
    with context.begin_transaction():
        context.run_migrations()


def _run(connection: Connection) -> None:
    is_sqlite = connection.dialect.name == "sqlite"
    if is_sqlite and not connection.in_transaction():
        # Alembic commits after each migration on SQLite (it assumes DDL outside transactions), which lets another
        # process in between two of them, on a plan made before. One outer BEGIN IMMEDIATE holds the write lock
        # for the whole upgrade (SQLite's DDL is transactional), so a second process waits and then finds head.
        connection.execution_options(**{SQLITE_BEGIN_OPTION: "IMMEDIATE"})
        with connection.begin():
            _configure(connection=connection, render_as_batch=True)
            context.run_migrations()
        return
    _configure(connection=connection, render_as_batch=is_sqlite)
    with context.begin_transaction():
        if connection.dialect.name == "postgresql":
            connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK_KEY})
        context.run_migrations()


def run_migrations_online() -> None:
    """Run the migrations on a passed connection or on a fresh engine."""
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    # Foreign keys off: SQLite batch migrations copy and drop tables, which would fire ON DELETE CASCADE.
    engine = make_engine(_url(), sqlite_foreign_keys=False)
    try:
        with engine.connect() as conn:
            _run(conn)
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
