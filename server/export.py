"""The study's export zip: the tidy tables of :mod:`analysis.tables` as CSV and Parquet, its YAML and a manifest.

One row per participant, trial, step, prediction, answer and event; vectors are expanded to one
column per component (``x, y, goal_x, goal_y`` for a state, ``<name>_x, <name>_y`` for an action),
timestamps are UTC. The tables are built by :mod:`analysis.tables` (one implementation, which the
offline analysis reads too); this module adds the server's session, the snapshot and the zip.

Example:
    >>> with platform.sessions() as s:
    ...     snapshot(s)
    ...     frames = tables(s, study_id)
"""

from __future__ import annotations

import datetime as dt
import json
import shutil
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from typing import IO, Any

import pandas as pd
from sqlalchemy.orm import Session

from analysis import files
from analysis import tables as tidy
from analysis.tables import COLUMNS, TABLES, Plans
from policies.tasks import task_named
from server.db.models import Study

__all__ = ["COLUMNS", "TABLES", "Plans", "export_study", "snapshot", "tables", "write_zip"]


def snapshot(session: Session) -> None:
    """Start a read transaction that sees one consistent state of every table.

    SQLite's WAL read transactions are snapshots already; PostgreSQL's default (read committed)
    would let steps written between two SELECTs appear for trials the export has not listed.
    """
    if session.get_bind().dialect.name == "postgresql":
        session.connection(execution_options={"isolation_level": "REPEATABLE READ"})


def tables(session: Session, study_id: int) -> dict[str, pd.DataFrame]:
    """Every tidy table of the study, in memory, keyed by the names in :data:`TABLES`.

    Raises:
        LookupError: there is no study ``study_id``.
    """
    return tidy.tables(session.connection(), study_id)


def write_zip(
    tables: Mapping[str, pd.DataFrame | Iterable[pd.DataFrame]],
    fileobj: IO[bytes],
    extra_files: Mapping[str, str | bytes] | None = None,
    *,
    manifest: Mapping[str, Any] | None = None,
) -> dict[str, int]:
    """Write each table as ``<name>.csv`` and ``<name>.parquet`` into a zip, plus ``extra_files``.

    A table may be one DataFrame or an iterable of chunks with the same columns. With ``manifest``, a
    ``manifest.json`` is written last, with the row counts and columns added to it.

    Returns:
        Table name -> rows written.
    """
    counts: dict[str, int] = {}
    columns: dict[str, list[str]] = {}
    with zipfile.ZipFile(fileobj, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, table in tables.items():
            # Parquet needs a seekable file, a zip entry is a stream: spool it, then copy it in.
            with tempfile.SpooledTemporaryFile(max_size=64 << 20) as spool:
                with zf.open(f"{name}.csv", "w", force_zip64=True) as raw:
                    counts[name], columns[name] = files.write_table(name, table, raw, spool)  # type: ignore[arg-type]
                spool.seek(0)
                with zf.open(f"{name}.parquet", "w", force_zip64=True) as out:
                    shutil.copyfileobj(spool, out, 1 << 20)
        for path, content in (extra_files or {}).items():
            zf.writestr(path, content)
        if manifest is not None:
            body = {**manifest, "row_counts": counts, "columns": columns}
            zf.writestr("manifest.json", json.dumps(body, indent=2, default=str))
    return counts


def versions() -> dict[str, str]:
    """Versions of the software that produced an export."""
    return files.versions(("ioda-study", "numpy", "pandas", "pyarrow", "sqlalchemy", "pydantic", "fastapi"))


def export_study(session: Session, study_id: int, fileobj: IO[bytes], *, chunk_size: int = 20_000) -> dict[str, int]:
    """Write the study's export zip (tables, ``study.yaml``, ``manifest.json``) to ``fileobj``.

    Call :func:`snapshot` on a fresh session first, so the tables agree with one another.

    Returns:
        Table name -> rows written.
    """
    study = session.get(Study, study_id)
    if study is None:
        raise LookupError(f"no study with id {study_id}")
    task = task_named(Plans(study.definition_yaml).task)
    manifest = {
        "exported_at": dt.datetime.now(dt.UTC).isoformat(),
        "study": {"slug": study.slug, "title": study.title, "sha256": study.definition_sha256},
        "database": session.get_bind().dialect.name,
        "software": versions(),
        "units": "metres on the task plane; times in UTC; sim_time in seconds from the trial's start",
        "task": task.name,
        "state_components": list(task.state_names),
        "action_axes": list(task.axis_names),
    }
    frames = tidy.frames(session.connection(), study_id, chunk_size)
    ordered = {name: frames[name] for name in TABLES}
    return write_zip(ordered, fileobj, {"study.yaml": study.definition_yaml}, manifest=manifest)
