"""Files loaded into the console for replay: export zips and database backups, in ``IODA_CONSOLE_DIR/imports``.

A browser uploads in chunks (each well below the app's body limit); a file copied into the folder by hand (``scp``)
is listed too. The platform's own database is the source ``db``; a file is the source of its name.
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.database import DatabaseError, open_database
from analysis.exported import ExportError, read_export
from server.console.logs import TrialLog, db_trial, db_trials, export_trial, export_trials
from server.platform import Platform, PlatformError
from server.settings import Settings
from study.definition import StudyDefinitionError, load_study
from study.task import StudyTask

OWN = "db"
"""The source name of the platform's own database."""
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,120}\.(zip|sqlite3|sqlite|db)$")
CHUNK_BYTES = 512 * 1024
"""An upload's chunk: far below the app's 1 MB body limit."""
MAX_FILE_BYTES = 4 << 30


@dataclass(frozen=True)
class ImportFile:
    name: str
    size: int

    @property
    def kind(self) -> str:
        return "export" if self.name.endswith(".zip") else "database"


@lru_cache(maxsize=2)
def _export(path: Path, mtime: float) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    return read_export(path)


@lru_cache(maxsize=4)
def _threshold(variant: str, axes: tuple[str, ...], step: float) -> float:
    return float(StudyTask.load(variant, axes, step).bundle.svdd.threshold)


class Imports:
    def __init__(self, platform: Platform, settings: Settings) -> None:
        self.platform = platform
        self.folder = Path(settings.console_dir) / "imports"
        self._lock = threading.Lock()

    def path(self, name: str) -> Path:
        """The file ``name`` of the folder; PlatformError 404 for anything else (no path ever leaves it)."""
        if not NAME.match(name) or not (self.folder / name).is_file():
            raise PlatformError(f"no file {name!r} loaded into the console", 404)
        return self.folder / name

    def files(self) -> list[ImportFile]:
        if not self.folder.is_dir():
            return []
        return [ImportFile(p.name, p.stat().st_size) for p in sorted(self.folder.iterdir()) if NAME.match(p.name)]

    def receive(self, name: str, offset: int, chunk: bytes, last: bool) -> int:
        """Write an upload's chunk at ``offset`` (in order, from 0); the file appears when the last one is in."""
        if not NAME.match(name):
            raise PlatformError(
                "name the file like steering-demo-export.zip or backup.sqlite3 (letters, digits, . _ -)", 422
            )
        if len(chunk) > CHUNK_BYTES or offset + len(chunk) > MAX_FILE_BYTES:
            raise PlatformError(f"send the file in chunks of at most {CHUNK_BYTES} bytes", 413)
        self.folder.mkdir(parents=True, exist_ok=True)
        partial = self.folder / f".{name}.partial"
        with self._lock:
            have = partial.stat().st_size if partial.exists() else 0
            if offset == 0:
                have = 0
                partial.write_bytes(b"")
            if offset != have:
                raise PlatformError(f"expected the chunk at byte {have}, got {offset}; start the upload again", 409)
            with partial.open("ab") as out:
                out.write(chunk)
            if last:
                partial.replace(self.folder / name)
            return have + len(chunk)

    def remove(self, name: str) -> None:
        self.path(name).unlink()

    # -- trials ---------------------------------------------------------------------------------------
    def _database(self, source: str):  # type: ignore[no-untyped-def]
        if source == OWN:
            return self.platform.engine
        try:
            return open_database(f"sqlite:///{self.path(source)}")
        except DatabaseError as exc:
            raise PlatformError(str(exc), 422) from None

    def trials(self, source: str) -> tuple[str, list[dict[str, Any]]]:
        """What a source is (one line) and every trial in it."""
        if source.endswith(".zip"):
            study, frames = self._read_export(source)
            return f"export of study {study['slug']!r} ({study.get('exported_at')})", export_trials(
                frames, study["slug"]
            )
        engine = self._database(source)
        try:
            with engine.connect() as conn:
                rows = db_trials(conn)
        except DatabaseError as exc:
            raise PlatformError(str(exc), 422) from None
        finally:
            if source != OWN:
                engine.dispose()
        return ("the platform's database" if source == OWN else f"database backup {source}"), rows

    def _read_export(self, source: str) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
        path = self.path(source)
        try:
            return _export(path, path.stat().st_mtime)
        except ExportError as exc:
            raise PlatformError(str(exc), 422) from None

    def trial(self, source: str, trial_id: int) -> TrialLog | None:
        """One trial of a source, with its steps; None if the source has no such trial (or is gone)."""
        try:
            if source.endswith(".zip"):
                study, frames = self._read_export(source)
                return export_trial(frames, study["definition_yaml"], trial_id)
            engine = self._database(source)
            try:
                with engine.connect() as conn:
                    return db_trial(conn, trial_id)
            finally:
                if source != OWN:
                    engine.dispose()
        except (PlatformError, DatabaseError):
            return None

    @staticmethod
    def threshold(log: TrialLog) -> float | None:
        """The OOD threshold of the trial's study (its policy's Deep SVDD), if its definition still reads."""
        try:
            d = load_study(log.study_yaml)
        except StudyDefinitionError:
            return None
        return _threshold(d.policy_variant, tuple(d.user_axes), d.step_length)
