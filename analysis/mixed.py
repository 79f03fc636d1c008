"""Mixed models of the trials, each result a plain dict (JSON-ready) that states its n, its assumptions and
its confidence intervals, and says when its sample is small.

- :func:`mixed_model`: a linear mixed model (statsmodels ``MixedLM``, REML) with a random intercept per
  participant; singular fits, non-convergence and failures are diagnosed and reported, not raised.
- :func:`logistic_mixed_model`: the logistic mixed model of success (statsmodels ``BinomialBayesMixedGLM``,
  variational Bayes), which stays finite when a condition always or never succeeds.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as sps

from analysis.stats import LEVEL, finite, small_sample

__all__ = ["MIXED_ASSUMPTIONS", "logistic_mixed_model", "mixed_model"]

MIXED_ASSUMPTIONS = (
    "random intercept per participant, normally distributed; residuals normal with one variance",
    "trials independent given the participant; condition and position (block, from 0) as fixed effects",
    "Wald 95% CIs from the REML fit",
)


def _design(trials: pd.DataFrame, conditions: Sequence[str], reference: str) -> tuple[np.ndarray, list[str]]:
    others = [c for c in conditions if c != reference]
    columns = [np.ones(len(trials))] + [(trials["condition"] == c).to_numpy(float) for c in others]
    names = [f"intercept ({reference}, first block)"] + [f"{c} vs {reference}" for c in others]
    if trials["block"].nunique() > 1:
        columns.append(trials["block"].to_numpy(float))
        names.append("per block later in the order")
    return np.column_stack(columns), names


@dataclass
class _Model:
    """What both mixed models share: the data, the design, the report's header, and a quiet fit."""

    data: pd.DataFrame
    groups: np.ndarray
    exog: np.ndarray | None
    names: list[str]
    out: dict[str, Any]

    @classmethod
    def prepare(
        cls,
        trials: pd.DataFrame,
        outcome: str,
        conditions: Sequence[str],
        reference: str | None,
        header: Mapping[str, Any],
    ) -> _Model:
        data = trials[["participant_id", "condition", "block", outcome]].dropna()
        present = [c for c in conditions if (data["condition"] == c).any()]
        ref = reference if reference in present else (present[0] if present else None)
        data = data[data["condition"].isin(present)]
        groups = data["participant_id"].astype(int).to_numpy()
        out = {**header, "outcome": outcome, "reference": ref, "n_obs": len(data), "n_groups": len(set(groups))}
        out["notes"] = [f"no {outcome} under {c}: left out of the model" for c in conditions if c not in present]
        if ref is None or len(present) < 2 or len(set(groups)) < 2:
            out |= {"status": "skipped", "reason": "needs two conditions with data and two participants"}
            return cls(data, groups, None, [], out)
        exog, names = _design(data, present, ref)
        out["small_sample"] = small_sample(out["n_groups"], "participants (groups)")
        return cls(data, groups, exog, names, out)

    def fit(self, fit: Callable[[], Any]) -> Any | None:
        """Run ``fit`` with its warnings recorded in the report; None (and status ``failed``) if it raises."""
        with warnings.catch_warnings(record=True) as seen, np.errstate(all="ignore"):
            warnings.simplefilter("always")
            try:
                result = fit()
            except (np.linalg.LinAlgError, ValueError) as exc:
                result = None
                self.out |= {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
        self.out["warnings"] = sorted({str(w.message) for w in seen})
        return result


def mixed_model(
    trials: pd.DataFrame, outcome: str, conditions: Sequence[str], reference: str | None = None
) -> dict[str, Any]:
    """``outcome ~ condition + block + (1 | participant)`` on trial rows, by REML.

    Args:
        trials: one row per trial with ``participant_id``, ``condition``, ``block`` and ``outcome``.
        outcome: the column to model (e.g. ``completion_time_s``; rows where it is missing are left out).
        conditions: the conditions, in order; those without data are left out and say so.
        reference: the condition the others are compared with (default: the first present).

    Returns:
        ``status`` is ``ok``, ``singular`` (random-intercept variance at zero: the fixed effects are those of
        ordinary least squares), ``not converged``, ``degenerate`` (no residual variance: the outcome is
        constant within conditions, so no standard error exists), ``failed`` (with the error) or ``skipped``;
        warnings from the fit are listed.
    """
    import statsmodels.api as sm

    header = {
        "model": "linear mixed model (statsmodels MixedLM, REML)",
        "formula": f"{outcome} ~ condition + block + (1 | participant)",
        "assumptions": list(MIXED_ASSUMPTIONS),
    }
    m = _Model.prepare(trials, outcome, conditions, reference, header)
    if m.exog is None:
        return m.out
    y = m.data[outcome].to_numpy(float)
    fit = m.fit(lambda: sm.MixedLM(y, m.exog, groups=m.groups).fit(reml=True))
    out = m.out
    if fit is None:
        return out
    scale, group_var = float(fit.scale), float(np.asarray(fit.cov_re)[0, 0])
    bse = np.asarray(fit.bse_fe, float)
    if not np.isfinite(scale) or scale <= 1e-12 or not np.all(np.isfinite(bse)):
        status = "degenerate"
        out["reason"] = f"no residual variance: {outcome} does not vary within conditions, so nothing has an SE"
    elif group_var <= 1e-3 * scale or any("boundary" in w for w in out["warnings"]):
        status = "singular"
        out["reason"] = "random-intercept variance at (or near) zero: participants differ no more than the noise"
        if not fit.converged:
            out["reason"] += "; the optimiser did not converge either, as is usual at this boundary"
    elif not fit.converged:
        status = "not converged"
        out["reason"] = "the optimiser did not converge: read the estimates with care"
    else:
        status = "ok"
    ci = np.asarray(fit.conf_int(alpha=1 - LEVEL))[: len(m.names)]
    solid = status != "degenerate"
    out["fixed_effects"] = [
        {
            "term": name,
            "estimate": finite(fit.fe_params[i]),
            "se": finite(bse[i]) if solid else None,
            "ci95": [finite(ci[i, 0]), finite(ci[i, 1])] if solid else [None, None],
            "p": finite(fit.pvalues[i]) if solid else None,
        }
        for i, name in enumerate(m.names)
    ]
    return out | {"status": status, "random_intercept_var": finite(group_var), "residual_var": finite(scale)}


def logistic_mixed_model(
    trials: pd.DataFrame, outcome: str, conditions: Sequence[str], reference: str | None = None, prior_sd: float = 2.0
) -> dict[str, Any]:
    """Logistic mixed model of a 0/1 outcome with a random intercept per participant (variational Bayes).

    statsmodels' ``BinomialBayesMixedGLM``: normal priors with SD ``prior_sd`` on the fixed effects
    (log-odds) and SD 1 on the log-SD of the random intercept. Under complete separation (a condition
    that always or never succeeds) maximum likelihood has no finite answer; here the prior bounds the
    estimate, so read its sign and interval, not its size. Intervals are mean ± 1.96 posterior SD.
    """
    from statsmodels.genmod.bayes_mixed_glm import BinomialBayesMixedGLM

    header = {
        "model": "logistic mixed model (statsmodels BinomialBayesMixedGLM, variational Bayes)",
        "formula": f"logit P({outcome}) ~ condition + block + (1 | participant)",
        "prior_sd": prior_sd,
        "assumptions": [
            "random intercept per participant on the log-odds; trials independent given the participant",
            f"normal priors: SD {prior_sd} on each fixed effect (log-odds), SD 1 on the intercept's log-SD",
            "95% intervals are posterior mean ± 1.96 SD of the variational approximation",
        ],
    }
    m = _Model.prepare(trials, outcome, conditions, reference, header)
    if m.exog is None:
        return m.out
    ids = np.unique(m.groups)
    exog_vc = (m.groups[:, None] == ids[None, :]).astype(float)
    y = m.data[outcome].to_numpy(float)
    separated = [
        c for c in dict.fromkeys(m.data["condition"]) if m.data.loc[m.data["condition"] == c, outcome].nunique() == 1
    ]
    if separated:
        constant = ", ".join(separated)
        m.out["notes"].append(f"{outcome} is constant under {constant} (separation): the estimates lean on the prior")
    model = BinomialBayesMixedGLM(y, m.exog, exog_vc, np.zeros(len(ids), int), vcp_p=1.0, fe_p=prior_sd)
    fit = m.fit(lambda: model.fit_vb(rng=0))
    out = m.out
    if fit is None:
        return out
    converged = bool(getattr(fit.optim_retvals, "success", True))
    mean, sd = np.asarray(fit.fe_mean, float), np.asarray(fit.fe_sd, float)
    z = sps.norm.ppf(0.5 + LEVEL / 2)
    out["fixed_effects"] = [
        {
            "term": name,
            "log_odds": finite(mean[i]),
            "sd": finite(sd[i]),
            "ci95": [finite(mean[i] - z * sd[i]), finite(mean[i] + z * sd[i])],
            "odds_ratio": finite(np.exp(mean[i])),
            "odds_ratio_ci95": [finite(np.exp(mean[i] - z * sd[i])), finite(np.exp(mean[i] + z * sd[i]))],
        }
        for i, name in enumerate(m.names)
    ]
    out["random_intercept_sd"] = finite(np.exp(fit.vcp_mean[0]))
    return out | {"status": "ok" if converged else "not converged"}
