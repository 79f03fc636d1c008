"""``ioda power``: the power of the planned contrasts over a range of n, by simulation from a pilot.

For each planned contrast the pilot's trial-level mixed model (:mod:`analysis.mixed`, the contrast's
``b`` as the reference) gives the condition means, the block slope and the variance components;
for success, the logistic model's log-odds and random-intercept SDs. Studies of n participants in
the pilot's design (its layouts and repetitions, Williams orders) are drawn from them
(:mod:`analysis.simulation`), reduced to participant × condition means, and tested with the
contrast's planned test at alpha / m, m the size of its family (Bonferroni: Holm's first step, so
Holm's power is at least this). Questionnaire measures, one value per cell, use the cell-level model.
The power is the share of the simulated studies that reject, with its binomial SE.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy import stats as sps

from analysis.figures import condition_colour
from analysis.mixed import logistic_mixed_model, mixed_model
from analysis.simulation import Components, Design, simulate
from analysis.within import signflip_p
from study.analysis_plan import AnalysisPlan, Contrast

__all__ = ["DEFAULT_N", "PowerError", "figure", "pilot_model", "power"]

DEFAULT_N = (6, 12, 18, 24, 30, 36, 48, 60)
"""Sample sizes tried by default: multiples of the three-condition Williams square's six rows."""


class PowerError(Exception):
    """The pilot cannot give a power analysis (no plan, a contrast without data); one line."""


def _rows(measure: str, trials: pd.DataFrame, predictions: pd.DataFrame, measures: pd.DataFrame) -> pd.DataFrame:
    done = trials[trials["complete"]].assign(success=lambda t: t["success"].astype(float))
    if measure == "prediction_error":
        return predictions.rename(columns={"trial_number": "block"})
    if measure == "completion_time_s":
        return done[done["success"] == 1]
    if measure in ("success_rate", "trial_time_s", "path_length", "ood_fraction"):
        return done  # success is modelled as the trials' 0/1 ``success``
    return measures.assign(block=measures["position"].astype(float) - 1)  # a questionnaire: one value per cell


def _variance(res: Mapping[str, Any], key: str) -> float:
    return float((res.get("variance_components") or {}).get(key) or 0.0)


def pilot_model(
    contrast: Contrast,
    conditions: Sequence[str],
    trials: pd.DataFrame,
    predictions: pd.DataFrame,
    measures: pd.DataFrame,
) -> tuple[Design, Components, dict[str, Any]]:
    """The generative model of ``contrast``'s measure fitted on the pilot (see the module docstring).

    Raises:
        PowerError: the pilot's model of that measure could not be fitted.
    """
    measure = "success" if contrast.measure == "success_rate" else contrast.measure
    rows = _rows(contrast.measure, trials, predictions, measures)
    binary = contrast.measure == "success_rate"
    fit = (
        logistic_mixed_model(rows, measure, conditions, contrast.b)
        if binary
        else mixed_model(rows, measure, conditions, contrast.b)
    )
    effects = {f["term"]: f for f in fit.get("fixed_effects") or []}
    if not effects or fit.get("status") in ("skipped", "failed"):
        raise PowerError(f"the pilot's model of {contrast.measure} is {fit.get('status')}: {fit.get('reason', '')}")
    value = "log_odds" if binary else "estimate"
    intercept = next(f[value] for t, f in effects.items() if t.startswith("intercept"))
    means = {c: intercept + (effects.get(f"{c} vs {contrast.b}", {}).get(value) or 0.0) for c in conditions}
    slope = next((f[value] for t, f in effects.items() if t.startswith("per ")), 0.0) or 0.0
    if binary:
        sds = fit.get("random_effect_sd") or {}
        components = Components(
            sds.get("participant", 0.0) ** 2,
            sds.get("participant × condition", 0.0) ** 2,
            sds.get("layout", 0.0) ** 2,
            0.0,
        )
    else:
        components = Components(
            _variance(fit, "participant"),
            _variance(fit, "participant × condition"),
            _variance(fit, "layout"),
            _variance(fit, "residual"),
        )
    layouts = (
        int(rows["layout_index"].nunique()) if "layout_index" in rows and rows["layout_index"].notna().all() else 1
    )
    per_cell = rows.groupby(["participant_id", "condition"]).size()
    per_layout = max(1, round(float(per_cell.median()) / layouts)) if len(per_cell) else 1
    outcome = "binary" if binary else "gaussian"
    design = Design(tuple(conditions), layouts, per_layout, means, slope, outcome)
    return design, components, {"status": fit["status"], "effect": means[contrast.a] - means[contrast.b]}


def _p(d: np.ndarray, test: str) -> float:
    if test == "wilcoxon":
        if not np.any(d):
            return 1.0
        return signflip_p(d) if len(d) <= 13 else float(sps.wilcoxon(d).pvalue)
    sd = d.std(ddof=1)
    if sd == 0:
        return 0.0 if d.mean() != 0 else 1.0
    return float(2 * sps.t.sf(abs(d.mean() / (sd / math.sqrt(len(d)))), len(d) - 1))


def power(
    plan: AnalysisPlan,
    conditions: Sequence[str],
    trials: pd.DataFrame,
    predictions: pd.DataFrame,
    measures: pd.DataFrame,
    sizes: Sequence[int] = DEFAULT_N,
    replicates: int = 200,
    seed: int = 0,
) -> dict[str, Any]:
    """Power of every planned contrast at each n of ``sizes`` (planned correlations are not simulated)."""
    rng = np.random.default_rng(seed)
    families = (("primary", plan.primary_contrasts), ("secondary", plan.secondary_contrasts))
    results = []
    for family, contrasts in families:
        m = len(contrasts) + (len(plan.correlations) if family == "secondary" else 0)
        for contrast in contrasts:
            design, components, pilot = pilot_model(contrast, conditions, trials, predictions, measures)
            test, level = contrast.test or plan.test, plan.alpha / max(m, 1)
            curve = []
            for n in sizes:
                hits = 0
                with warnings.catch_warnings(), np.errstate(all="ignore"):
                    warnings.simplefilter("ignore")
                    for _ in range(replicates):
                        data = simulate(design, components, n, rng)
                        cells = data.pivot_table(index="participant_id", columns="condition", values="y")
                        hits += _p((cells[contrast.a] - cells[contrast.b]).to_numpy(float), test) < level
                share = hits / replicates
                curve.append({"n": n, "power": share, "se": math.sqrt(share * (1 - share) / replicates)})
            results.append(
                {"contrast": contrast.name, "family": family, "test": test, "alpha_per_test": level}
                | {"pilot": pilot | {"components": components.__dict__, "means": dict(design.means)}}
                | {"power": curve}
            )
    skipped = [r.name for r in plan.correlations]
    return {
        "replicates": replicates,
        "seed": seed,
        "sizes": list(sizes),
        "contrasts": results,
        "not_simulated": skipped,
    }


def figure(result: Mapping[str, Any]) -> Figure:
    """Power against n, one line per planned contrast, with the 0.8 convention marked."""
    fig = Figure(figsize=(8.5, 5), layout="constrained")
    ax = fig.subplots()
    for i, c in enumerate(result["contrasts"]):
        n = [p["n"] for p in c["power"]]
        pw = np.array([p["power"] for p in c["power"]])
        se = np.array([p["se"] for p in c["power"]])
        style = "-o" if c["family"] == "primary" else "--s"
        colour = condition_colour(c["contrast"].split(": ")[1].split(" − ")[1], i + 3)
        ax.errorbar(
            n, pw, yerr=1.96 * se, fmt=style, color=colour, capsize=3, ms=4, label=f"{c['contrast']} ({c['test']})"
        )
    ax.axhline(0.8, color="0.5", ls=":", lw=1)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("participants (n)")
    ax.set_ylabel("power at alpha / family size")
    ax.grid(color="0.92")
    ax.legend(fontsize=8, frameon=False, loc="lower right")
    ax.set_title(
        f"Power of the planned contrasts, simulated from the pilot ({result['replicates']} studies per n, "
        f"seed {result['seed']})\nsolid: primary family, dashed: secondary; bars: 95% Monte Carlo intervals",
        fontsize=9,
    )
    return fig


def write(result: Mapping[str, Any], out: Path) -> dict[str, Path]:
    """``power.json`` and ``power.png`` in ``out``."""
    from analysis.figures import save
    from analysis.json_values import write_json

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "power.json", result)
    return {"json": out / "power.json", "figure": save(figure(result), out / "power.png")}
