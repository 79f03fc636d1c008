"""The server packages re-export their public names, lazily."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("package", ["server", "server.db"])
def test_every_exported_name_resolves(package: str) -> None:
    module = importlib.import_module(package)
    for name in module.__all__:  # the lazy re-export gives the defining module's own object
        value = getattr(module, name)
        home = sys.modules[getattr(value, "__module__", package)]
        assert home.__name__.startswith(package) and vars(home).get(name, value) is value, name
    with pytest.raises(AttributeError):
        module.no_such_name  # noqa: B018


def test_importing_the_packages_is_cheap() -> None:
    """`ioda simulate` imports server.cli; that must not drag in SQLAlchemy, Alembic or pydantic-settings."""
    code = (
        "import sys, server, server.db\n"
        "heavy = {'sqlalchemy', 'alembic', 'pydantic_settings'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
