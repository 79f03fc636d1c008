"""Expectation alignment against task performance: correlations that the conditions' differences do not make.

One point per participant × condition pools two kinds of variation: between conditions (IODA lowers
prediction error *and* raises success, so a pooled correlation restates the condition effects) and
between and within participants. Reported here, headline first:

- :func:`rm_corr` with ``adjust="condition"``: the repeated-measures correlation (Bakdash & Marusich
  2017) with the conditions' means removed as well: the ANCOVA ``y ~ participant + condition + x``,
  r = sign(b) √(SS_x / (SS_x + SS_error)). It asks: when a participant's alignment is better than
  their usual *and* than the condition's usual, is their performance better too?
- :func:`rm_corr` without ``adjust``: pingouin's ``rm_corr``, the within-participant association
  across conditions (the condition effects still contribute to it);
- :func:`per_condition`: Spearman's ρ across participants within each condition;
- the pooled Spearman's ρ (:func:`analysis.stats.spearman`), shown last and not headlined.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from analysis.stats import finite, small_sample, spearman

__all__ = ["alignment_correlations", "per_condition", "rm_corr"]

RM_ASSUMPTIONS = (
    "a common within-participant slope (parallel lines per participant); residuals normal, independent",
    "95% CI from Fisher's z with n = df + 2 (as pingouin's rm_corr)",
)


def _usable(data: pd.DataFrame, x: str, y: str, subject: str) -> pd.DataFrame:
    data = data.dropna(subset=[x, y])
    counts = data.groupby(subject)[x].transform("size")
    return data[counts >= 2]  # a participant with one point carries no within-participant information


def _interval(r: float, df: int) -> list[float | None]:
    from pingouin import compute_esci

    if df < 2 or abs(r) >= 1:
        return [None, None]
    lo, hi = compute_esci(stat=r, nx=df + 2, eftype="pearson", decimals=6)
    return [finite(lo), finite(hi)]


def _ancova(data: pd.DataFrame, x: str, y: str, subject: str, adjust: Sequence[str]) -> tuple[float, int, float]:
    """r, df and p of ``x`` in the OLS ``y ~ C(subject) + C(adjust...) + x`` (type II sums of squares)."""
    import statsmodels.api as sm

    dummies = pd.get_dummies(data[[subject, *adjust]].astype(str), drop_first=True, dtype=float)
    exog = sm.add_constant(pd.concat([dummies, data[[x]].astype(float)], axis=1), has_constant="add")
    fit = sm.OLS(data[y].to_numpy(float), exog).fit()
    reduced = sm.OLS(data[y].to_numpy(float), exog.drop(columns=[x])).fit()
    ss_x, ss_error = reduced.ssr - fit.ssr, fit.ssr
    r = math.copysign(math.sqrt(ss_x / (ss_x + ss_error)), fit.params[x]) if ss_x + ss_error > 0 else math.nan
    return r, int(fit.df_resid), float(fit.pvalues[x])


def rm_corr(
    data: pd.DataFrame, x: str, y: str, *, subject: str = "participant_id", adjust: str | None = None
) -> dict[str, Any]:
    """The repeated-measures correlation of ``x`` and ``y`` over ``subject``; with ``adjust`` (a column such as
    ``condition``), the means of its levels are removed too (one df each)."""
    label = "repeated-measures correlation" + (f", adjusted for {adjust}" if adjust else "")
    out: dict[str, Any] = {"test": label, "x": x, "y": y, "assumptions": list(RM_ASSUMPTIONS)}
    data = _usable(data, x, y, subject)
    n_subjects = int(data[subject].nunique())
    out |= {"n": n_subjects, "n_obs": len(data), "small_sample": small_sample(n_subjects)}
    if n_subjects < 3:
        return out | {"skipped": f"needs three or more participants with two or more points, has {n_subjects}"}
    keys = [subject, adjust] if adjust else [subject]
    for column in (x, y):
        within = data[column] - data.groupby(subject)[column].transform("mean")
        if adjust:
            within = within - within.groupby(data[adjust]).transform("mean")
        if np.allclose(within, 0):
            by = " and ".join(f"{k.removesuffix('_id')}" for k in keys)
            return out | {"skipped": f"{column} does not vary once {by} are accounted for: no within-participant link"}
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        if adjust:
            r, df, p = _ancova(data, x, y, subject, [adjust])
        else:
            from pingouin import rm_corr as pingouin_rm_corr

            res = pingouin_rm_corr(data=data, x=x, y=y, subject=subject)
            r, df, p = float(res["r"].iloc[0]), int(res["dof"].iloc[0]), float(res["pval"].iloc[0])
    return out | {"r": finite(r), "df": df, "p": finite(p), "ci95": _interval(r, df)}


def per_condition(data: pd.DataFrame, x: str, y: str, conditions: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Spearman's ρ of ``x`` and ``y`` across participants, within each condition."""
    out = {}
    for cond in conditions:
        mine = data[data["condition"] == cond].dropna(subset=[x, y])
        out[cond] = spearman(mine[x], mine[y]) | {"x": x, "y": y, "condition": cond}
    return out


def alignment_correlations(
    measures: pd.DataFrame, conditions: Sequence[str], x: str = "prediction_error", performance: Sequence[str] = ()
) -> dict[str, Any]:
    """For each performance measure: the condition-adjusted and plain repeated-measures correlations with ``x``,
    the per-condition ρ and the pooled ρ (last, not headlined)."""
    out: dict[str, Any] = {}
    for y in performance:
        if x not in measures or y not in measures:
            continue
        data = measures.dropna(subset=[x, y])
        pooled = spearman(data[x], data[y]) | {"x": x, "y": y}
        pooled["unit"] = "participant × condition points pooled: the condition differences drive it"
        out[f"{x}~{y}"] = {
            "adjusted": rm_corr(data, x, y, adjust="condition"),
            "repeated_measures": rm_corr(data, x, y),
            "per_condition": per_condition(data, x, y, conditions),
            "pooled": pooled,
        }
    return out
