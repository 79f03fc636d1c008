"""The watering study headless, typed as a user types it, and served: ``ioda simulate-study`` and ``ioda analyze``
run it, and the platform serves it beside the demo study (its arm scene: ``tests/server/test_watering_scene.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from server.db.migrate import upgrade
from server.db.writer import RecordWriter
from server.platform import Platform, PlatformError
from tests.cli import ioda, one_line_error

WATERING = Path(__file__).resolve().parents[2] / "frontend_assets" / "studies" / "watering.yaml"
TEXT = WATERING.read_text()


def test_a_headless_watering_study_runs_and_is_analysed(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'watering.sqlite3'}"
    run = ioda("simulate-study", "--study", "watering", "--participants", "3", "--db", db, "--json")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["study"] == "watering-demo"
    out = tmp_path / "analysis"
    done = ioda("analyze", "--study", "watering", "--db", db, "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    measures = pd.read_csv(out / "measures.csv")
    assert {"water_per_pot_l", "pots_watered_rate", "spilled_l", "prediction_error"} <= set(measures.columns)
    assert set(measures["condition"]) == {"naive", "ioda", "always-project"}
    assert (measures["water_per_pot_l"] >= 0).all() and (measures["spilled_l"] >= 0).all()
    trials = pd.read_csv(out / "trial_measures.csv")
    assert {"water_per_pot_l", "spilled_l"} <= set(trials.columns)
    stats = json.loads((out / "stats.json").read_text())
    assert [c["measure"] for c in stats["planned"]["primary"]] == ["prediction_error", "prediction_error"]
    assert "water_per_pot_l" in [c["measure"] for c in stats["planned"]["secondary"]]
    assert "water_per_pot_l" in stats["within_subjects"]
    steps = pd.read_csv(out / "tables" / "steps.csv", nrows=3)
    assert {"tilt", "next_tilt", "user_action_tilt", "imagined_tilt"} <= set(steps.columns)
    assert (out / "figures" / "trajectories.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("task: plant-watering", "task: cooking", "task"),
        ("user_axes: [tilt]", "user_axes: [x]", "user_axes[0]"),
        ("[0.38, -0.08, 0.1], [0.38, 0.14, 0.1]", "[0.9, -0.08], [0.38, 0.14]", "teleop.trials[0].subgoals[0][0]"),
    ],
)
def test_a_study_that_does_not_fit_its_task_gets_one_line(tmp_path: Path, old: str, new: str, field: str) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(TEXT.replace(old, new))
    line = one_line_error(ioda("simulate-study", "--study", str(bad), "--participants", "1"))
    assert field in line


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("task: plant-watering", "task: cooking", "task"),
        ("user_axes: [tilt]", "user_axes: [y]", "user_axes[0]"),
        ("[0.38, -0.08, 0.1], [0.38, 0.14, 0.1]", "[0.9, -0.08], [0.38, 0.14]", "teleop.trials[0].subgoals[0][0]"),
    ],
)
def test_the_admin_api_answers_422_naming_the_field(
    client: TestClient, admin_headers: dict[str, str], old: str, new: str, field: str
) -> None:
    response = client.post(
        "/admin/studies", content=TEXT.replace(old, new), headers={**admin_headers, "Content-Type": "text/yaml"}
    )
    assert response.status_code == 422, response.text
    assert field in response.json()["detail"] and field in [p[0] for p in response.json()["problems"]]


def test_a_served_platform_takes_the_watering_study(engine: Engine, db_url: str) -> None:
    upgrade(db_url)
    writer = RecordWriter(engine)
    try:
        assert Platform(engine, writer, served=True).install_study(TEXT).definition.task == "plant-watering"
    finally:
        writer.close()


def test_a_task_without_a_renderer_is_still_refused_by_a_served_platform(
    engine: Engine, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from server.scene import tasks

    monkeypatch.delitem(tasks._RENDERERS, "plant-watering")
    upgrade(db_url)
    writer = RecordWriter(engine)
    try:
        with pytest.raises(PlatformError) as info:
            Platform(engine, writer, served=True).install_study(TEXT)
        assert info.value.status == 422 and "task 'plant-watering' has no scene renderer" in str(info.value)
        assert Platform(engine, writer).install_study(TEXT).definition.task == "plant-watering"
    finally:
        writer.close()
