"""Mixed models of the trials, each result a plain dict (JSON-ready) that states its n, its assumptions, its
random effects, its degrees of freedom and its confidence intervals, and says when its sample is small.

- :func:`mixed_model`: a linear mixed model (statsmodels ``MixedLM``, REML) with crossed random intercepts
  for the participant, the participant × condition cell and the layout; singular fits, non-convergence
  and failures are diagnosed and reported, not raised.
- :func:`logistic_mixed_model`: the logistic mixed model of success (statsmodels ``BinomialBayesMixedGLM``,
  variational Bayes) with the same random effects, which stays finite when a condition always or never
  succeeds.

Why the participant × condition term: each participant meets each condition in one block, so whatever
makes a participant better or worse in one block (a good day, a strategy) is shared by that block's
trials. A model without it counts the trials of a block as independent evidence about the condition,
and its condition tests are too liberal (``ioda bench-models`` measures by how much).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy import stats as sps

from analysis.stats import LEVEL, finite, small_sample

__all__ = ["FULL", "INTERCEPT_ONLY", "Component", "Dof", "logistic_mixed_model", "mixed_model"]

Component = Literal["participant", "participant:condition", "layout"]
FULL: tuple[Component, ...] = ("participant", "participant:condition", "layout")
"""The random intercepts of the report's models."""
INTERCEPT_ONLY: tuple[Component, ...] = ("participant",)
"""The structure the analysis had before: a participant intercept only (too liberal; kept for the benchmark)."""
Dof = Literal["participants", "cells", "normal"]
_LABELS = {"participant": "participant", "participant:condition": "participant × condition", "layout": "layout"}
_ORDER_TERMS = {"block": "per block later in the order", "trial_number": "per prediction later in the phase"}


@contextlib.contextmanager
def captured(out: dict[str, Any]) -> Iterator[None]:
    """Record every warning raised inside (statsmodels' RuntimeWarnings included) in ``out["warnings"]``."""
    with warnings.catch_warnings(record=True) as seen, np.errstate(all="ignore"):
        warnings.simplefilter("always")
        yield
    out["warnings"] = sorted({*out.get("warnings", []), *(str(w.message) for w in seen)})


def _indicators(codes: np.ndarray) -> np.ndarray:
    _, index = np.unique(codes, return_inverse=True)
    return np.eye(index.max() + 1)[index]


@dataclass
class _Model:
    """What both mixed models share: the data, the design, the random effects and the report's header."""

    data: pd.DataFrame
    exog: np.ndarray | None
    names: list[str]
    cell_level: list[bool]
    """Per fixed effect: constant within every participant × condition cell (tested in that stratum)."""
    components: dict[str, np.ndarray]
    out: dict[str, Any]
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def prepare(
        cls,
        rows: pd.DataFrame,
        outcome: str,
        conditions: Sequence[str],
        reference: str | None,
        header: Mapping[str, Any],
        order: str,
        random: Sequence[Component],
    ) -> _Model:
        have = [c for c in ("participant_id", "condition", order, "layout_index", outcome) if c in rows]
        data = rows[have].dropna(subset=["participant_id", "condition", outcome])
        present = [c for c in conditions if (data["condition"] == c).any()]
        ref = reference if reference in present else (present[0] if present else None)
        data = data[data["condition"].isin(present)].reset_index(drop=True)
        people = data["participant_id"].astype(int).to_numpy()
        out = {**header, "outcome": outcome, "reference": ref, "n_obs": len(data), "n_groups": len(set(people))}
        out["notes"] = [f"no {outcome} under {c}: left out of the model" for c in conditions if c not in present]
        blank = cls(data, None, [], [], {}, out)
        if ref is None or len(present) < 2 or len(set(people)) < 2:
            out |= {"status": "skipped", "reason": "needs two conditions with data and two participants"}
            return blank
        y = data[outcome].to_numpy(float)
        if np.ptp(y) == 0:
            out |= {"status": "skipped", "reason": f"{outcome} is {y[0]:g} in every row: there is nothing to model"}
            return blank
        others = [c for c in present if c != ref]
        first = "first block" if order == "block" else "first prediction"
        columns = [np.ones(len(data))] + [(data["condition"] == c).to_numpy(float) for c in others]
        names = [f"intercept ({ref}, {first})"] + [f"{c} vs {ref}" for c in others]
        cell_level = [False] + [True] * len(others)
        if order in data and data[order].nunique() > 1:
            columns.append(data[order].to_numpy(float))
            names.append(_ORDER_TERMS.get(order, f"per {order}"))
            cell = data.groupby(["participant_id", "condition"])[order].nunique().max() == 1
            cell_level.append(bool(cell))
        cells = (data["participant_id"].astype(str) + ":" + data["condition"].astype(str)).to_numpy()
        codes = {"participant": people, "participant:condition": cells}
        if "layout_index" in data and data["layout_index"].notna().all():
            codes["layout"] = data["layout_index"].astype(int).to_numpy()
        components: dict[str, np.ndarray] = {}
        for name in random:
            levels = len(np.unique(codes[name])) if name in codes else 0
            if name not in codes:
                out["notes"].append(f"no {_LABELS[name]} column: that random intercept is left out")
            elif levels < 2 or levels == len(data):
                why = "one level" if levels < 2 else "one row per level, the same as the residual"
                out["notes"].append(f"{_LABELS[name]} has {why}: that random intercept is left out")
            else:
                components[name] = codes[name]
        out["random_effects"] = [_LABELS[name] for name in components]
        out["small_sample"] = small_sample(out["n_groups"], "participants (groups)")
        return cls(data, np.column_stack(columns), names, cell_level, components, out, y)

    def df(self, dof: Dof) -> list[float | None]:
        """Degrees of freedom of each fixed effect's t-test (None: the normal distribution).

        Cell-level terms (condition, block) are tested against the participant × condition stratum.
        ``participants``: each contrast is estimated within participants, so with no assumption about how
        the conditions' variances and correlations compare it has the paired t-test's n − 1.
        ``cells``: the stratum's pooled df, cells − participants − cell-level terms (between-within;
        exact under compound symmetry only). ``normal``: Wald z throughout. Terms that vary within cells
        and the intercept always use the normal. ``ioda bench-models`` measures all three.
        """
        n = self.out["n_groups"]
        if dof == "normal":
            return [None] * len(self.names)
        if dof == "cells":
            cells = self.data.groupby(["participant_id", "condition"]).ngroups
            pooled = float(cells - n - sum(self.cell_level))
            return [pooled if cell else None for cell in self.cell_level]
        return [float(n - 1) if cell else None for cell in self.cell_level]


def _tests(
    names: Sequence[str], estimates: np.ndarray, se: np.ndarray, dfs: Sequence[float | None]
) -> list[dict[str, Any]]:
    rows = []
    for name, b, s, df in zip(names, estimates, se, dfs, strict=True):
        dist = sps.t(df) if df is not None else sps.norm()
        q = dist.ppf(0.5 + LEVEL / 2)
        p = 2 * dist.sf(abs(b / s)) if s > 0 else None
        row = {
            "term": name,
            "estimate": finite(b),
            "se": finite(s),
            "df": df,
            "ci95": [finite(b - q * s), finite(b + q * s)],
        }
        rows.append(row | {"p": finite(p)})
    return rows


MIXED_ASSUMPTIONS = (
    "random intercepts (normal, independent): participant, participant × condition cell, layout (crossed)",
    "residuals normal with one variance; trials independent given the random effects",
    "condition and position (block, from 0) as fixed effects; REML fit",
    "t-tests and t 95% CIs of the condition and block terms with the paired test's n − 1 degrees of freedom",
)


def mixed_model(
    rows: pd.DataFrame,
    outcome: str,
    conditions: Sequence[str],
    reference: str | None = None,
    *,
    order: str = "block",
    random: Sequence[Component] = FULL,
    dof: Dof = "participants",
) -> dict[str, Any]:
    """``outcome ~ condition + order + (1 | participant) + (1 | participant:condition) + (1 | layout)``, REML.

    Args:
        rows: one row per trial (or prediction) with ``participant_id``, ``condition``, ``order``,
            ``layout_index`` and ``outcome``.
        outcome: the column to model (rows where it is missing are left out).
        conditions: the conditions, in order; those without data are left out and say so.
        reference: the condition the others are compared with (default: the first present).
        order: the column of the linear order term (``block`` for teleop trials, ``trial_number`` for predictions).
        random: the random intercepts (a component with one level, or one row per level, is left out and noted).
        dof: ``participants`` tests the condition and block terms with t(n − 1); ``cells`` with the pooled
            between-within df; ``normal`` with Wald z, as the analysis did before (see :meth:`_Model.df`).

    Returns:
        ``status`` is ``ok``, ``singular`` (a variance component at zero: the model is the simpler one
        without it), ``not converged``, ``degenerate`` (no residual variance: nothing has an SE),
        ``failed`` (with the error) or ``skipped``; warnings from the fit are listed.
    """
    import statsmodels.api as sm
    from statsmodels.regression.mixed_linear_model import VCSpec

    terms = " + ".join(f"(1 | {c})" for c in random)
    header = {
        "model": "linear mixed model (statsmodels MixedLM, REML)",
        "formula": f"{outcome} ~ condition + {order} + {terms}",
        "assumptions": list(MIXED_ASSUMPTIONS),
    }
    m = _Model.prepare(rows, outcome, conditions, reference, header, order, random)
    out = m.out
    if m.exog is None:
        return out
    with captured(out):
        mats = [_indicators(codes) for codes in m.components.values()]
        vc = VCSpec(list(m.components), [[list(range(x.shape[1]))] for x in mats], [[x] for x in mats])
        try:
            fit = sm.MixedLM(m.y, m.exog, groups=np.zeros(len(m.y)), exog_vc=vc).fit(reml=True)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return out | {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
        scale = float(fit.scale)
        variances = dict(zip(m.components, np.asarray(fit.vcomp, float), strict=True))
        bse = np.asarray(fit.bse_fe, float)
        out["variance_components"] = {_LABELS[k]: finite(v) for k, v in variances.items()} | {"residual": finite(scale)}
        if not np.isfinite(scale) or scale <= 1e-12 or not np.all(np.isfinite(bse)):
            out["reason"] = f"no residual variance: {outcome} does not vary within conditions, so nothing has an SE"
            out["fixed_effects"] = [
                {"term": n, "estimate": finite(b)} for n, b in zip(m.names, fit.fe_params, strict=True)
            ]
            return out | {"status": "degenerate"}
        zero = [_LABELS[k] for k, v in variances.items() if v <= 1e-3 * scale]
        if zero:
            status = "singular"
            out["reason"] = f"variance at (or near) zero: {', '.join(zero)}; the fit is that of the model without it"
        elif not fit.converged:
            status = "not converged"
            out["reason"] = "the optimiser did not converge: read the estimates with care"
        else:
            status = "ok"
        out["fixed_effects"] = _tests(m.names, np.asarray(fit.fe_params, float), bse, m.df(dof))
    return out | {"status": status}


def logistic_mixed_model(
    rows: pd.DataFrame,
    outcome: str,
    conditions: Sequence[str],
    reference: str | None = None,
    prior_sd: float = 2.0,
    *,
    random: Sequence[Component] = FULL,
) -> dict[str, Any]:
    """Logistic mixed model of a 0/1 outcome with the random intercepts of ``random`` (variational Bayes).

    statsmodels' ``BinomialBayesMixedGLM``: normal priors with SD ``prior_sd`` on the fixed effects
    (log-odds) and SD 1 on each random intercept's log-SD. Under complete separation (a condition that
    always or never succeeds) maximum likelihood has no finite answer; here the prior bounds the
    estimate, so read its sign and interval, not its size. Intervals are mean ± 1.96 posterior SD; a
    posterior has no degrees of freedom. An outcome that never varies is ``skipped``, not fitted.
    """
    from statsmodels.genmod.bayes_mixed_glm import BinomialBayesMixedGLM

    terms = " + ".join(f"(1 | {c})" for c in random)
    header = {
        "model": "logistic mixed model (statsmodels BinomialBayesMixedGLM, variational Bayes)",
        "formula": f"logit P({outcome}) ~ condition + block + {terms}",
        "prior_sd": prior_sd,
        "assumptions": [
            "random intercepts on the log-odds: participant, participant × condition cell, layout (crossed)",
            "trials independent given the random effects",
            f"normal priors: SD {prior_sd} on each fixed effect (log-odds), SD 1 on each intercept's log-SD",
            "95% intervals are posterior mean ± 1.96 SD of the variational approximation (no degrees of freedom)",
        ],
    }
    m = _Model.prepare(rows, outcome, conditions, reference, header, "block", random)
    out = m.out
    if m.exog is None:
        return out
    separated = [c for c, g in m.data.groupby("condition", sort=False)[outcome] if g.nunique() == 1]
    if separated:
        constant = ", ".join(separated)
        out["notes"].append(f"{outcome} is constant under {constant} (separation): the estimates lean on the prior")
    with captured(out):
        mats = [_indicators(codes) for codes in m.components.values()]
        ident = np.concatenate([np.full(x.shape[1], i) for i, x in enumerate(mats)]).astype(int)
        try:
            model = BinomialBayesMixedGLM(m.y, m.exog, np.hstack(mats), ident, vcp_p=1.0, fe_p=prior_sd)
            fit = model.fit_vb(rng=0)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return out | {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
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
        sds = np.exp(np.asarray(fit.vcp_mean, float))
        out["random_effect_sd"] = {_LABELS[k]: finite(s) for k, s in zip(m.components, sds, strict=True)}
    return out | {"status": "ok" if converged else "not converged"}
