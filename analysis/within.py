"""Within-subjects tests of the conditions, each result a plain dict (JSON-ready) that states its n, its
assumptions and its confidence intervals, and says when its sample is small.

- :func:`friedman`: the omnibus test over the conditions, with Kendall's W and a bootstrap CI.
- :func:`wilcoxon_pairs`: pairwise Wilcoxon signed-rank tests, Holm-corrected (:func:`holm`), with the matched-pairs
  rank-biserial correlation and the median difference, each with a bootstrap CI.
- :func:`within_subjects`: both of the above for one measure of the measures table.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as sps

from analysis.stats import bootstrap_ci, finite, small_sample, t_interval

__all__ = [
    "FRIEDMAN_ASSUMPTIONS",
    "WILCOXON_ASSUMPTIONS",
    "friedman",
    "friedman_chi2",
    "holm",
    "kendalls_w",
    "rank_biserial",
    "signflip_p",
    "wide",
    "wilcoxon_pairs",
    "within_subjects",
]


def wide(measures: pd.DataFrame, measure: str, conditions: Sequence[str]) -> pd.DataFrame:
    """Participants × conditions of one measure, complete cases only (the tests need every condition)."""
    table = measures.pivot_table(index="participant_id", columns="condition", values=measure, aggfunc="mean")
    table = table.reindex(columns=list(conditions))
    return table.dropna()


def kendalls_w(chi2: float, n: int, k: int) -> float:
    """Kendall's coefficient of concordance from Friedman's chi-square: W = chi2 / (n (k - 1))."""
    return chi2 / (n * (k - 1)) if n > 0 and k > 1 else math.nan


def friedman_chi2(data: np.ndarray) -> np.ndarray:
    """Friedman's tie-corrected chi-square of ``(..., n, k)`` arrays (participants × conditions), vectorised
    over the leading axes; NaN where every participant ranks the conditions all equal."""
    data = np.asarray(data, float)
    n, k = data.shape[-2:]
    ranks = sps.rankdata(data, axis=-1)
    r = ranks.sum(axis=-2)
    chi2 = 12 / (n * k * (k + 1)) * (r**2).sum(axis=-1) - 3 * n * (k + 1)
    # sum over tie groups of t³ - t, per participant: each value's count of equals, squared, summed, minus k
    equal = (data[..., :, None] == data[..., None, :]).sum(axis=-1)
    ties = ((equal**2).sum(axis=-1) - k).sum(axis=-1)
    correction = 1 - ties / (n * k * (k * k - 1))
    with np.errstate(all="ignore"):
        return np.where(correction > 0, chi2 / correction, np.nan)


def _kendalls_w_of(data: np.ndarray) -> np.ndarray:
    n, k = data.shape[-2:]
    return friedman_chi2(data) / (n * (k - 1))


FRIEDMAN_ASSUMPTIONS = (
    "paired observations: every participant measured in every condition (complete cases only)",
    "participants independent of one another; values at least ordinal",
    "p from the chi-square approximation with the tie correction (approximate for small n)",
)


def friedman(table: pd.DataFrame) -> dict[str, Any]:
    """Friedman's test over the columns (conditions) of a participants × conditions table.

    Effect size: Kendall's W (0 = no agreement between participants on the order of the conditions,
    1 = complete), with a percentile-bootstrap 95% CI over participants.
    """
    n, k = table.shape
    out: dict[str, Any] = {"test": "Friedman", "n": n, "k": k, "conditions": list(table.columns)}
    out["assumptions"] = list(FRIEDMAN_ASSUMPTIONS)
    if k < 3:
        return out | {"skipped": "Friedman's test needs three or more conditions; see the pairwise test"}
    if n < 2:
        return out | {"skipped": f"needs at least two participants with every condition, has {n}"}
    data = table.to_numpy(float)
    if np.all(data == data[:, :1]):
        return out | {"skipped": "every participant has the same value under every condition: nothing to rank"}
    result = sps.friedmanchisquare(*data.T)
    return out | {
        "statistic": finite(result.statistic),
        "df": k - 1,
        "p": finite(result.pvalue),
        "kendalls_w": finite(kendalls_w(result.statistic, n, k)),
        "kendalls_w_ci95": list(bootstrap_ci(_kendalls_w_of, data)),
        "small_sample": small_sample(n),
    }


def rank_biserial(diff: np.ndarray) -> np.ndarray | float:
    """Matched-pairs rank-biserial correlation of paired differences: (W+ - W-) / (W+ + W-), zeros dropped.

    +1: every non-zero difference is positive; -1: every one negative; NaN when all are zero.
    Vectorised over leading axes: ``(..., n)`` differences give ``(...)`` correlations.
    """
    d = np.asarray(diff, float)
    magnitude = np.where(d == 0, np.nan, np.abs(d))
    ranks = sps.rankdata(magnitude, axis=-1, nan_policy="omit")
    plus = np.where(d > 0, ranks, 0.0).sum(axis=-1)
    minus = np.where(d < 0, ranks, 0.0).sum(axis=-1)
    with np.errstate(all="ignore"):
        r = (plus - minus) / (plus + minus)
    return float(r) if r.ndim == 0 else r


def _median(d: np.ndarray) -> np.ndarray:
    return np.median(d, axis=-1)


def _wilcoxon_method(d: np.ndarray) -> str:
    """What ``scipy.stats.wilcoxon(method="auto")`` computes for these differences (zeros dropped)."""
    nz = d[d != 0]
    ties = len(np.unique(np.abs(nz))) < len(nz)
    if not ties and len(nz) == len(d):
        return "exact" if len(d) <= 50 else "normal approximation"
    return "exhaustive sign-flip permutation (ties or zeros)" if len(d) <= 13 else "normal approximation"


def signflip_p(d: np.ndarray) -> float:
    """Two-sided p of the signed-rank statistic W+ over all 2^n sign flips of the non-zero differences.

    What scipy's ``wilcoxon`` computes with ties or zeros for n <= 13 (``permutation_test`` over the
    flips: twice the smaller tail, with its relative tolerance for equal values), enumerated here in
    one array operation instead of 2^n calls.
    """
    nz = np.asarray(d, float)
    nz = nz[nz != 0]
    ranks = sps.rankdata(np.abs(nz))
    observed = ranks[nz > 0].sum()
    flips = (np.arange(2 ** len(nz))[:, None] >> np.arange(len(nz))) & 1
    null = flips @ ranks
    gamma = abs(observed) * np.finfo(float).eps * 100
    return float(min(1.0, 2 * min((null <= observed + gamma).mean(), (null >= observed - gamma).mean())))


WILCOXON_ASSUMPTIONS = (
    "paired observations: the two conditions of the same participant",
    "differences independent across participants and symmetric about their median",
    "zero differences dropped (Wilcox); Holm correction over the pairs of this measure",
)


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjusted p-values: the i-th smallest of m times (m - i + 1), kept monotone, capped
    at 1; None stays None and does not count in m."""
    given = [(p, i) for i, p in enumerate(pvalues) if p is not None and math.isfinite(p)]
    out: list[float | None] = [None] * len(pvalues)
    running = 0.0
    for rank, (p, i) in enumerate(sorted(given)):
        running = max(running, min(1.0, (len(given) - rank) * p))
        out[i] = running
    return out


def wilcoxon_pairs(table: pd.DataFrame, pairs: Sequence[tuple[str, str]] | None = None) -> list[dict[str, Any]]:
    """Two-sided Wilcoxon signed-rank tests of the differences ``a - b`` for every pair of columns.

    Each result: n pairs, non-zero differences, W+ and W-, scipy's statistic (the smaller sum) and p,
    the Holm-adjusted p over all pairs, the rank-biserial correlation (+ means ``a`` higher) and the
    median and mean difference, the first two with percentile-bootstrap 95% CIs over participants.
    """
    pairs = list(pairs) if pairs is not None else list(itertools.combinations(table.columns, 2))
    results = []
    for a, b in pairs:
        d = (table[a] - table[b]).to_numpy(float)
        nz = d[d != 0]
        res: dict[str, Any] = {"a": a, "b": b, "n": len(d), "n_nonzero": len(nz)}
        res |= {"assumptions": list(WILCOXON_ASSUMPTIONS), "small_sample": small_sample(len(d))}
        if len(d) < 2:
            results.append(res | {"skipped": f"needs at least two participants with both conditions, has {len(d)}"})
            continue
        ranks = sps.rankdata(np.abs(nz))
        res |= {"w_plus": finite(ranks[nz > 0].sum()), "w_minus": finite(ranks[nz < 0].sum())}
        res |= {"median_difference": finite(np.median(d)), "median_difference_ci95": list(bootstrap_ci(_median, d))}
        res |= {"mean_difference": finite(d.mean()), "mean_difference_ci95": list(t_interval(d))}
        if len(nz) == 0:
            results.append(res | {"p": 1.0, "method": "none: every difference is zero", "rank_biserial": None})
            continue
        method = _wilcoxon_method(d)
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            test = sps.wilcoxon(d, method="asymptotic" if method.startswith("exhaustive") else "auto")
        p = signflip_p(d) if method.startswith("exhaustive") else test.pvalue  # scipy's own p, 2^n times faster
        res |= {"statistic": finite(test.statistic), "p": finite(p), "method": method}
        res |= {"rank_biserial": finite(rank_biserial(d)), "rank_biserial_ci95": list(bootstrap_ci(rank_biserial, d))}
        results.append(res)
    for res, p in zip(results, holm([r.get("p") for r in results]), strict=True):
        res["p_holm"] = p
    return results


def within_subjects(measures: pd.DataFrame, measure: str, conditions: Sequence[str]) -> dict[str, Any]:
    """Friedman, then the Holm-corrected pairwise Wilcoxon tests, for one measure of the measures table."""
    if measure not in measures:
        return {"measure": measure, "n": 0, "conditions": [], "skipped": f"no column {measure!r}"}
    present = [c for c in conditions if measures.loc[measures["condition"] == c, measure].notna().any()]
    table = wide(measures, measure, present)
    missing = [c for c in conditions if c not in present]
    out: dict[str, Any] = {"measure": measure, "n": len(table), "conditions": present}
    if missing:
        out["missing_conditions"] = missing
        out["note"] = f"no values under {', '.join(missing)}: compared only {', '.join(present) or 'nothing'}"
    if len(present) < 2:
        return out | {"skipped": "needs values under at least two conditions"}
    excluded = int(measures.loc[measures["condition"].isin(present), "participant_id"].nunique()) - len(table)
    out["participants_excluded"] = excluded  # lacking a value under one of the compared conditions
    out["friedman"] = friedman(table)
    out["pairwise"] = wilcoxon_pairs(table)
    out["small_sample"] = small_sample(len(table))
    return out
