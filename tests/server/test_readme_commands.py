"""The README's platform commands, typed as a reader types them, at a small size: smoke tests, no timing asserted.

(The policy commands, ``ioda figure1``, ``simulate`` and ``bench``, are typed in tests/policies/test_cli.py.)
"""

from __future__ import annotations

import json

import pytest

from tests.cli import ioda, one_line_error


@pytest.mark.slow
def test_bench_platform_with_two_participants_for_a_few_seconds() -> None:
    proc = ioda("bench-platform", "--participants", "2", "--seconds", "3", "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    (level,) = out["levels"]
    assert level["participants"] == 2 and level["steps"] > 0 and level["interval_ms_p50"] > 0


@pytest.mark.slow
def test_a_short_soak_reports_memory_and_pace_per_minute() -> None:
    proc = ioda("bench-platform", "--participants", "2", "--soak-minutes", "0.5", "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["rss_mib_start"] > 0 and out["per_minute"][0]["steps"] > 0
    assert "rss_growth_pct_after_minute_1" in out and "live_sessions_at_end" in out


def test_feasibility_of_the_demo_study() -> None:
    proc = ioda("feasibility", "--study", "steering-demo", "--participants", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    success = json.loads(proc.stdout)["success"]
    keys = success["keys, 300 ms reaction"]
    assert keys["ioda"]["trials"] == 3 and keys["ioda"]["rate"] >= 0.9 and keys["naive"]["rate"] <= 0.1


def test_feasibility_of_the_watering_study_for_a_keyboard_participant() -> None:
    """The watering study's pace: a 300 ms, keys-only participant waters every pot under naive and IODA."""
    proc = ioda("feasibility", "--study", "watering", "--participants", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    keys = json.loads(proc.stdout)["success"]["keys, 300 ms reaction"]
    assert keys["naive"]["rate"] == 1.0 and keys["ioda"]["rate"] == 1.0, keys


@pytest.mark.slow
def test_bench_platform_serves_the_watering_arm() -> None:
    proc = ioda("bench-platform", "--study", "watering", "--participants", "2", "--seconds", "3", "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    (level,) = json.loads(proc.stdout)["levels"]
    assert level["study"] == "watering" and level["steps"] > 0


def test_bench_frame_measures_both_tasks_in_one_run() -> None:
    proc = ioda("bench-frame", "--frames", "50", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"goal-nav-2d", "plant-watering"}
    assert out["goal-nav-2d"]["ratio_to_goal_nav_2d"] == 1.0
    # The arm's frame sends more than the dot's, but only what changed: far fewer than one message per node.
    assert 1.0 <= out["goal-nav-2d"]["messages_per_frame"] < out["plant-watering"]["messages_per_frame"] < 12


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("feasibility", "--study", "no-such-study"), "no-such-study"),
        (("bench-platform", "--participants", "2,3", "--soak-minutes", "1"), "one level"),
        (("bench-platform", "--study", "cooking"), "--study"),
        (("bench-frame", "--frames", "-3"), "--frames"),
    ],
)
def test_their_bad_input_gets_one_line(args: tuple[str, ...], needle: str) -> None:
    assert needle in one_line_error(ioda(*args))
