"""The statistics against scipy and statsmodels, and against textbook formulas, on fixed data."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest
import scipy.stats as sps
import statsmodels.formula.api as smf
from statsmodels.genmod.bayes_mixed_glm import BinomialBayesMixedGLM
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import proportion_confint

from analysis import mixed, stats, within
from analysis.simulation import Components, Design, simulate

# participants × conditions, no ties within a participant (Friedman's and Kendall's textbook case)
TABLE = pd.DataFrame(
    {
        "naive": [3.1, 2.0, 4.4, 1.2, 3.3, 2.8, 2.2, 3.9],
        "ioda": [5.0, 4.1, 4.0, 3.3, 6.1, 4.4, 3.0, 5.2],
        "always-project": [4.2, 4.0, 5.5, 2.4, 5.0, 3.1, 3.6, 4.9],
    },
    index=pd.Index(range(1, 9), name="participant_id"),
)


def test_friedman_equals_scipy_and_kendalls_w_the_rank_sum_formula() -> None:
    result = within.friedman(TABLE)
    expected = sps.friedmanchisquare(*TABLE.to_numpy().T)
    assert result["statistic"] == pytest.approx(expected.statistic) and result["p"] == pytest.approx(expected.pvalue)
    n, k = TABLE.shape
    ranks = TABLE.rank(axis=1).sum()
    s = ((ranks - ranks.mean()) ** 2).sum()
    assert result["kendalls_w"] == pytest.approx(12 * s / (n**2 * (k**3 - k)))  # Kendall's W without ties
    assert (result["n"], result["k"], result["df"]) == (8, 3, 2) and result["small_sample"]
    lo, hi = result["kendalls_w_ci95"]
    assert 0 <= lo <= result["kendalls_w"] <= hi <= 1


def test_vectorised_friedman_equals_scipy_with_ties() -> None:
    rng = np.random.default_rng(3)
    data = rng.integers(0, 4, size=(50, 7, 4)).astype(float)  # many ties
    ours = within.friedman_chi2(data)
    for d, value in zip(data, ours, strict=True):
        assert value == pytest.approx(sps.friedmanchisquare(*d.T).statistic)


def test_friedman_skips_what_it_cannot_test() -> None:
    assert "skipped" in within.friedman(TABLE[["naive", "ioda"]])  # two conditions
    assert "skipped" in within.friedman(TABLE.iloc[:1])
    flat = pd.DataFrame({"a": [1.0, 2.0], "b": [1.0, 2.0], "c": [1.0, 2.0]})
    assert "skipped" in within.friedman(flat)


def test_wilcoxon_pairs_equal_scipy_with_holm_and_rank_biserial() -> None:
    pairs = within.wilcoxon_pairs(TABLE)
    assert [(p["a"], p["b"]) for p in pairs] == [
        ("naive", "ioda"),
        ("naive", "always-project"),
        ("ioda", "always-project"),
    ]
    raw = []
    for p in pairs:
        d = (TABLE[p["a"]] - TABLE[p["b"]]).to_numpy()
        expected = sps.wilcoxon(d)
        assert p["statistic"] == pytest.approx(expected.statistic) and p["p"] == pytest.approx(expected.pvalue)
        ranks = sps.rankdata(np.abs(d))
        plus, minus = ranks[d > 0].sum(), ranks[d < 0].sum()
        assert (p["w_plus"], p["w_minus"]) == (plus, minus)
        assert p["rank_biserial"] == pytest.approx((plus - minus) / (plus + minus))
        assert p["median_difference"] == pytest.approx(np.median(d)) and p["n"] == 8
        raw.append(expected.pvalue)
    assert [p["p_holm"] for p in pairs] == pytest.approx(list(multipletests(raw, method="holm")[1]))
    order = np.argsort(raw)  # Holm by hand: the i-th smallest times (m - i), kept monotone, capped at 1
    by_hand = np.minimum(1, np.maximum.accumulate(np.array(raw)[order] * (3 - np.arange(3))))
    assert np.array([p["p_holm"] for p in pairs])[order] == pytest.approx(by_hand)
    assert pairs[0]["rank_biserial"] < 0  # naive lower than ioda for most participants


def test_rank_biserial_by_hand() -> None:
    assert within.rank_biserial(np.array([1.0, 2.0, 3.0, -4.0])) == pytest.approx((6 - 4) / 10)
    assert within.rank_biserial(np.array([0.0, 1.0, 2.0])) == 1.0  # zeros dropped
    assert math.isnan(within.rank_biserial(np.zeros(3)))
    batch = within.rank_biserial(np.array([[1.0, 2.0, 3.0, -4.0], [-1.0, -1.0, 0.0, 2.0]]))
    assert batch == pytest.approx([0.2, (3 - 3) / 6])


def test_a_pair_with_no_difference_is_reported_not_raised() -> None:
    same = pd.DataFrame({"a": [1.0, 2.0, 3.0], "b": [1.0, 2.0, 3.0]})
    (pair,) = within.wilcoxon_pairs(same)
    assert pair["p"] == 1.0 and pair["n_nonzero"] == 0 and pair["rank_biserial"] is None


def test_describe_and_wilson_equal_scipy_and_statsmodels() -> None:
    x = TABLE["ioda"].to_numpy()
    d = stats.describe(x)
    lo, hi = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert d["ci95"] == pytest.approx([lo, hi]) and d["sd"] == pytest.approx(x.std(ddof=1)) and d["n"] == 8
    assert stats.describe([np.nan, 1.0])["ci95"] == [None, None]
    for k, n in ((0, 9), (3, 9), (9, 9), (17, 40)):
        assert stats.wilson(k, n) == pytest.approx(proportion_confint(k, n, method="wilson"))
    rate = stats.success_rate([True] * 29 + [False])
    assert rate["rate"] == pytest.approx(29 / 30) and rate["wilson_ci95"][1] <= 1  # never above 1


def test_spearman_equals_scipy_with_a_fisher_z_interval() -> None:
    x = TABLE["naive"].to_numpy()
    y = TABLE["ioda"].to_numpy() ** 2
    result = stats.spearman(x, y)
    expected = sps.spearmanr(x, y)
    assert result["rho"] == pytest.approx(expected.statistic) and result["p"] == pytest.approx(expected.pvalue)
    r, n = expected.statistic, len(x)
    se = math.sqrt((1 + r * r / 2) / (n - 3))
    z = sps.norm.ppf(0.975)
    assert result["ci95"] == pytest.approx([math.tanh(math.atanh(r) - z * se), math.tanh(math.atanh(r) + z * se)])
    assert result["n"] == 8 and result["small_sample"]
    assert "skipped" in stats.spearman([1.0, 1.0, 1.0, 1.0], [1.0, 2.0, 3.0, 4.0])
    assert stats.spearman([1.0, 2.0, np.nan, 4.0], [1.0, 2.0, 3.0, 4.0])["n"] == 3


def _trials(seed: int = 0, participants: int = 12) -> pd.DataFrame:
    """Trial rows: each participant does every condition in one block of three layouts; ioda 1 s faster, naive
    fails more; every block has a level of its own (the participant × condition variance)."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(participants):
        level = rng.normal(0, 0.5)
        for block, cond in enumerate(np.roll(["naive", "ioda", "always-project"], p)):
            cell = rng.normal(0, 0.3)
            for layout in range(3):
                time = 5 + level + cell + (-1.0 if cond == "ioda" else 0.0) + 0.2 * block + 0.3 * layout
                win = rng.random() < {"naive": 0.3, "ioda": 0.9, "always-project": 0.7}[cond]
                rows.append(
                    {"participant_id": p, "condition": cond, "block": block, "layout_index": layout}
                    | {"time": time + rng.normal(0, 0.3), "success": float(win)}
                )
    return pd.DataFrame(rows)


NAMES = {
    "intercept (ioda, first block)": "Intercept",
    "naive vs ioda": "C(condition, Treatment('ioda'))[T.naive]",
    "always-project vs ioda": "C(condition, Treatment('ioda'))[T.always-project]",
    "per block later in the order": "block",
}
FORMULA = "time ~ C(condition, Treatment('ioda')) + block"


def test_mixed_model_equals_statsmodels_formula_fit_with_crossed_random_effects() -> None:
    data = _trials().assign(cell=lambda d: d["participant_id"].astype(str) + ":" + d["condition"])
    ours = mixed.mixed_model(data, "time", ["naive", "ioda", "always-project"], reference="ioda")
    vc = {"participant": "0 + C(participant_id)", "cell": "0 + C(cell)", "layout": "0 + C(layout_index)"}
    fit = smf.mixedlm(FORMULA, data, groups=np.ones(len(data)), re_formula="0", vc_formula=vc).fit(reml=True)
    effects = {f["term"]: f for f in ours["fixed_effects"]}
    for ours_name, theirs in NAMES.items():
        assert effects[ours_name]["estimate"] == pytest.approx(fit.params[theirs], rel=1e-3)
        assert effects[ours_name]["se"] == pytest.approx(fit.bse[theirs], rel=1e-2)
    naive = effects["naive vs ioda"]
    assert naive["df"] == 11 and effects["intercept (ioda, first block)"]["df"] is None  # n − 1 for condition terms
    q = sps.t.ppf(0.975, 11)
    assert naive["ci95"] == pytest.approx([naive["estimate"] - q * naive["se"], naive["estimate"] + q * naive["se"]])
    assert naive["p"] == pytest.approx(2 * sps.t.sf(abs(naive["estimate"] / naive["se"]), 11))
    assert ours["status"] == "ok" and ours["n_obs"] == len(data) and ours["n_groups"] == 12
    assert ours["random_effects"] == ["participant", "participant × condition", "layout"]
    assert naive["estimate"] > 0  # ioda was simulated 1 s faster
    components = ours["variance_components"]
    assert components["participant × condition"] > 0.02 and components["layout"] > 0.01


def test_the_intercept_only_structure_is_the_one_the_analysis_had() -> None:
    data = _trials()
    ours = mixed.mixed_model(data, "time", ["naive", "ioda"], "ioda", random=mixed.INTERCEPT_ONLY, dof="normal")
    two = data[data["condition"].isin(["naive", "ioda"])]
    fit = smf.mixedlm(FORMULA, two, groups=two["participant_id"]).fit(reml=True)
    naive = next(f for f in ours["fixed_effects"] if f["term"] == "naive vs ioda")
    theirs = "C(condition, Treatment('ioda'))[T.naive]"
    assert naive["estimate"] == pytest.approx(fit.params[theirs], rel=1e-4)
    assert naive["se"] == pytest.approx(fit.bse[theirs], rel=1e-3) and naive["df"] is None
    assert naive["p"] == pytest.approx(fit.pvalues[theirs], rel=1e-3)


def test_mixed_model_of_a_balanced_design_recovers_the_mean_difference() -> None:
    # one block, every participant every condition equally often: the GLS estimate is the difference of means
    data = _trials(seed=5).assign(block=0)
    ours = mixed.mixed_model(data, "time", ["naive", "ioda"], reference="ioda")
    naive = next(f for f in ours["fixed_effects"] if f["term"] == "naive vs ioda")
    means = data[data["condition"].isin(["naive", "ioda"])].groupby("condition")["time"].mean()
    assert naive["estimate"] == pytest.approx(means["naive"] - means["ioda"], rel=1e-6)
    assert ours["notes"] == [] and len(ours["fixed_effects"]) == 2  # no block term: a single block


def test_a_planted_condition_effect_is_recovered_within_the_models_interval() -> None:
    design = Design(means={"naive": 0.5}, layouts=3)
    data = simulate(design, Components(), 18, np.random.default_rng(2))
    ours = mixed.mixed_model(data, "y", ["naive", "ioda", "always-project"], "ioda")
    naive = next(f for f in ours["fixed_effects"] if f["term"] == "naive vs ioda")
    assert naive["ci95"][0] < 0.5 < naive["ci95"][1] and naive["ci95"][0] > 0


def test_mixed_model_reports_singular_degenerate_and_constant_outcomes() -> None:
    data = _trials(seed=1)
    # noise centred within each participant: the participants' levels differ by less than nothing,
    # so the participant variance lands on its boundary, zero
    noise = pd.Series(np.random.default_rng(0).normal(0, 0.3, len(data)))
    noise -= noise.groupby(data["participant_id"]).transform("mean")
    data["flat"] = 5 + (data["condition"] == "naive") * 1.0 + noise
    singular = mixed.mixed_model(data, "flat", ["naive", "ioda", "always-project"], reference="ioda")
    assert singular["status"] == "singular" and "participant" in singular["reason"]
    assert singular["fixed_effects"][1]["se"] is not None
    constant = mixed.mixed_model(data.assign(c=(data["condition"] == "naive") * 1.0), "c", ["naive", "ioda"])
    assert constant["status"] == "degenerate" and all("se" not in f for f in constant["fixed_effects"])
    one = mixed.mixed_model(data[data["condition"] == "ioda"], "time", ["naive", "ioda"])
    assert one["status"] == "skipped" and one["notes"] == ["no time under naive: left out of the model"]


def test_an_outcome_that_never_varies_is_skipped_by_both_models_without_a_warning() -> None:
    data = _trials(seed=3).assign(success=1.0)  # the all-success pilot
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing may reach stderr
        logistic = mixed.logistic_mixed_model(data, "success", ["naive", "ioda"], "ioda")
        linear = mixed.mixed_model(data, "success", ["naive", "ioda"], "ioda")
        fitted = mixed.mixed_model(_trials(seed=1), "time", ["naive", "ioda", "always-project"], "ioda")
    assert logistic["status"] == linear["status"] == "skipped" and "1 in every row" in logistic["reason"]
    assert isinstance(fitted["warnings"], list)  # the fit's own warnings are recorded, not raised


def test_logistic_mixed_model_equals_statsmodels_and_finds_the_simulated_direction() -> None:
    data = _trials(seed=2)
    ours = mixed.logistic_mixed_model(data, "success", ["naive", "ioda", "always-project"], reference="ioda")
    exog = np.column_stack(
        [np.ones(len(data)), data["condition"] == "naive", data["condition"] == "always-project", data["block"]]
    ).astype(float)
    cells = data["participant_id"].astype(str) + data["condition"]
    parts = [pd.get_dummies(data[c]).to_numpy(float) for c in ("participant_id", "layout_index")]
    parts.insert(1, pd.get_dummies(cells).to_numpy(float))
    ident = np.concatenate([np.full(x.shape[1], i) for i, x in enumerate(parts)])
    fit = BinomialBayesMixedGLM(data["success"], exog, np.hstack(parts), ident, vcp_p=1, fe_p=2).fit_vb(rng=0)
    assert [f["log_odds"] for f in ours["fixed_effects"]] == pytest.approx(list(fit.fe_mean), rel=1e-6)
    assert [f["sd"] for f in ours["fixed_effects"]] == pytest.approx(list(fit.fe_sd), rel=1e-6)
    naive = ours["fixed_effects"][1]
    assert naive["term"] == "naive vs ioda" and naive["ci95"][1] < 0  # naive succeeds less, clearly
    assert naive["odds_ratio"] == pytest.approx(math.exp(naive["log_odds"]))
    assert ours["status"] == "ok" and set(ours["random_effect_sd"]) == {
        "participant",
        "participant × condition",
        "layout",
    }


def test_within_subjects_drops_a_condition_without_values() -> None:
    long = TABLE.reset_index().melt(id_vars="participant_id", var_name="condition", value_name="y")
    long.loc[long["condition"] == "always-project", "y"] = np.nan
    long.loc[(long["participant_id"] == 1) & (long["condition"] == "naive"), "y"] = np.nan
    result = within.within_subjects(long, "y", ["naive", "ioda", "always-project"])
    assert result["missing_conditions"] == ["always-project"] and result["conditions"] == ["naive", "ioda"]
    assert result["n"] == 7 and result["participants_excluded"] == 1
    assert "skipped" in result["friedman"] and len(result["pairwise"]) == 1
    d = (TABLE["naive"] - TABLE["ioda"]).iloc[1:]
    assert result["pairwise"][0]["p"] == pytest.approx(sps.wilcoxon(d).pvalue)


def test_bootstrap_is_seeded() -> None:
    d = (TABLE["naive"] - TABLE["ioda"]).to_numpy()
    assert stats.bootstrap_ci(lambda x: np.median(x, axis=-1), d) == stats.bootstrap_ci(
        lambda x: np.median(x, axis=-1), d
    )
    assert stats.bootstrap_ci(lambda x: np.median(x, axis=-1), d[:1]) == (None, None)


def test_holm_equals_statsmodels() -> None:
    raw = [0.01, 0.04, 0.03, 0.2, 0.005]
    assert within.holm(raw) == pytest.approx(list(multipletests(raw, method="holm")[1]))
    assert within.holm([0.02, None, 0.04]) == pytest.approx([0.04, None, 0.04])


def test_the_sign_flip_p_equals_scipys_permutation_p_with_ties_and_zeros() -> None:
    rng = np.random.default_rng(7)
    for n in (2, 3, 5, 8, 10, 10, 11, 13):
        d = rng.integers(-3, 4, size=n).astype(float)  # ties and zeros
        if not d.any():
            continue
        assert within.signflip_p(d) == pytest.approx(sps.wilcoxon(d).pvalue), d
    tied = pd.DataFrame({"a": [1.0, 2.0, 2.0, 3.0, 1.0, 0.0], "b": [0.0, 1.0, 1.0, 1.0, 1.0, 1.0]})
    (pair,) = within.wilcoxon_pairs(tied)
    assert pair["p"] == pytest.approx(sps.wilcoxon(tied["a"] - tied["b"]).pvalue)
    assert pair["method"].startswith("exhaustive")
