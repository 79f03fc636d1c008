"""Across-seed summaries and the seeded artefact layout, on synthetic numbers and a throw-away manifest."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from policies.artefacts import ArtefactError, Manifest
from policies.evaluate import across, interval, parse_seeds, representative


def test_interval_is_students_t_over_the_seeds() -> None:
    mean, low, high = interval([0.90, 0.95, 1.00, 0.85, 0.80])
    # mean 0.9, sd 0.0791, t(0.975, 4) = 2.776: half-width 0.0982
    assert mean == pytest.approx(0.9)
    assert (low, high) == pytest.approx((0.9 - 0.0982, 0.9 + 0.0982), abs=1e-4)
    assert interval([0.5, 1.0, 1.0, 1.0, 1.0], rate=True)[2] == 1.0  # a rate's interval is clipped to [0, 1]
    assert interval([0.001, 0.001, 0.05])[1] == 0.0  # an error or a time is never negative
    assert interval([0.001, 0.001, 0.05])[2] > 0.05
    assert interval([1.0, 1.0, 1.0]) == (1.0, 1.0, 1.0)
    one = interval([0.3, math.nan])  # NaN (no success, no time) is left out
    assert one[0] == 0.3 and math.isnan(one[1]) and math.isnan(one[2])


def test_across_keeps_the_keys_and_adds_intervals_and_every_seed() -> None:
    per_seed = {
        0: {"episodes": 10, "success_rate": 1.0, "expectation_error": 0.01, "failures": {"failed": 0}},
        3: {"episodes": 10, "success_rate": 0.5, "expectation_error": 0.03, "failures": {"failed": 5}},
        1: {"episodes": 10, "success_rate": 0.8, "expectation_error": 0.02, "failures": {"failed": 2}},
    }
    out = across(per_seed)
    assert out["episodes"] == 10 and out["seeds"] == [0, 1, 3]
    assert out["success_rate"] == pytest.approx(0.7667, abs=1e-4)
    assert out["failures"] == {"failed": 7}
    assert list(out["per_seed"]) == ["0", "1", "3"] and out["per_seed"]["3"]["success_rate"] == 0.5
    assert set(out["ci95"]) == {"success_rate", "expectation_error"}
    low, high = out["ci95"]["expectation_error"]
    assert low < 0.02 < high
    assert representative(per_seed) == 1  # nearest the median success rate


@pytest.mark.parametrize(("text", "seeds"), [("0", [0]), ("0,2, 4", [0, 2, 4]), ("3,", [3])])
def test_policy_seeds_parse(text: str, seeds: list[int]) -> None:
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["x", "1,a", "-1", ",", ""])
def test_bad_policy_seeds_are_named(text: str) -> None:
    with pytest.raises(ValueError, match="policy seeds must be"):
        parse_seeds(text)


def test_other_seeds_get_their_own_folder_and_entries(tmp_path: Path) -> None:
    manifest = Manifest(tmp_path)
    for seed in (0, 2):
        path = manifest.file("exit-penalty", "policy", seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"weights %d" % seed)
        manifest.record("exit-penalty", "policy", {"seed": seed}, seed)
    assert manifest.file("exit-penalty", "policy", 0) == tmp_path / "exit-penalty" / "policy.zip"
    assert manifest.file("exit-penalty", "policy", 2) == tmp_path / "exit-penalty" / "seed-2" / "policy.zip"
    again = Manifest(tmp_path)
    assert again.seeds("exit-penalty") == [0, 2] and again.seeds("return-first") == []
    assert again.data["variants"]["exit-penalty"]["policy"]["seed"] == 0  # seed 0 stays where readers look
    assert again.entry("exit-penalty", "policy", 2)["file"] == "exit-penalty/seed-2/policy.zip"
    assert again.verified("exit-penalty", "policy", 2).read_bytes() == b"weights 2"
    with pytest.raises(ArtefactError, match=r"no history for variant 'exit-penalty' seed 2 .*--policy-seeds 2"):
        again.entry("exit-penalty", "history", 2)
    with pytest.raises(ArtefactError, match=r"run `ioda train --variant exit-penalty --seed 5`"):
        again.entry("exit-penalty", "policy", 5)
    with pytest.raises(ArtefactError, match="cannot be negative"):
        again.file("exit-penalty", "policy", -1)
