"""The alignment correlations: pingouin's rm_corr on its published example, and the condition-adjusted one
on data whose conditions differ but whose participants carry no individual-level link."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest

from analysis.alignment import _ancova, alignment_correlations, rm_corr

CONDITIONS = ["naive", "ioda", "always-project"]


def test_rm_corr_gives_bakdash_and_marusichs_published_values() -> None:
    # Bland & Altman (1995) pH and PaCO2, the example of Bakdash & Marusich (2017): r_rm = -0.507, df = 38
    data = pg.read_dataset("rm_corr")
    result = rm_corr(data, "pH", "PacO2", subject="Subject")
    assert result["r"] == pytest.approx(-0.507, abs=5e-4) and result["df"] == 38
    assert result["p"] == pytest.approx(0.0008, abs=1e-4)
    assert result["ci95"] == pytest.approx([-0.71, -0.23], abs=5e-3)
    r, df, p = _ancova(data, "pH", "PacO2", "Subject", [])  # the ANCOVA it is, without a covariate
    assert (r, df, p) == pytest.approx((result["r"], 38, result["p"]))


def _conditions_only(seed: int, n: int = 18, link: float = 0.0) -> pd.DataFrame:
    """IODA lowers the error and raises success; ``link`` ties a participant's own deviations together."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n):
        for cond in CONDITIONS:
            own = rng.normal(0, 0.05)
            error = {"naive": 0.3, "ioda": 0.1, "always-project": 0.15}[cond] + own
            success = {"naive": 0.2, "ioda": 0.8, "always-project": 0.7}[cond] - link * own + rng.normal(0, 0.05)
            rows.append({"participant_id": p, "condition": cond, "prediction_error": error, "success_rate": success})
    return pd.DataFrame(rows)


def test_the_conditions_alone_make_the_pooled_and_plain_correlations_but_not_the_adjusted_one() -> None:
    result = alignment_correlations(_conditions_only(seed=4), CONDITIONS, performance=["success_rate"])
    found = result["prediction_error~success_rate"]
    assert found["pooled"]["p"] < 1e-6 and found["repeated_measures"]["p"] < 1e-6  # the condition effects
    assert found["adjusted"]["p"] > 0.05  # no individual-level link was planted
    assert found["adjusted"]["df"] == 18 * 3 - 18 - 2 - 1
    assert set(found["per_condition"]) == set(CONDITIONS)


def test_the_adjusted_correlation_finds_a_planted_individual_link() -> None:
    found = alignment_correlations(_conditions_only(seed=4, link=3.0), CONDITIONS, performance=["success_rate"])
    adjusted = found["prediction_error~success_rate"]["adjusted"]
    assert adjusted["r"] < -0.5 and adjusted["p"] < 0.001 and adjusted["ci95"][1] < 0


def test_a_performance_constant_within_conditions_has_no_adjusted_correlation() -> None:
    data = _conditions_only(seed=1)
    data["success_rate"] = (data["condition"] != "naive").astype(float)  # the demo: naive never, the others always
    found = alignment_correlations(data, CONDITIONS, performance=["success_rate"])["prediction_error~success_rate"]
    assert "does not vary once participant and condition" in found["adjusted"]["skipped"]
    assert "skipped" in found["per_condition"]["ioda"]
