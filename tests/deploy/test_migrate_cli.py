"""``ioda migrate`` (the upgrade step of the README's Operations) typed as a user types it."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from server.db.migrate import head_revision
from tests.cli import ioda, one_line_error


def test_migrate_brings_a_database_to_head_and_is_idempotent(db_url: str) -> None:
    first = ioda("migrate", "--db", db_url, "--json")
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout) | {"database": None} == {
        "database": None,
        "from": "empty",
        "to": head_revision(),
        "head": head_revision(),
    }
    again = ioda("migrate", "--db", db_url, "--json")
    assert again.returncode == 0 and json.loads(again.stdout)["from"] == head_revision()


def test_migrate_bad_input_is_one_line(tmp_path: Path) -> None:
    assert "not a valid database URL" in one_line_error(ioda("migrate", "--db", "not-a-url"))
    assert "cannot connect" in one_line_error(ioda("migrate", "--db", "postgresql://nobody@127.0.0.1:1/x"))
    newer = tmp_path / "newer.sqlite3"
    assert ioda("migrate", "--db", f"sqlite:///{newer}").returncode == 0
    with sqlite3.connect(newer) as conn:  # as if a later release had migrated it further
        conn.execute("UPDATE alembic_version SET version_num = 'ffffffffffff'")
    assert "newer than this version" in one_line_error(ioda("migrate", "--db", f"sqlite:///{newer}"))
