"""Descriptive statistics and intervals for the within-subjects design, each result a plain dict (JSON-ready)
that states its n and its confidence intervals, and says when its sample is small.

- :func:`describe`: mean with a t-based 95% CI, SD, median (the participant is the unit).
- :func:`t_interval`: the t-based CI of a mean.
- :func:`wilson`: the Wilson score interval of a pooled proportion; :func:`success_rate`, a rate with it.
- :func:`bootstrap_ci`: a seeded percentile-bootstrap CI over participants.
- :func:`spearman`: Spearman's rho with a Fisher-z CI (Bonett & Wright's standard error).

The tests of the conditions are in :mod:`analysis.within` (Friedman, Wilcoxon, Holm) and
:mod:`analysis.mixed` (the mixed models); both use :func:`finite` and :func:`small_sample` from here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

__all__ = [
    "LEVEL",
    "N_BOOT",
    "SMALL_N",
    "bootstrap_ci",
    "describe",
    "finite",
    "small_sample",
    "spearman",
    "success_rate",
    "t_interval",
    "wilson",
]

SMALL_N = 10
"""Below this many participants (or pairs, or groups) a result is flagged as a small sample."""
LEVEL = 0.95
N_BOOT = 2000


def finite(x: Any) -> float | None:
    """A float for JSON: None for NaN, infinities and missing values."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def small_sample(n: int, what: str = "participants") -> str | None:
    """The note that flags a result of ``n`` (participants, pairs or groups) as a small sample; None from SMALL_N on."""
    if n < SMALL_N:
        return f"small sample: n = {n} {what} (< {SMALL_N}); low power, wide intervals, read as descriptive"
    return None


def t_interval(values: Sequence[float] | np.ndarray, level: float = LEVEL) -> tuple[float | None, float | None]:
    """The t-based CI of the mean (None below two values)."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return None, None
    half = sps.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return finite(x.mean() - half), finite(x.mean() + half)


def describe(values: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """n, mean, SD, median, min, max and the 95% t-interval of the finite values."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    lo, hi = t_interval(x)
    return {
        "n": len(x),
        "mean": finite(x.mean()) if len(x) else None,
        "sd": finite(x.std(ddof=1)) if len(x) > 1 else None,
        "median": finite(np.median(x)) if len(x) else None,
        "min": finite(x.min()) if len(x) else None,
        "max": finite(x.max()) if len(x) else None,
        "ci95": [lo, hi],
    }


def wilson(successes: int, n: int, level: float = LEVEL) -> tuple[float | None, float | None]:
    """The Wilson score interval of ``successes`` out of ``n`` (None for n = 0)."""
    if n == 0:
        return None, None
    z = sps.norm.ppf(0.5 + level / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def success_rate(successes: Sequence[bool] | np.ndarray) -> dict[str, Any]:
    """A success rate pooled over trials with its Wilson 95% CI: the interval every rate in the report carries."""
    x = np.asarray(successes, float)
    x = x[np.isfinite(x)]
    wins, n = int(x.sum()), len(x)
    return {"trials": n, "successes": wins, "rate": wins / n if n else None, "wilson_ci95": list(wilson(wins, n))}


def bootstrap_ci(
    statistic: Callable[[np.ndarray], np.ndarray], data: np.ndarray, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float | None, float | None]:
    """Percentile bootstrap 95% CI of ``statistic`` over resampled rows of ``data`` (participants), seeded.

    ``statistic`` is vectorised: it takes the resamples stacked on a new first axis, shape
    ``(n_boot, *data.shape)``, and returns one value per resample (NaN where undefined). No interval
    (None) when fewer than two rows, or when most resamples leave the statistic undefined.
    """
    data = np.asarray(data, float)
    if len(data) < 2:
        return None, None
    idx = np.random.default_rng(seed).integers(0, len(data), size=(n_boot, len(data)))
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        draws = np.asarray(statistic(data[idx]), float)
    draws = draws[np.isfinite(draws)]
    if len(draws) < n_boot / 2:
        return None, None
    alpha = (1 - LEVEL) / 2
    return finite(np.quantile(draws, alpha)), finite(np.quantile(draws, 1 - alpha))


def spearman(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """Spearman's rho of the finite pairs, its two-sided p (scipy) and a Fisher-z 95% CI.

    The CI uses Bonett & Wright's (2000) standard error sqrt((1 + rho²/2) / (n - 3)), so it needs n > 3.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    n = len(x)
    out: dict[str, Any] = {"test": "Spearman", "n": n, "small_sample": small_sample(n, "pairs")}
    if n < 3:
        return out | {"skipped": f"needs at least three pairs, has {n}"}
    if np.all(x == x[0]) or np.all(y == y[0]):
        return out | {"skipped": "one of the two variables is constant: no rank correlation"}
    result = sps.spearmanr(x, y)
    rho = float(result.statistic)
    lo = hi = None
    if n > 3 and abs(rho) < 1:
        se = math.sqrt((1 + rho * rho / 2) / (n - 3))
        z, q = math.atanh(rho), sps.norm.ppf(0.5 + LEVEL / 2)
        lo, hi = math.tanh(z - q * se), math.tanh(z + q * se)
    return out | {"rho": finite(rho), "p": finite(result.pvalue), "ci95": [finite(lo), finite(hi)]}
