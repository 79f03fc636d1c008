"""The planned tests on data with a planted effect and on null data, and their parts against scipy and by hand."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats as sps

from analysis.planned import d_z_interval, planned_tests, shapiro
from study.analysis_plan import AnalysisPlan, Contrast

CONDITIONS = ["naive", "ioda", "always-project"]
PLAN = AnalysisPlan(
    primary="prediction_error",
    contrasts=(
        Contrast(measure="prediction_error", a="ioda", b="naive", expect="lower"),
        Contrast(measure="prediction_error", a="ioda", b="always-project", expect="lower"),
        Contrast(measure="path_length", a="ioda", b="naive", test="wilcoxon"),
    ),
)
CELL_SD = 0.05  # participant × condition noise: the paired differences have SD √2 · CELL_SD


def _measures(effect: float, seed: int, n: int = 18) -> pd.DataFrame:
    """Participant × condition means: ioda lower by ``effect`` than both baselines on both measures."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n):
        level = rng.normal(0.3, 0.1)
        for cond in CONDITIONS:
            shift = -effect if cond == "ioda" else 0.0
            rows.append(
                {"participant_id": p, "condition": cond}
                | {
                    "prediction_error": level + shift + rng.normal(0, CELL_SD),
                    "path_length": 3 + shift + rng.normal(0, 0.05),
                }
            )
    return pd.DataFrame(rows)


def test_a_planted_effect_is_recovered_within_its_intervals() -> None:
    effect = 0.06
    result = planned_tests(_measures(effect, seed=0), PLAN, CONDITIONS)
    first = result["primary"][0]
    t = first["paired_t"]
    lo, hi = t["mean_difference_ci95"]
    assert lo < -effect < hi and hi < 0  # the planted ioda − naive difference, and not zero
    true_dz = -effect / (math.sqrt(2) * CELL_SD)
    assert t["d_z_ci95"][0] < true_dz < t["d_z_ci95"][1]
    assert first["rejected"] and first["confirmatory"] and first["as_expected"] and first["test"] == "paired_t"
    assert all(r["rejected"] for r in result["primary"])
    assert "open" in result["gate"] and result["secondary"][0]["confirmatory"]
    assert result["secondary"][0]["p"] == result["secondary"][0]["wilcoxon"]["p"]  # its planned test


def test_the_intervals_cover_the_planted_effect_95_times_in_100() -> None:
    effect, true_dz = 0.06, -0.06 / (math.sqrt(2) * CELL_SD)
    cover = np.zeros(2)
    for seed in range(100):
        t = planned_tests(_measures(effect, seed=seed), PLAN, CONDITIONS)["primary"][0]["paired_t"]
        cover[0] += t["mean_difference_ci95"][0] < -effect < t["mean_difference_ci95"][1]
        cover[1] += t["d_z_ci95"][0] < true_dz < t["d_z_ci95"][1]
    assert np.all((cover >= 90) & (cover <= 99)), cover


def test_a_null_dataset_rejects_no_planned_contrast() -> None:
    result = planned_tests(_measures(0.0, seed=3), PLAN, CONDITIONS)
    assert not any(r["rejected"] for r in result["primary"] + result["secondary"])
    assert "closed" in result["gate"] and not result["secondary"][0]["confirmatory"]


def test_holm_within_the_primary_family() -> None:
    result = planned_tests(_measures(0.02, seed=1), PLAN, CONDITIONS)
    raw = sorted(r["p"] for r in result["primary"])
    holm = sorted(r["p_holm"] for r in result["primary"])
    assert holm[0] == pytest.approx(min(1, 2 * raw[0])) and holm[1] == pytest.approx(max(holm[0], raw[1]))


def test_the_paired_t_and_shapiro_equal_scipy() -> None:
    m = _measures(0.03, seed=5)
    first = planned_tests(m, PLAN, CONDITIONS)["primary"][0]
    a = m[m["condition"] == "ioda"]["prediction_error"].to_numpy()
    b = m[m["condition"] == "naive"]["prediction_error"].to_numpy()
    expected = sps.ttest_rel(a, b)
    assert first["paired_t"]["t"] == pytest.approx(expected.statistic) and first["p"] == pytest.approx(expected.pvalue)
    assert first["paired_t"]["d_z"] == pytest.approx((a - b).mean() / (a - b).std(ddof=1))
    assert first["normality"]["p"] == pytest.approx(sps.shapiro(a - b).pvalue)
    assert "skipped" in shapiro(np.ones(5))


@pytest.mark.parametrize(("d_z", "n"), [(0.5, 10), (-1.2, 18), (0.0, 6), (-8.0, 10)])
def test_the_d_z_interval_inverts_the_noncentral_t(d_z: float, n: int) -> None:
    lo, hi = d_z_interval(d_z, n)
    t = d_z * math.sqrt(n)
    assert sps.nct.cdf(t, n - 1, lo * math.sqrt(n)) == pytest.approx(0.975, abs=1e-6)
    assert sps.nct.cdf(t, n - 1, hi * math.sqrt(n)) == pytest.approx(0.025, abs=1e-6)
    assert lo < d_z < hi


def test_a_constant_difference_falls_back_to_the_rank_test() -> None:
    m = _measures(0.0, seed=2, n=8)
    m.loc[m["condition"] == "ioda", "prediction_error"] = 0.1
    m.loc[m["condition"] == "naive", "prediction_error"] = 0.3
    first = planned_tests(m, PLAN, CONDITIONS)["primary"][0]
    assert first["paired_t"]["d_z"] is None and first["p"] == first["wilcoxon"]["p"] == pytest.approx(2 / 2**8)
    assert "Wilcoxon" in first["note"]


def test_without_a_plan_everything_is_exploratory() -> None:
    result = planned_tests(_measures(0.1, seed=0), None, CONDITIONS)
    assert result == {
        "declared": False,
        "note": "the study declares no analysis plan: every test in this report is exploratory",
    }
