"""``ioda bench-models`` (a small seeded Monte Carlo) and ``ioda power`` on the simulated pilot, as typed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from analysis.montecarlo import STRUCTURES, false_positive_rates
from analysis.simulation import Components, Design, simulate
from server.cli import main
from tests.analysis.conftest import SLUG, Simulated


def test_the_simulation_has_the_design_and_the_variances_asked_for() -> None:
    data = simulate(Design(layouts=3, per_layout=2), Components(0, 0, 0, 1.0), 12, np.random.default_rng(0))
    assert len(data) == 12 * 3 * 3 * 2 and (data.groupby(["participant_id", "condition"]).size() == 6).all()
    assert set(data.groupby("participant_id")["block"].apply(lambda b: tuple(sorted(set(b))))) == {(0, 1, 2)}
    assert data["y"].var() == pytest.approx(1.0, rel=0.15)
    binary = simulate(
        Design(outcome="binary", means={"ioda": 2.0}), Components(0, 0, 0, 0), 30, np.random.default_rng(1)
    )
    rates = binary.groupby("condition")["y"].mean()
    assert set(binary["y"]) <= {0.0, 1.0} and rates["ioda"] > 0.8 > 0.6 > rates["naive"]


def test_without_the_cell_term_the_condition_test_is_too_liberal() -> None:
    # a large participant × condition variance makes the difference plain in few replicates (seeded)
    result = false_positive_rates(12, 40, Components(0.5, 1.0, 0.1, 1.0), seed=1, structures=STRUCTURES[::3])
    old, new = (r["false_positive_rate"] for r in result["rates"])
    assert old >= 0.2 and new <= 0.1 and all(r["fitted"] == 40 for r in result["rates"])


def test_bench_models_as_typed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench-models", "--participants", "6", "--replicates", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["replicates"] == 3 and len(result["rates"]) == len(STRUCTURES)


def test_power_from_the_pilot_as_typed(
    simulated: Simulated, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if simulated.backend != "sqlite":
        pytest.skip("the pilot is read as by ioda analyze; the SQLite run covers the simulation")
    args = [
        "power",
        "--pilot",
        simulated.url,
        "--study",
        SLUG,
        "--n",
        "6,18",
        "--replicates",
        "30",
        "--out",
        str(tmp_path),
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "prediction_error: ioda − naive" in printed and f"wrote {tmp_path / 'power.png'}" in printed
    result = json.loads((tmp_path / "power.json").read_text())
    curves = {c["contrast"]: c for c in result["contrasts"]}
    vs_naive = curves["prediction_error: ioda − naive"]
    assert vs_naive["alpha_per_test"] == pytest.approx(0.025)  # alpha over the two primary contrasts
    small, large = (p["power"] for p in vs_naive["power"])
    assert vs_naive["pilot"]["effect"] < 0 and large >= 0.9 and large >= small  # a large planted effect
    assert [p["n"] for p in vs_naive["power"]] == [6, 18]
    assert result["not_simulated"] == ["prediction_error ~ success_rate (repeated-measures r, adjusted for condition)"]
    with Image.open(tmp_path / "power.png") as png:
        assert png.format == "PNG" and png.width >= 800
    assert main(args) == 0 and json.loads((tmp_path / "power.json").read_text()) == result  # seeded
    capsys.readouterr()


def test_power_without_a_plan_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.headless import simulate_study
    from tests.analysis.conftest import SHORT_STUDY

    url = f"sqlite:///{tmp_path}/noplan.sqlite3"
    text = SHORT_STUDY.read_text()
    simulate_study(url, text[: text.index("analysis:")] + text[text.index("consent:") :], 0)
    assert main(["power", "--pilot", url, "--study", SLUG, "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "declares no analysis plan" in err
