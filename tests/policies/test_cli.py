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
    """train → rollouts → fit-ood on a tiny budget, into a private folder."""
    root = tmp_path_factory.mktemp("artefacts")
    env = {"IODA_ARTEFACTS": str(root)}
    for args in (
        ("train", "--variant", "exit-penalty", "--timesteps", "300", "--json"),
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
    ],
)
def test_bad_arguments_get_one_line_and_exit_2(args: tuple[str, ...], needle: str) -> None:
    assert needle in one_line_error(ioda(*args))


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
