"""Every artefact command typed as a user would, on a throw-away artefact folder, and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from policies.artefacts import ARTEFACTS_DIR, Manifest
from policies.history import History
from tests.cli import ioda, one_line_error


@pytest.fixture(scope="module")
def tiny_artefacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """train (seeds 0 and 1) → rollouts → fit-ood on a tiny budget, into a private folder."""
    root = tmp_path_factory.mktemp("artefacts")
    env = {"IODA_ARTEFACTS": str(root)}
    for args in (
        ("train", "--variant", "exit-penalty", "--timesteps", "300", "--json"),
        ("train", "--variant", "exit-penalty", "--timesteps", "300", "--seed", "1"),
        ("rollouts", "--variant", "exit-penalty", "--episodes", "20"),
        ("fit-ood", "--variant", "exit-penalty", "--epochs", "2"),
    ):
        proc = ioda(*args, env=env)
        assert proc.returncode == 0, proc.stderr
    return root


def test_pipeline_commands_fill_the_manifest(tiny_artefacts: Path) -> None:
    entry = Manifest(tiny_artefacts).data["variants"]["exit-penalty"]
    assert entry["policy"]["seed"] == 0 and entry["policy"]["hyperparameters"]["timesteps"] == 300
    assert set(entry["policy"]["libraries"]) >= {"stable-baselines3", "torch", "gymnasium", "numpy"}
    assert entry["history"]["episodes"] == 20
    assert entry["detector"]["quantile"] == 0.99 and "knn_threshold" in entry["detector"]
    assert set(entry["detector"]["knn_thresholds"]) == {"raw-l1", "goal-relative"}
    assert entry["history"]["failed_episodes"] == 20 - int(
        History.load(tiny_artefacts / "exit-penalty" / "history.npz").reached_goal().sum()
    )
    # Every command went through every trained seed; seed 1's files sit in its own folder.
    seed1 = entry["seeds"]["1"]
    assert seed1["policy"]["seed"] == 1 and seed1["policy"]["file"] == "exit-penalty/seed-1/policy.zip"
    assert seed1["history"]["policy_sha256"] == seed1["policy"]["sha256"] != entry["policy"]["sha256"]
    assert seed1["detector"]["history_sha256"] == seed1["history"]["sha256"]
    assert (tiny_artefacts / "exit-penalty" / "seed-1" / "deep_svdd.npz").exists()


def test_simulate_prints_the_measures_as_json(tiny_artefacts: Path) -> None:
    proc = ioda(
        "simulate",
        "--condition",
        "ioda",
        "--variant",
        "exit-penalty",
        "--episodes",
        "5",
        "--seed",
        "3",
        "--json",
        env={"IODA_ARTEFACTS": str(tiny_artefacts)},
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["episodes"] == 5
    assert {"success_rate", "time_to_complete_s", "path_length", "expectation_error"} <= set(out)
    assert {"expectation_error_independent", "ci95", "failures"} <= set(out)
    assert out["seeds"] == [0, 1] and set(out["per_seed"]) == {"0", "1"}  # default: every shipped seed
    rates = [out["per_seed"][s]["success_rate"] for s in ("0", "1")]
    assert out["success_rate"] == pytest.approx(sum(rates) / 2)


@pytest.mark.parametrize("condition", ["ioda-mean", "ioda-follow"])
def test_simulate_runs_the_variants_on_chosen_seeds_and_projections(tiny_artefacts: Path, condition: str) -> None:
    args = ("simulate", "--condition", condition, "--variant", "exit-penalty", "--episodes", "3")
    env = {"IODA_ARTEFACTS": str(tiny_artefacts)}
    proc = ioda(*args, "--policy-seeds", "1", "--projection", "raw-l1", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["seeds"] == [1] and out["projection"] == "raw-l1" and out["condition"] == condition
    text = ioda(*args, env=env)
    assert text.returncode == 0 and "across seeds [95% CI]" in text.stdout and "seed 1" in text.stdout
    line = one_line_error(ioda(*args, "--policy-seeds", "0,7", env=env))
    assert "no policy seed 7" in line and "shipped: 0, 1" in line


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_corrupt_artefact_is_named(tiny_artefacts: Path, tmp_path: Path) -> None:
    root = _copy(tiny_artefacts, tmp_path / "a")
    hist = root / "exit-penalty" / "history.npz"
    hist.write_bytes(hist.read_bytes()[:-10] + b"0123456789")
    line = one_line_error(
        ioda("simulate", "--condition", "ioda", "--variant", "exit-penalty", env={"IODA_ARTEFACTS": str(root)})
    )
    assert "corrupt artefact" in line and "history.npz" in line and "sha256" in line


def test_missing_artefact_is_named(tiny_artefacts: Path, tmp_path: Path) -> None:
    root = _copy(tiny_artefacts, tmp_path / "a")
    (root / "exit-penalty" / "deep_svdd.npz").unlink()
    line = one_line_error(
        ioda("simulate", "--condition", "naive", "--variant", "exit-penalty", env={"IODA_ARTEFACTS": str(root)})
    )
    assert "missing artefact" in line and "ioda fit-ood --variant exit-penalty" in line
    line = one_line_error(
        ioda("simulate", "--condition", "naive", "--variant", "return-first", env={"IODA_ARTEFACTS": str(root)})
    )
    assert "no policy for variant 'return-first'" in line


def test_history_of_the_wrong_state_dimension_is_named(tiny_artefacts: Path, tmp_path: Path) -> None:
    root = _copy(tiny_artefacts, tmp_path / "a")
    h = History.load(root / "exit-penalty" / "history.npz")
    History(h.states[:, :3], h.actions, h.next_states[:, :3], h.episode).save(root / "exit-penalty" / "history.npz")
    Manifest(root).record("exit-penalty", "history", {"episodes": 20})
    line = one_line_error(
        ioda("simulate", "--condition", "ioda", "--variant", "exit-penalty", env={"IODA_ARTEFACTS": str(root)})
    )
    assert "history" in line and "state dimension 3" in line and "policy 4" in line


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("simulate", "--condition", "telepathy", "--variant", "exit-penalty"), "invalid choice: 'telepathy'"),
        (("simulate", "--condition", "ioda", "--variant", "sideways"), "invalid choice: 'sideways'"),
        (("train", "--variant", "sideways"), "invalid choice: 'sideways'"),
        (("simulate", "--condition", "ioda", "--variant", "exit-penalty", "--episodes", "0"), "positive integer"),
        (("bench", "--variant", "nope"), "invalid choice: 'nope'"),
        (("simulate", "--condition", "ioda", "--variant", "exit-penalty", "--projection", "l7"), "invalid choice"),
        (("simulate", "--condition", "ioda", "--variant", "exit-penalty", "--policy-seeds", "one"), "policy seeds"),
        (("figure1", "--policy-seeds", "-3"), "policy seeds"),
        (("rollouts", "--policy-seeds", "99"), "no policy seed 99"),
        (("train", "--variant", "exit-penalty", "--seed", "-1"), "cannot be negative"),
    ],
)
def test_bad_arguments_get_one_line_and_exit_2(args: tuple[str, ...], needle: str) -> None:
    assert needle in one_line_error(ioda(*args))


def test_figure1_json_prints_json_and_writes_both_files(tmp_path: Path) -> None:
    proc = ioda("figure1", "--out", str(tmp_path), "--episodes", "4", "--policy-seeds", "0", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out == json.loads((tmp_path / "figure1.json").read_text())
    assert (tmp_path / "figure1.png").stat().st_size > 10_000
    for key in ("ioda", "naive_exit_penalty", "naive_return_first"):  # the keys it always had, plus per_seed
        assert out[key]["episodes"] == 4 and out[key]["per_seed"]["0"]["success_rate"] == out[key]["success_rate"]
    assert len({tuple(row["beyond"]) for row in out["grid"]}) == 4
    assert {row["condition"] for row in out["grid"]} == {"naive", "ioda", "ioda-mean", "ioda-follow"}
    assert out["config"]["policy_seeds"] == [0]


def test_shipped_manifest_records_what_the_issue_asks() -> None:
    manifest = Manifest(ARTEFACTS_DIR)
    for variant in ("exit-penalty", "return-first"):
        policy = manifest.entry(variant, "policy")
        assert policy["autonomous_success_rate"] >= 0.99 and policy["heldout_episodes"] == 1000
        assert policy["train_seconds"] <= 600
        for kind in ("policy", "history", "detector"):
            manifest.verified(variant, kind)  # raises on a missing or corrupt file
        assert manifest.entry(variant, "history")["episodes"] == 1000
        assert np.isfinite(manifest.entry(variant, "detector")["threshold"])
