"""Engines: SQLite pragmas and transactions, PostgreSQL pooling, and clear errors for bad or unreachable URLs."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import text

from server.db.engine import DatabaseUrlError, make_engine, normalise_url, safe_url

PASSWORD = "s3cr3t-pw-x"


def test_sqlite_file_gets_wal_busy_timeout_and_foreign_keys(tmp_path: Path) -> None:
    path = tmp_path / "nested" / "dir" / "db.sqlite3"  # the default URL points into ./var, which may not exist
    engine = make_engine(f"sqlite:///{path}")
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 5000
    engine.dispose()
    assert path.exists()


def test_sqlite_savepoint_and_rollback_are_real(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path}/db.sqlite3")
    with engine.begin() as conn:
        conn.exec_driver_sql("CREATE TABLE t (x INTEGER)")
    with engine.connect() as conn:
        with conn.begin():
            conn.execute(text("INSERT INTO t VALUES (1)"))
            nested = conn.begin_nested()
            conn.execute(text("INSERT INTO t VALUES (2)"))
            nested.rollback()
        with conn.begin() as outer:
            conn.execute(text("INSERT INTO t VALUES (3)"))
            outer.rollback()
        assert conn.execute(text("SELECT x FROM t")).scalars().all() == [1]
    engine.dispose()


@pytest.mark.postgres
def test_postgresql_engine_pings_its_pool(postgres_url: str) -> None:
    engine = make_engine(postgres_url)
    assert engine.dialect.driver == "psycopg"
    assert engine.pool._pre_ping
    engine.dispose()


@pytest.mark.parametrize(
    "url",
    [
        "not a url at all",
        f"postgresql+psycopg://user:{PASSWORD}@host:notaport/db",
        f"nosuchdialect://user:{PASSWORD}@host/db",
        "",
    ],
)
def test_malformed_url_is_a_clear_error(url: str) -> None:
    with pytest.raises(DatabaseUrlError, match="DATABASE_URL") as info:
        make_engine(url)
    assert PASSWORD not in str(info.value)
    assert info.value.__cause__ is None and info.value.__suppress_context__  # no chained traceback to print


def test_unreachable_database_is_a_clear_error() -> None:
    with pytest.raises(DatabaseUrlError, match="cannot connect to the database at DATABASE_URL=") as info:
        make_engine(f"postgresql+psycopg://user:{PASSWORD}@127.0.0.1:1/db", connect_timeout_s=2)
    assert PASSWORD not in str(info.value)
    assert "***" in str(info.value)
    assert info.value.__suppress_context__


def test_unopenable_sqlite_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "a-directory").mkdir()
    with pytest.raises(DatabaseUrlError, match="cannot connect"):
        make_engine(f"sqlite:///{tmp_path}/a-directory")


def test_bare_postgres_schemes_use_psycopg3() -> None:
    for scheme in ("postgres", "postgresql"):
        assert normalise_url(f"{scheme}://u@h/db").drivername == "postgresql+psycopg"
    assert normalise_url("postgresql+psycopg://u@h/db").drivername == "postgresql+psycopg"


def test_safe_url_masks_passwords() -> None:
    assert PASSWORD not in safe_url(f"postgresql://u:{PASSWORD}@h/db")
    assert PASSWORD not in safe_url(normalise_url(f"postgresql://u:{PASSWORD}@h/db"))
