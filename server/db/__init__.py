"""The study database: typed models, engines and sessions, migrations, CRUD helpers and the batched step writer.

Names are re-exported lazily, so importing one submodule (say `server.db.models` in `analysis/`) does not import
Alembic or start anything.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from server.db.engine import DatabaseUrlError, begin_write, make_engine, session_factory
    from server.db.migrate import upgrade
    from server.db.models import Answer, Base, Event, Participant, Prediction, Seat, Step, Study, Trial
    from server.db.writer import RecordWriter, StepRecord, WriterStats

__all__ = [
    "Answer",
    "Base",
    "DatabaseUrlError",
    "Event",
    "Participant",
    "Prediction",
    "RecordWriter",
    "Seat",
    "Step",
    "StepRecord",
    "Study",
    "Trial",
    "WriterStats",
    "begin_write",
    "make_engine",
    "session_factory",
    "upgrade",
]

_SOURCES = {
    **dict.fromkeys(["DatabaseUrlError", "begin_write", "make_engine", "session_factory"], "server.db.engine"),
    "upgrade": "server.db.migrate",
    **dict.fromkeys(
        ["Answer", "Base", "Event", "Participant", "Prediction", "Seat", "Step", "Study", "Trial"], "server.db.models"
    ),
    **dict.fromkeys(["RecordWriter", "StepRecord", "WriterStats"], "server.db.writer"),
}


def __getattr__(name: str) -> Any:
    if name in _SOURCES:
        return getattr(importlib.import_module(_SOURCES[name]), name)
    raise AttributeError(f"module 'server.db' has no attribute {name!r}")
