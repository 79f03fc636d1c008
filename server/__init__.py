"""The served side of the IODA study platform: settings, database, and (later) the app and the viser adapter.

Names are re-exported lazily, so `import server.cli` does not pay for pydantic-settings or SQLAlchemy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from server.settings import Settings, SettingsError

__all__ = ["Settings", "SettingsError"]

_SOURCES = {"Settings": "server.settings", "SettingsError": "server.settings"}


def __getattr__(name: str) -> Any:
    if name in _SOURCES:
        return getattr(importlib.import_module(_SOURCES[name]), name)
    raise AttributeError(f"module 'server' has no attribute {name!r}")
