"""A third task defined here in the tests (``crane_task.py``) goes through the whole pipeline, typed as a user types
it, with nothing of it in ``policies/``, ``study/``, ``server/`` or ``analysis/``: trained, its D recorded and its
detector fitted, a headless study of it run into a database, and that study analysed."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from tests.cli import ROOT, ioda, one_line_error

HERE = Path(__file__).resolve().parent
STUDY = HERE / "crane-study.yaml"


@pytest.fixture(scope="module")
def plugged(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The environment that plugs the crane in, with its artefacts trained on a tiny budget."""
    root = tmp_path_factory.mktemp("crane")
    env = {"IODA_TASKS": "tests.plugin.crane_task", "PYTHONPATH": str(ROOT), "IODA_ARTEFACTS": str(root / "art")}
    for args in (
        ("train", "--variant", "crane-plain", "--timesteps", "300"),
        ("rollouts", "--task", "crane", "--episodes", "20"),
        ("fit-ood", "--task", "crane", "--epochs", "2"),
    ):
        proc = ioda(*args, env=env)
        assert proc.returncode == 0, proc.stderr
    return env | {"DB": f"sqlite:///{root / 'crane.sqlite3'}", "OUT": str(root / "analysis")}


def test_a_headless_study_of_the_plugged_task_runs_and_is_analysed(plugged: dict[str, str]) -> None:
    args = ("simulate-study", "--study", str(STUDY), "--participants", "2", "--db", plugged["DB"], "--json")
    run = ioda(*args, env=plugged)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["participants"] == 2
    out = Path(plugged["OUT"])
    done = ioda("analyze", "--study", str(STUDY), "--db", plugged["DB"], "--out", str(out), "--json", env=plugged)
    assert done.returncode == 0, done.stderr
    steps = pd.read_csv(out / "tables" / "steps.csv", nrows=5)
    assert {"hook", "next_hook", "user_action_hook", "imagined_hook"} <= set(steps.columns)  # the task's own state
    measures = pd.read_csv(out / "measures.csv")
    assert set(measures["condition"]) == {"naive", "ioda"} and "hook_down_share" in measures.columns
    stats = json.loads((out / "stats.json").read_text())
    planned = [c["measure"] for c in stats["planned"]["secondary"]]
    assert planned == ["hook_down_share"]  # the plan's contrast on the task's own measure
    assert "hook_down_share" in (out / "codebook.csv").read_text()


def test_the_plugged_task_has_no_renderer_so_it_is_not_served(plugged: dict[str, str]) -> None:
    line = one_line_error(ioda("serve", "--study", str(STUDY), "--dev", env=plugged))
    assert "task 'crane' has no scene renderer" in line and "simulate-study" in line


def test_simulate_runs_the_plugged_task(plugged: dict[str, str]) -> None:
    proc = ioda("simulate", "--task", "crane", "--variant", "crane-plain", "--condition", "ioda", "--episodes", "3",
                "--json", env=plugged)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["episodes"] == 3


def test_a_module_that_does_not_satisfy_the_interface_fails_with_one_line() -> None:
    env = {"IODA_TASKS": "tests.plugin.broken_task", "PYTHONPATH": str(ROOT)}
    line = one_line_error(ioda("simulate", "--condition", "ioda", "--variant", "exit-penalty", env=env))
    assert "does not satisfy the task interface" in line and "missing env_id" in line and "success_step" in line
