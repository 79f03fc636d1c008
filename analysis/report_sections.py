"""The report's sections on the participant flow, the planned tests, the mixed models, alignment against
performance, carry-over and learning, and the codebook (``analysis.report`` puts the page together)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from analysis._html import _ci, _e, _flag, _list, _num, _p, _table

if TYPE_CHECKING:
    from analysis.analyze import Analysis

__all__ = ["alignment", "carry_over", "codebook", "flow", "models", "planned"]

MODELS = (
    ("success_logistic", "Task success: logistic mixed model"),
    ("success_linear", "Task success: linear probability mixed model"),
    ("completion_time", "Completion time (successful trials): linear mixed model"),
    ("prediction_error", "Prediction error (each prediction): linear mixed model"),
)


def flow(result: Analysis) -> str:
    f = result.stats["participant_flow"]
    rows = [[_e(s["stage"]), s["n"], _e(s["note"])] for s in f["stages"]]
    out = _table(["stage", "participants", ""], rows)
    if f["excluded"]:
        out += "<p>Left out, and why:</p>" + _table(
            ["reason", "participants"], [[_e(x["reason"]), x["n"]] for x in f["excluded"]]
        )
    if f["withdrawn_status"]:
        out += (
            f"<p class='meta'>Status of the withdrawn when they withdrew: {_e(', '.join(f['withdrawn_status']))}.</p>"
        )
    return out


def _decision(res: Mapping[str, Any]) -> str:
    if res.get("skipped"):
        return "–"
    if not res.get("confirmatory"):
        return "<span class='small'>gate closed: exploratory</span>"
    return "<b class='ok'>rejected</b>" if res.get("rejected") else "not rejected"


def _contrast_row(res: Mapping[str, Any]) -> list[Any]:
    name = f"{_e(res['contrast'])}<br><small>claim: {_e(res.get('claim') or '–')}</small>"
    if res.get("skipped"):
        return [name, res.get("n", 0), _e(res["skipped"]), *["–"] * 7]
    if "paired_t" not in res:  # a planned correlation
        r = f"r = {_num(res.get('r'))} {_ci(res.get('ci95'))}<br><small>df = {res.get('df')}</small>"
        return [name, res["n"], r, "–", "–", "–", "–", _p(res["p"]), f"<b>{_p(res['p_holm'])}</b>", _decision(res)]
    t, w, sw = res["paired_t"], res["wilcoxon"], res["normality"]
    diff = f"{_num(t['mean_difference'])} {_ci(t['mean_difference_ci95'])}"
    expected = {True: " (as expected)", False: " (against the expectation)"}.get(res.get("as_expected"), "")
    tt = f"t({t['df']}) = {_num(t.get('t'))}, {_p(t.get('p'))}" if t.get("p") is not None else "undefined"
    normal = f"W = {_num(sw.get('statistic'))}, {_p(sw.get('p'))}" if "p" in sw else _e(sw.get("skipped", "–"))
    return [
        name,
        res["n"],
        diff + f"<br><small>{_e(expected)}</small>",
        f"{_num(t['d_z'])} {_ci(t.get('d_z_ci95'))}" if t.get("d_z") is not None else "undefined",
        tt,
        normal,
        _p(w.get("p")),
        f"{_p(res['p'])}<br><small>{_e(res['test'])}</small>",
        f"<b>{_p(res['p_holm'])}</b>",
        _decision(res),
    ]


def planned(result: Analysis) -> str:
    plan = result.stats["planned"]
    if not plan["declared"]:
        return f"<p>{_e(plan['note'])}.</p>"
    header = ["contrast (a − b)", "n", "mean difference [t 95% CI]", "d_z [exact 95% CI]", "paired t"]
    header += ["Shapiro-Wilk (differences)", "Wilcoxon p", "planned p (test)", "Holm p", "decision"]
    out = (
        f"<p>Primary outcome: <b>{_e(plan['primary_outcome'])}</b>; α = {plan['alpha']}. "
        f"{_e(plan['multiplicity'])}. Every other test in this report is exploratory.</p>"
        "<h3>Primary family</h3>" + _table(header, [_contrast_row(r) for r in plan["primary"]])
    )
    if plan["secondary"]:
        out += f"<h3>Secondary family</h3><p>Gate: {_e(plan['gate'])}.</p>"
        out += _table(header, [_contrast_row(r) for r in plan["secondary"]])
    flags = {r.get("small_sample") for r in [*plan["primary"], *plan["secondary"]] if r.get("small_sample")}
    out += "".join(_flag(f) for f in sorted(flags))
    notes = [r["note"] for r in [*plan["primary"], *plan["secondary"]] if r.get("note")]
    out += _list(sorted(set(notes)))
    return out + f"<details><summary>Assumptions</summary>{_list(plan['assumptions'])}</details>"


def _effects(res: Mapping[str, Any]) -> str:
    effects = res.get("fixed_effects") or []
    if effects and "log_odds" in effects[0]:
        rows = [
            [_e(f["term"]), _num(f["log_odds"]), _ci(f["ci95"]), _num(f["odds_ratio"]), _ci(f["odds_ratio_ci95"])]
            for f in effects
        ]
        sds = ", ".join(f"{k} {_num(v)}" for k, v in (res.get("random_effect_sd") or {}).items())
        table = _table(["term", "log-odds", "95% interval", "odds ratio", "95% interval"], rows)
        return table + f"<p class='meta'>random-intercept SDs (log-odds): {_e(sds) or '–'}</p>"
    if not effects:
        return ""
    rows = [
        [
            _e(f["term"]),
            _num(f["estimate"]),
            _num(f.get("se")),
            _num(f["df"]) if f.get("df") else "normal",
            _ci(f.get("ci95")),
            _p(f.get("p")),
        ]
        for f in effects
    ]
    parts = ", ".join(f"{k} {_num(v)}" for k, v in (res.get("variance_components") or {}).items())
    table = _table(["term", "estimate", "SE", "df", "95% CI", "p"], rows)
    return table + f"<p class='meta'>variance components: {_e(parts) or '–'}</p>"


def _model(name: str, res: Mapping[str, Any]) -> str:
    status = res.get("status", "")
    cls = "ok" if status == "ok" else "bad"
    parts = [f"<h3>{_e(name)}</h3>", f"<p>{_e(res['model'])}: <code>{_e(res['formula'])}</code><br>"]
    parts.append(
        f"status: <b class='{cls}'>{_e(status)}</b>{' — ' + _e(res['reason']) if res.get('reason') else ''}; "
        f"n = {res['n_obs']} rows of {res['n_groups']} participants; reference: {_e(res.get('reference'))}; "
        f"random intercepts: {_e(', '.join(res.get('random_effects', [])) or '–')}.</p>"
    )
    parts.append(_flag(res.get("small_sample")))
    parts.append(_effects(res))
    notes = [*res.get("notes", []), *(f"warning from the fit: {w}" for w in res.get("warnings", []))]
    parts.append(_list(notes))
    parts.append(f"<details><summary>Assumptions</summary>{_list(res['assumptions'])}</details>")
    return "".join(parts)


def models(result: Analysis) -> str:
    intro = (
        "<p class='meta'>Exploratory. Each model has crossed random intercepts for the participant, the participant × "
        "condition cell and the layout: without the cell term the trials of one block count as independent "
        "evidence and the condition tests are too liberal (<code>ioda bench-models</code>). Condition and block "
        "terms are t-tested with the participants' n − 1 degrees of freedom.</p>"
    )
    return intro + "".join(_model(name, result.stats["mixed_models"][key]) for key, name in MODELS)


def _r(res: Mapping[str, Any] | None) -> list[Any]:
    if not res:
        return ["–"] * 4
    if res.get("skipped"):
        return [res.get("n", 0), _e(res["skipped"]), "–", "–"]
    value = res.get("r", res.get("rho"))
    return [res["n"], f"{_num(value)} {_ci(res.get('ci95'))}", _p(res.get("p")), res.get("df", "–")]


def alignment(result: Analysis) -> str:
    parts = []
    for key, res in result.stats["alignment"].items():
        rows = [
            ["<b>repeated-measures r, adjusted for condition</b> (headline)", *_r(res["adjusted"])],
            ["repeated-measures r (pingouin rm_corr)", *_r(res["repeated_measures"])],
        ]
        rows += [[f"within {_e(c)}: Spearman ρ across participants", *_r(v)] for c, v in res["per_condition"].items()]
        rows.append(["<small>pooled Spearman ρ, not headlined: the conditions' differences drive it</small>"])
        rows[-1] += _r(res["pooled"])
        parts.append(f"<h3>{_e(key.replace('~', ' against '))}</h3>")
        parts.append(_table(["correlation", "n (participants)", "estimate [95% CI]", "p", "df"], rows))
    parts.append(
        "<p class='meta'>The adjusted repeated-measures correlation (Bakdash &amp; Marusich 2017, with the conditions' "
        "means removed as well) asks whether a participant performs better where their expectations are met better "
        "than their own and the condition's usual. The plain one still contains the condition effects; the "
        "per-condition ρ compare participants within one condition.</p>"
    )
    return "".join(parts)


def carry_over(result: Analysis) -> str:
    rows = []
    for measure, res in result.stats["carry_over"].items():
        if res.get("skipped"):
            rows.append([_e(measure), res.get("n", 0), _e(res["skipped"]), "–"])
            continue
        rows.append([_e(measure), res["n"], f"F({res['df'][0]}, {res['df'][1]}) = {_num(res['F'])}", _p(res["p"])])
    out = "<h3>Carry-over: condition × position</h3>" + _table(["measure", "n", "F-test", "p"], rows)
    learn = result.stats["learning"]
    terms = [
        [_e(t["model"]), _e(t["term"]), _num(t.get("estimate", t.get("log_odds"))), _ci(t.get("ci95")), _p(t.get("p"))]
        for t in learn["order_terms"]
    ]
    out += "<h3>Learning across blocks and across the prediction phase</h3>"
    out += _table(["model", "term", "estimate", "95% CI", "p"], terms) if terms else "<p>No order terms.</p>"
    within = [
        [k, f"{_num(v['success']['mean'])} (n = {v['success']['n']})", _num(v["completion_time_s"]["mean"])]
        for k, v in learn["within_block"].items()
    ]
    if within:
        out += "<h3>Within a block</h3>" + _table(["trial in block", "success (mean)", "completion time (s)"], within)
        out += f"<p class='meta'>{_e(learn['within_block_note'])}.</p>"
    return out


def codebook(book: Sequence[Mapping[str, Any]]) -> str:
    header = ["column", "kind", "unit", "better", "definition", "prompt", "scale", "reverse-coded", "items"]
    keys = ("column", "kind", "unit", "better", "definition", "prompt", "scale", "reverse_coded", "items")
    rows = [[f"<code>{_e(r['column'])}</code>", *(_e(r[k]) for k in keys[1:])] for r in book]
    return "<p class='meta'>Also in codebook.csv.</p>" + _table(header, rows)
