"""The study database: opening it from a URL, masking its password, reflecting its tables, one snapshot.

The schema is reflected from the database itself: the analysis never imports the server's models,
so it reads any database the platform wrote (SQLite or PostgreSQL).

Example:
    >>> engine = open_database("sqlite:///var/ioda.sqlite3")
    >>> with read_snapshot(engine) as conn:
    ...     study = find_study(conn, "steering-demo")
"""

from __future__ import annotations

import contextlib
import weakref
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, MetaData, Row, Table, create_engine, inspect, select
from sqlalchemy.engine import URL, Connection, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError

__all__ = ["DatabaseError", "Schema", "find_study", "open_database", "read_snapshot", "redact"]


class DatabaseError(Exception):
    """A database URL that does not parse, cannot be reached, or is not a study database; one line, password masked."""


def redact(url: str | URL) -> str:
    """A database URL for messages and reports, with the password masked (also for strings that do not parse)."""
    if isinstance(url, URL):
        return url.render_as_string(hide_password=True)
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (ArgumentError, ValueError):
        return "<a database URL that does not parse>"


def open_database(url: str | URL) -> Engine:
    """An engine on a study database, checked with one connection.

    Bare ``postgresql://`` URLs use psycopg 3 (the installed driver).

    Raises:
        DatabaseError: the URL does not parse, names a missing driver, or the database does not answer.
    """
    try:
        parsed = make_url(url) if isinstance(url, URL) else make_url(str(url).strip())
    except (ArgumentError, ValueError):
        raise DatabaseError(f"not a database URL: {redact(str(url))!r}") from None
    if parsed.drivername in {"postgres", "postgresql"}:
        parsed = parsed.set(drivername="postgresql+psycopg")
    file = parsed.database if parsed.get_backend_name() == "sqlite" else None
    if file and file != ":memory:" and not file.startswith("file:") and not Path(file).expanduser().exists():
        raise DatabaseError(f"no SQLite database at {file} (from {redact(parsed)})")
    options: dict[str, Any] = {}
    if parsed.get_backend_name() == "postgresql" and "connect_timeout" not in parsed.query:
        options["connect_args"] = {"connect_timeout": 10}
    try:
        engine = create_engine(parsed, **options)
    except (NoSuchModuleError, ImportError, ArgumentError, TypeError, ValueError) as exc:
        raise DatabaseError(f"cannot use the database URL {redact(parsed)}: {exc}") from None
    try:
        with engine.connect() as conn:
            conn.exec_driver_sql("SELECT 1")
    except DBAPIError as exc:
        engine.dispose()
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else type(exc).__name__
        if parsed.password:
            reason = reason.replace(str(parsed.password), "***")
        raise DatabaseError(f"cannot connect to the database at {redact(parsed)}: {reason}") from None
    return engine


@contextlib.contextmanager
def read_snapshot(engine: Engine) -> Iterator[Connection]:
    """A connection in one read transaction that sees one consistent state of every table.

    SQLite's WAL read transactions are snapshots already; PostgreSQL's default (read committed)
    would let steps written between two SELECTs appear for trials not listed yet.
    """
    with engine.connect() as conn:
        if engine.dialect.name == "postgresql":
            conn.execution_options(isolation_level="REPEATABLE READ")
        with conn.begin():
            yield conn


_TABLE_NAMES = ("study", "seat", "participant", "trial", "step", "prediction", "answer", "event")
_reflected: weakref.WeakKeyDictionary[Engine, dict[str | None, Schema]] = weakref.WeakKeyDictionary()


class Schema:
    """The study database's tables, reflected from the database (cached per engine and schema)."""

    def __init__(self, tables: Mapping[str, Table]) -> None:
        self.study, self.seat, self.participant = tables["study"], tables["seat"], tables["participant"]
        self.trial, self.step, self.prediction = tables["trial"], tables["step"], tables["prediction"]
        self.answer, self.event = tables["answer"], tables["event"]

    @classmethod
    def of(cls, conn: Connection) -> Schema:
        """The schema seen by ``conn``.

        Raises:
            DatabaseError: a table of the platform is missing (not a study database, or never migrated).
        """
        cache = _reflected.setdefault(conn.engine, {})
        key = conn.exec_driver_sql("SELECT current_schema()").scalar() if conn.dialect.name == "postgresql" else None
        if key not in cache:
            missing = sorted(set(_TABLE_NAMES) - set(inspect(conn).get_table_names()))
            if missing:
                raise DatabaseError(
                    f"{redact(conn.engine.url)} is not a study database (no table {', '.join(missing)}); "
                    "the platform creates its tables when it starts (ioda serve, ioda simulate-study)"
                )
            metadata = MetaData()
            metadata.reflect(bind=conn, only=_TABLE_NAMES)
            cache[key] = cls(metadata.tables)
        return cache[key]


def find_study(conn: Connection, slug: str, aliases: Sequence[str] = ()) -> Row[Any]:
    """The ``study`` row of ``slug``, else of the first of ``aliases`` that is there (e.g. the slug that a
    shipped study file of that name declares: ``demo`` for ``steering-demo``).

    Raises:
        LookupError: no study has any of those slugs; the message lists the ones there are.
    """
    study = Schema.of(conn).study
    for name in (slug, *aliases):
        row = conn.execute(select(study).where(study.c.slug == name)).first()
        if row is not None:
            return row
    known = conn.execute(select(study.c.slug).order_by(study.c.slug)).scalars().all()
    there = ", ".join(known) if known else "none"
    tried = f" or {', '.join(repr(a) for a in aliases)}" if aliases else ""
    raise LookupError(f"no study {slug!r}{tried} in {redact(conn.engine.url)} (studies there: {there})")
