"""Order: carry-over (condition × position) and learning (within a block, across blocks, across the predictions).

A Williams design puts every condition at every position, so the condition × position interaction is
estimable: :func:`carry_over` tests it per measure on the participant × condition means, with an F-test
of ``y ~ participant + condition * position`` against ``y ~ participant + condition + position``
(OLS, statsmodels). A significant interaction means a condition's effect depends on when it came: read
the condition tests with care. :func:`learning` collects the order terms of the mixed models and the
means by trial within a block.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from analysis.stats import describe, finite, small_sample

__all__ = ["CARRY_OVER_ASSUMPTIONS", "carry_over", "learning"]

CARRY_OVER_ASSUMPTIONS = (
    "participant as a fixed effect; condition, position and their interaction as factors (OLS, complete cases)",
    "residuals normal with one variance; the F-test of the interaction has the residual df of the full model",
)


def carry_over(measures: pd.DataFrame, measure: str, conditions: Sequence[str]) -> dict[str, Any]:
    """The F-test of the condition × position interaction of ``measure`` (see the module docstring)."""
    import statsmodels.formula.api as smf

    out: dict[str, Any] = {"measure": measure, "test": "F-test of condition × position (OLS, participant fixed)"}
    out["assumptions"] = list(CARRY_OVER_ASSUMPTIONS)
    if measure not in measures:
        return out | {"n": 0, "skipped": f"no column {measure!r}"}
    data = measures.dropna(subset=[measure, "position"])
    present = [c for c in conditions if (data["condition"] == c).any()]  # e.g. no completion time without a success
    data = data[data["condition"].isin(present)]
    out["conditions"] = present
    complete = data.groupby("participant_id")["condition"].transform("nunique") == len(present)
    data = data[complete].assign(y=lambda d: d[measure].astype(float), position=lambda d: d["position"].astype(int))
    n = int(data["participant_id"].nunique())
    out |= {"n": n, "small_sample": small_sample(n)}
    if n < 2 or data["position"].nunique() < 2 or np.ptp(data["y"]) == 0:
        return out | {"skipped": "needs two participants with every condition, two positions and varying values"}
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        base = "y ~ C(participant_id) + C(condition) + C(position)"
        full = smf.ols(f"{base} + C(condition):C(position)", data).fit()
        reduced = smf.ols(base, data).fit()
        df_num = round(full.df_model - reduced.df_model)
        if df_num < 1 or full.df_resid < 1:
            return out | {"skipped": "condition × position is not estimable with these participants' orders"}
        if reduced.ssr <= 1e-12 * max(reduced.centered_tss, 1e-300):
            return out | {"skipped": "participant, condition and position explain every value: nothing is left to test"}
        f, p, _ = full.compare_f_test(reduced)
    return out | {"F": finite(f), "df": [df_num, int(full.df_resid)], "p": finite(p)}


def _order_terms(models: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for name, model in models.items():
        for effect in model.get("fixed_effects") or []:
            if effect["term"].startswith("per "):
                rows.append({"model": name, **effect})
    return rows


def learning(trials: pd.DataFrame, models: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Learning across blocks and across the prediction phase (the models' order terms), and the means by
    trial within a block (descriptive: layouts run in the declared order, so trial and layout coincide)."""
    done = trials[trials["complete"]] if len(trials) else trials
    within = {}
    if len(done) and done["layout_index"].notna().any():
        for trial, rows in done.groupby("layout_index"):
            within[int(trial) + 1] = {
                "success": describe(rows["success"].astype(float)),
                "completion_time_s": describe(rows["completion_time_s"]),
            }
    return {
        "order_terms": _order_terms(models),
        "within_block": within,
        "within_block_note": "trial k of every block is layout k, so learning within a block and the layouts' "
        "difficulty cannot be told apart; read as descriptive",
    }
