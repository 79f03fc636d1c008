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


def test_all_names_resolve() -> None:
    assert sorted(study.__all__) == sorted(set(study.__all__))
    for name in study.__all__:
        assert getattr(study, name) is not None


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
