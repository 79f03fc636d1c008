"""Migrations: the migrated schema is exactly the models' metadata, on SQLite and PostgreSQL."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Column, Integer, MetaData, inspect

from server.db.engine import DatabaseUrlError, make_engine
from server.db.migrate import current_revision, downgrade, head_revision, upgrade
from server.db.models import Base

REPO = Path(__file__).resolve().parents[2]
MIGRATIONS = REPO / "server" / "db" / "migrations" / "versions"
TABLES = {"study", "seat", "participant", "trial", "step", "prediction", "answer", "event"}


def _diffs(url: str, metadata: MetaData) -> list[object]:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            context = MigrationContext.configure(conn, opts={"compare_type": True, "compare_server_default": True})
            return list(compare_metadata(context, metadata))
    finally:
        engine.dispose()


def test_migrated_schema_equals_models(db_url: str) -> None:
    upgrade(db_url)
    assert _diffs(db_url, Base.metadata) == []
    engine = make_engine(db_url)
    assert set(inspect(engine).get_table_names()) == TABLES | {"alembic_version"}
    engine.dispose()


def test_comparison_would_catch_drift(db_url: str) -> None:
    """Guard against a vacuous comparison: a model change without a revision shows up as a diff."""
    upgrade(db_url)
    drifted = MetaData(naming_convention=Base.metadata.naming_convention)
    for table in Base.metadata.tables.values():
        table.to_metadata(drifted)
    drifted.tables["trial"].append_column(Column("extra", Integer, nullable=True))
    assert any(diff[0] == "add_column" for diff in _diffs(db_url, drifted))  # type: ignore[index]


def test_upgrade_is_idempotent_and_reversible(db_url: str) -> None:
    assert current_revision(db_url) is None
    upgrade(db_url)
    upgrade(db_url)  # every start calls it
    assert current_revision(db_url) == head_revision() == sorted(p.name[:4] for p in MIGRATIONS.glob("0*.py"))[-1]
    downgrade(db_url, revision="base")
    engine = make_engine(db_url)
    assert set(inspect(engine).get_table_names()) == {"alembic_version"}
    engine.dispose()
    upgrade(db_url)
    assert _diffs(db_url, Base.metadata) == []


def test_instances_starting_at_once_migrate_once(db_url: str) -> None:
    """Three app processes run `upgrade` on one empty database at the same moment (advisory lock / BEGIN IMMEDIATE)."""
    code = "import sys; from server.db.migrate import upgrade; upgrade(sys.argv[1])"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code, db_url], env=env, stderr=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    failures = [err for proc in procs if (err := proc.communicate(timeout=120)[1]) and proc.returncode]
    assert not failures, failures
    assert current_revision(db_url) == head_revision()
    assert _diffs(db_url, Base.metadata) == []


def test_an_sqlite_upgrade_commits_once_so_no_other_process_sees_a_revision_in_between(tmp_path: Path) -> None:
    """Alembic commits after each migration on SQLite; a process starting in between used to re-run one."""
    path = tmp_path / "ioda.sqlite3"
    url = f"sqlite:///{path}"
    make_engine(url).dispose()  # the file exists, in WAL mode, so a reader sees each commit as it lands
    seen: set[str | None] = set()
    done = threading.Event()

    def watch() -> None:
        probe = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        try:
            while not done.is_set():
                try:
                    seen.add(probe.execute("SELECT version_num FROM alembic_version").fetchone()[0])
                except (sqlite3.OperationalError, TypeError):
                    seen.add(None)  # no table yet, or no row yet
        finally:
            probe.close()

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        upgrade(url)
    finally:
        done.set()
        watcher.join(timeout=30)
    assert seen <= {None, head_revision()}, f"revisions committed on the way: {sorted(map(str, seen))}"


def test_upgrade_in_threads_is_serialised(db_url: str) -> None:
    """Alembic's context is process-global; concurrent calls in one process must queue, not crash."""
    errors: list[BaseException] = []

    def start() -> None:
        try:
            upgrade(db_url)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=start) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not errors, errors
    assert current_revision(db_url) == head_revision()


def test_alembic_cli_reads_database_url(tmp_path: Path) -> None:
    """The command an operator types, from any directory, with DATABASE_URL in the environment."""
    url = f"sqlite:///{tmp_path}/cli.sqlite3"
    env = {**os.environ, "DATABASE_URL": url, "PYTHONPATH": str(REPO)}
    ini = REPO / "server" / "db" / "alembic.ini"
    result = subprocess.run(
        [sys.executable, "-m", "alembic", "-c", str(ini), "upgrade", "head"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert current_revision(url) == head_revision()


def test_upgrade_of_unreachable_database_is_a_clear_error() -> None:
    with pytest.raises(DatabaseUrlError, match="DATABASE_URL"):
        upgrade("postgresql+psycopg://user:pw@127.0.0.1:1/db")
