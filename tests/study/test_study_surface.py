"""The package surface: public names re-exported, and nothing framework-shaped imported."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import study
from study.definition import StudyDefinitionError, load_study

FORBIDDEN = ("fastapi", "sqlalchemy", "viser", "uvicorn", "torch", "gymnasium", "policies", "server")


def test_the_surface_re_exports_the_study_modules_own_names() -> None:
    """Each public name is listed once and is the very object its study module defines (no stale alias)."""
    assert len(study.__all__) == len(set(study.__all__))
    modules = [vars(sys.modules[m]) for m in ("study.definition", "study.design", "study.plan")]
    for name in study.__all__:
        homes = [m for m in modules if name in m]
        assert homes, f"{name} is not defined by any study module"
        assert all(m[name] is getattr(study, name) for m in homes), name


def test_import_is_framework_free() -> None:
    code = "import json, sys, study; print(json.dumps(sorted(sys.modules)))"
    root = str(Path(study.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    roots = {name.split(".")[0] for name in json.loads(out)}
    assert not roots & set(FORBIDDEN)


@pytest.mark.parametrize("text", ["slug: a.yaml", "title: notes.yml"])
def test_one_line_yaml_is_not_taken_for_a_path(text: str) -> None:
    with pytest.raises(StudyDefinitionError) as info:
        load_study(text)
    assert "<file>" not in str(info.value)
