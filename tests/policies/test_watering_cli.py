"""The plant-watering pipeline typed as a user types it: simulate, bench and the figure, with their bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.cli import ioda, one_line_error


def test_simulate_a_task_prints_its_own_measures() -> None:
    proc = ioda(
        "simulate", "--task", "plant-watering", "--condition", "ioda", "--variant", "spill-stop",
        "--episodes", "6", "--pots", "2", "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["episodes"] == 6 and len(out["water_by_pot_l"]) == 2
    assert {"success_rate", "water_per_pot_l", "pots_watered_rate", "spilled_l", "time_to_complete_s"} <= set(out)
    assert {"expectation_error", "expectation_error_independent"} <= set(out)
    text = ioda("simulate", "--task", "plant-watering", "--condition", "naive", "--variant", "upright-only",
                "--episodes", "3")
    assert text.returncode == 0 and "spilled_l" in text.stdout and "water_per_pot_l" in text.stdout


def test_bench_a_task_at_its_shipped_d() -> None:
    proc = ioda("bench", "--task", "plant-watering", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["task"] == "plant-watering" and out["history_states"] > 10_000
    assert out["ioda_step_us_p50"] > 0 and out["speedup"] > 1 and out["batched_steps_per_s"] > 0


def test_the_watering_figure_writes_its_png_and_json(tmp_path: Path) -> None:
    proc = ioda("figure", "--task", "plant-watering", "--out", str(tmp_path), "--episodes", "4", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out == json.loads((tmp_path / "watering.json").read_text())
    assert (tmp_path / "watering.png").stat().st_size > 20_000
    for key in ("ioda", "naive_spill_stop", "naive_upright_only", "ioda_upright_only", "ioda_along"):
        entry = out[key]
        assert entry["episodes"] == 4 and len(entry["water_by_pot_l"]) == 2 and "spilled_l" in entry
    # The paper's story, for the user who pours along the way: the spill-stop policy stops while the can pours, so
    # everything lands on the first pot; IODA carries the can on.
    sally = out["naive_spill_stop_along"]
    assert sally["success_rate"] == 0 and sally["water_by_pot_l"][1] == 0 < sally["water_by_pot_l"][0]
    assert out["ioda_along"]["success_rate"] > 0 and out["ioda_along"]["water_by_pot_l"][1] > 0.1
    text = ioda("figure", "--task", "plant-watering", "--out", str(tmp_path / "again"), "--episodes", "2")
    assert text.returncode == 0 and "water per pot" in text.stdout and "watering.png" in text.stdout


def test_the_goal_navigation_figure_is_figure1(tmp_path: Path) -> None:
    proc = ioda("figure", "--task", "goal-nav-2d", "--out", str(tmp_path), "--episodes", "2", "--policy-seeds", "0")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "figure1.png").exists() and "naive_return_first" in proc.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("simulate", "--task", "plant-watering", "--condition", "ioda", "--variant", "exit-penalty"),
         "not a variant of plant-watering"),
        (("simulate", "--condition", "ioda", "--variant", "spill-stop", "--beyond", "0.2", "0.4"),
         "--beyond does not apply to the task plant-watering"),
        (("simulate", "--condition", "ioda", "--variant", "exit-penalty", "--pots", "2"), "--pots does not apply"),
        (("figure", "--task", "cooking"), "invalid choice: 'cooking'"),
        (("bench", "--task", "plant-watering", "--variant", "return-first"), "not a variant of plant-watering"),
        (("rollouts", "--task", "plant-watering", "--variant", "exit-penalty"), "not a variant of plant-watering"),
    ],
)
def test_bad_arguments_get_one_line(args: tuple[str, ...], needle: str) -> None:
    assert needle in one_line_error(ioda(*args))
