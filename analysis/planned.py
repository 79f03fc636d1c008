"""The study's planned tests (its analysis plan), tested before anything else, with multiplicity control.

Each planned contrast ``a − b`` of one measure is tested on the participant × condition means (the
participants with both conditions): a paired t-test with the standardised effect d_z = mean / SD of the
differences and its exact CI (noncentral t), the Shapiro-Wilk test of the differences' normality
next to it, and the Wilcoxon signed-rank test. The plan says which of the two is confirmatory.

Families (serial gatekeeping, Dmitrienko & Tamhane 2007): the primary outcome's contrasts are one
family, Holm-corrected at the plan's alpha. The other planned contrasts and the planned correlations
are the secondary family, Holm-corrected at alpha as well, and confirmatory only when every primary
hypothesis was rejected; otherwise the gate is closed and they are read as exploratory. Either way the
family-wise error rate stays at alpha.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize
from scipy import stats as sps

from analysis.alignment import rm_corr
from analysis.stats import LEVEL, finite, small_sample, t_interval
from analysis.within import holm, wide, wilcoxon_pairs
from study.analysis_plan import AnalysisPlan, Contrast

__all__ = ["EXPLORATORY_NOTE", "d_z_interval", "planned_contrast", "planned_tests", "shapiro"]

EXPLORATORY_NOTE = "exploratory: not in the study's analysis plan; p-values are not corrected across measures"


def d_z_interval(d_z: float, n: int, level: float = LEVEL) -> tuple[float | None, float | None]:
    """Exact CI of d_z from the noncentral t distribution of t = d_z √n with n − 1 df (Steiger & Fouladi 1997).

    Each limit is the noncentrality at which the observed t is the upper (lower) ``(1 − level) / 2`` quantile.
    """
    if n < 3 or not math.isfinite(d_z):
        return None, None
    t, df, tail = d_z * math.sqrt(n), n - 1, (1 - level) / 2

    def limit(prob: float) -> float | None:
        def gap(ncp: float) -> float:
            cdf = float(sps.nct.cdf(t, df, ncp))
            if not math.isfinite(cdf):  # scipy's nct gives NaN far in the tails, where the cdf is 0 or 1
                cdf = 1.0 if ncp < t else 0.0
            return cdf - prob

        span = 10 + 2 * abs(t)
        try:
            return optimize.brentq(gap, t - span, t + span, xtol=1e-10) / math.sqrt(n)
        except ValueError:
            return None

    return limit(1 - tail), limit(tail)


def shapiro(d: np.ndarray) -> dict[str, Any]:
    """Shapiro-Wilk test of normality of the paired differences (scipy; 3 to 5000 values, not all equal)."""
    out: dict[str, Any] = {"test": "Shapiro-Wilk", "n": len(d)}
    if len(d) < 3 or np.ptp(d) == 0:
        return out | {"skipped": "needs three or more differences that are not all equal"}
    res = sps.shapiro(d)
    p = finite(res.pvalue)
    verdict = "normality doubtful: prefer the Wilcoxon test" if p is not None and p < 0.05 else "no evidence against"
    return out | {"statistic": finite(res.statistic), "p": p, "verdict": verdict}


def planned_contrast(measures: pd.DataFrame, contrast: Contrast, default_test: str) -> dict[str, Any]:
    """One planned contrast: paired t with d_z, normality of the differences, Wilcoxon; the planned p first."""
    test = contrast.test or default_test
    out: dict[str, Any] = {"contrast": contrast.name, "measure": contrast.measure, "a": contrast.a, "b": contrast.b}
    out |= {"expect": contrast.expect, "claim": contrast.claim, "test": test}
    if contrast.measure not in measures:
        return out | {"n": 0, "skipped": f"no values of {contrast.measure}"}
    table = wide(measures, contrast.measure, [contrast.a, contrast.b])
    d = (table[contrast.a] - table[contrast.b]).to_numpy(float)
    n = len(d)
    out |= {"n": n, "small_sample": small_sample(n)}
    if n < 2:
        return out | {"skipped": f"needs two or more participants with both conditions, has {n}"}
    sd = float(d.std(ddof=1))
    paired: dict[str, Any] = {"test": "paired t", "df": n - 1}
    paired |= {"mean_difference": finite(d.mean()), "mean_difference_ci95": list(t_interval(d)), "sd_difference": sd}
    if sd > 0:
        t = float(d.mean() / (sd / math.sqrt(n)))
        d_z = float(d.mean() / sd)
        paired |= {"t": t, "p": finite(2 * sps.t.sf(abs(t), n - 1)), "d_z": d_z}
        paired["d_z_ci95"] = list(d_z_interval(d_z, n))
    else:
        paired |= {"p": None, "d_z": None, "skipped": "every difference is the same: t and d_z are undefined"}
    (rank,) = wilcoxon_pairs(table, [(contrast.a, contrast.b)])
    out |= {"paired_t": paired, "wilcoxon": rank, "normality": shapiro(d)}
    if test == "paired_t" and paired["p"] is None:
        # a constant difference leaves only the ranks (the sign-flip test) to decide
        out["note"] = "the paired t-test is undefined here; the Wilcoxon signed-rank p decides"
        out["p"] = rank.get("p")
    else:
        out["p"] = paired["p"] if test == "paired_t" else rank.get("p")
    if contrast.expect is not None and paired["mean_difference"]:  # no difference is neither way
        lower = paired["mean_difference"] < 0
        out["as_expected"] = lower if contrast.expect == "lower" else paired["mean_difference"] > 0
    return out


def _planned_correlation(measures: pd.DataFrame, x: str, y: str, name: str, claim: str) -> dict[str, Any]:
    data = measures.dropna(subset=[c for c in (x, y) if c in measures]) if len(measures) else measures
    if {x, y} <= set(measures):
        result = rm_corr(data, x, y, adjust="condition")
    else:
        result = {"n": 0, "skipped": f"no values of {x} or {y}"}
    return {"contrast": name, "measure": f"{x} ~ {y}", "claim": claim} | result


def _family(results: list[dict[str, Any]], alpha: float, gate_open: bool) -> None:
    for res, p in zip(results, holm([r.get("p") for r in results]), strict=True):
        res["p_holm"] = p
        res["rejected"] = bool(p is not None and p < alpha and gate_open)
        res["confirmatory"] = gate_open


def planned_tests(measures: pd.DataFrame, plan: AnalysisPlan | None, conditions: Sequence[str]) -> dict[str, Any]:
    """Every planned test of ``plan``, in two Holm families with a serial gate (see the module docstring)."""
    if plan is None:
        return {
            "declared": False,
            "note": "the study declares no analysis plan: every test in this report is exploratory",
        }
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")  # each result says why a statistic is missing
        primary = [planned_contrast(measures, c, plan.test) for c in plan.primary_contrasts]
        secondary = [planned_contrast(measures, c, plan.test) for c in plan.secondary_contrasts]
        secondary += [_planned_correlation(measures, r.x, r.y, r.name, r.claim) for r in plan.correlations]
    _family(primary, plan.alpha, True)
    gate = bool(primary) and all(r["rejected"] for r in primary)
    _family(secondary, plan.alpha, gate)
    gate_note = (
        "open: every primary hypothesis was rejected, so the secondary family is confirmatory"
        if gate
        else "closed: not every primary hypothesis was rejected, so the secondary family is exploratory"
    )
    return {
        "declared": True,
        "primary_outcome": plan.primary,
        "alpha": plan.alpha,
        "conditions": list(conditions),
        "multiplicity": "Holm within each family; serial gatekeeping from the primary to the secondary family",
        "primary": primary,
        "secondary": secondary,
        "gate": gate_note,
        "assumptions": [
            "paired observations: each participant's means under a and b (complete pairs only)",
            "paired t: differences independent and normal (Shapiro-Wilk shown next to it); d_z = mean / SD of "
            "the differences with its exact noncentral-t 95% CI",
            "Wilcoxon signed-rank: differences symmetric about their median",
            "every test two-sided; 'expect' states the planned direction, it does not make a test one-sided",
        ],
    }
