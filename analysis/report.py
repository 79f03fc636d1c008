"""``report.html``: one self-contained page (figures embedded as base64 PNG, no external files) with the
participant flow, the planned tests, the results at a glance, the figures, then every exploratory test
and model with its n, assumptions and CIs, carry-over and learning, the order effects, the codebook,
the measures table, the data's provenance and the study's configuration.
"""

from __future__ import annotations

import base64
from pathlib import Path
from typing import TYPE_CHECKING

from analysis import report_sections as sections
from analysis._html import _ci, _e, _flag, _label, _list, _num, _p, _p_is, _table

if TYPE_CHECKING:
    from analysis.analyze import Analysis

__all__ = ["render_report", "write_report"]

_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: #1a1a1a; max-width: 1180px;
       margin: 2em auto; padding: 0 1.2em; }
h1 { font-size: 1.6em; margin-bottom: .2em; } h2 { margin-top: 2.2em; border-bottom: 1px solid #ddd; }
h3 { margin-top: 1.6em; } small, .meta { color: #555; }
table { border-collapse: collapse; margin: .6em 0 1em; font-size: 13.5px; }
th, td { border: 1px solid #d5d5d5; padding: .25em .55em; text-align: right; vertical-align: top; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
.problems { background: #fff4e5; border-left: 4px solid #e69f00; padding: .6em 1em; }
.small { color: #9a4d00; } .ok { color: #1b6e3a; } .bad { color: #a61b1b; }
figure { margin: 1.2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #444; font-size: 13.5px; } pre { background: #f7f7f7; padding: .8em; overflow-x: auto; }
details { margin: .8em 0; } code { background: #f3f3f3; padding: 0 .2em; } ul.tight li { margin: .1em 0; }
"""

FIGURE_CAPTIONS = {
    "trajectories": "The robot's path in every completed teleop trial, per condition, over the task layout "
    "(gray: the workspace; open circle: start; filled circle: subgoal; star: goal; colour: layout; dashed: failed).",
    "conditions": "Per condition: task success pooled over trials with its Wilson 95% CI; completion time (successful "
    "trials) and prediction error as means over participants with t 95% CIs. Gray lines: each participant.",
    "alignment": "Expectation alignment (prediction error, lower = the robot went where the participant expected) "
    "against task performance; one point per participant × condition. Gray: each participant's line with the "
    "common within-participant slope (the repeated-measures correlation's), drawn only inside the measure's range.",
    "order_effects": "Order effects by position of the block in the participant's order, per condition: success "
    "pooled over trials with Wilson 95% CIs (numbers: trials), completion time as means with t 95% CIs (numbers: "
    "participants).",
}


# -- sections ---------------------------------------------------------------------------------------
def _glance(result: Analysis) -> str:
    rows = []
    per = result.summary["per_condition"]
    measures = list(result.summary["measures"])
    for cond in result.conditions:
        pooled = per[cond]["success_pooled"]
        cells = [f"<b>{_e(cond)}</b>", str(per[cond]["participants"])]
        rate = pooled["rate"]
        cells.append(
            f"{_num(rate)} {_ci(pooled['wilson_ci95'])}<br><small>{pooled['successes']} of {pooled['trials']}</small>"
            if rate is not None
            else "–"
        )
        for m in measures:
            d = per[cond]["measures"][m]
            cells.append(f"{_num(d['mean'])} {_ci(d['ci95'])}<br><small>n = {d['n']}</small>" if d["n"] else "–")
        rows.append(cells)
    header = ["condition", "participants", "success, pooled [Wilson 95% CI]", *measures]
    note = (
        "<p class='meta'>Means over participants with 95% CIs (Wilson over the pooled trials for success, t "
        "otherwise); the participant × condition is the unit. "
        f"Prediction error metric: {_e(result.summary['prediction_error_metric'])}.</p>"
    )
    legend = _list(f"{m}: {_label(m)}" for m in measures)
    return _table(header, rows) + note + f"<details><summary>What the columns mean</summary>{legend}</details>"


def _within(result: Analysis) -> str:
    parts = []
    for measure, res in result.stats["within_subjects"].items():
        parts.append(f"<h3>{_e(_label(measure))}</h3>")
        if res.get("note"):
            parts.append(f"<p class='small'>{_e(res['note'])}</p>")
        if res.get("skipped"):
            parts.append(f"<p>Not tested: {_e(res['skipped'])}.</p>")
            continue
        parts.append(_flag(res.get("small_sample")))
        fr = res["friedman"]
        excluded = res.get("participants_excluded", 0)
        lacking = f"; {excluded} participants left out (no value under every condition)" if excluded else ""
        if fr.get("skipped"):
            parts.append(f"<p>Friedman: not run ({_e(fr['skipped'])}); n = {fr['n']}{lacking}.</p>")
        else:
            parts.append(
                f"<p>Friedman χ²({fr['df']}) = {_num(fr['statistic'])}, {_p_is(fr['p'])}, Kendall's W = "
                f"{_num(fr['kendalls_w'])} {_ci(fr['kendalls_w_ci95'])} (bootstrap 95% CI), "
                f"n = {fr['n']}, k = {fr['k']}{lacking}.</p>"
            )
        rows = []
        for pr in res["pairwise"]:
            if pr.get("skipped"):
                rows.append([f"{_e(pr['a'])} − {_e(pr['b'])}", pr["n"], *["–"] * 7, _e(pr["skipped"])])
                continue
            rows.append(
                [
                    f"{_e(pr['a'])} − {_e(pr['b'])}",
                    pr["n"],
                    f"{_num(pr['w_plus'])} / {_num(pr['w_minus'])}",
                    _p(pr["p"]),
                    f"<b>{_p(pr['p_holm'])}</b>",
                    f"{_num(pr['rank_biserial'])} {_ci(pr.get('rank_biserial_ci95'))}"
                    if pr["rank_biserial"] is not None
                    else "–",
                    f"{_num(pr['median_difference'])} {_ci(pr['median_difference_ci95'])}",
                    f"{_num(pr['mean_difference'])} {_ci(pr['mean_difference_ci95'])}",
                    pr["n_nonzero"],
                    _e(pr["method"]),
                ]
            )
        header = ["pair (a − b)", "n", "W+ / W−", "p", "p (Holm)", "rank-biserial r [95% CI]"]
        header += ["median diff. [95% CI]", "mean diff. [t 95% CI]", "non-zero", "p from"]
        parts.append(_table(header, rows))
    parts.insert(0, f"<p class='meta'>{_e(result.stats['exploratory_note'])}.</p>")
    first = next((r for r in result.stats["within_subjects"].values() if "friedman" in r), None)
    if first is not None:
        parts.append(
            "<details><summary>Assumptions of these tests</summary>"
            f"<p>Friedman:</p>{_list(first['friedman']['assumptions'])}"
            f"<p>Wilcoxon signed-rank (two-sided):</p>{_list(first['pairwise'][0]['assumptions'])}"
            "<p>Effect sizes: Kendall's W for Friedman; the matched-pairs rank-biserial correlation r = (W+ − W−) / "
            "(W+ + W−) for each pair (+1: a is higher for every participant); CIs are percentile bootstrap over "
            "participants (2000 resamples, seed 0) except the mean difference's (t).</p></details>"
        )
    return "".join(parts)


def _order(result: Analysis) -> str:
    m = result.measures
    if m.empty or m["position"].isna().all():
        return "<p>No data.</p>"
    parts = []
    for column in ("success_rate", "completion_time_s"):
        pivot = m.pivot_table(index="condition", columns="position", values=column, aggfunc=["mean", "count"])
        positions = sorted(m["position"].dropna().unique())
        rows = []
        for cond in [c for c in result.conditions if c in pivot.index]:
            cells = [_e(cond)]
            for p in positions:
                n = pivot.loc[cond].get(("count", p))
                mean = pivot.loc[cond].get(("mean", p))
                cells.append(f"{_num(mean)} <small>(n = {int(n)})</small>" if n and n == n else "–")
            rows.append(cells)
        parts.append(f"<h3>{_e(_label(column))}</h3>")
        parts.append(_table(["condition", *(f"block {int(p)}" for p in positions)], rows))
        test = result.stats["order_effects"].get(column)
        if test and test.get("friedman") and not test["friedman"].get("skipped"):
            fr = test["friedman"]
            parts.append(
                f"<p>Across positions (conditions pooled): Friedman χ²({fr['df']}) = {_num(fr['statistic'])}, "
                f"{_p_is(fr['p'])}, Kendall's W = {_num(fr['kendalls_w'])}, n = {fr['n']}.</p>"
            )
        elif test:
            reason = test.get("skipped") or test.get("friedman", {}).get("skipped", "")
            parts.append(f"<p>Across positions: not tested ({_e(reason)}).</p>")
    people = result.tables["participants"]
    if len(people):
        cells = people.groupby(["cell", "condition_order"], dropna=False)["status"].value_counts().unstack(fill_value=0)
        statuses = list(cells.columns)
        rows = [
            [_e(cell), _e(order), *(int(cells.loc[(cell, order), st]) for st in statuses)]
            for cell, order in cells.index
        ]
        parts.append("<h3>Counterbalancing: participants per condition order</h3>")
        parts.append(_table(["Latin-square row", "condition order", *statuses], rows))
    parts.append(
        "<p class='meta'>The mixed models above also carry a linear term for the block's position. "
        "A balanced Latin square spreads every condition over every position only when each of its rows has "
        "the same number of participants.</p>"
    )
    return "".join(parts)


def _provenance(result: Analysis) -> str:
    p = result.provenance
    rows = [
        ["database", _e(p["database"])],
        ["analysed (UTC)", _e(p["exported_at"])],
        ["study", _e(f"{p['study'].get('slug')} — {p['study'].get('title')}")],
        ["study definition sha256", f"<code>{_e(p['study'].get('definition_sha256'))}</code>"],
    ]
    art = p.get("artefacts") or {}
    for kind in ("policy", "history", "detector"):
        if kind in art:
            rows.append([f"{kind} sha256 ({_e(art['variant'])})", f"<code>{_e(art[kind]['sha256'])}</code>"])
    if art.get("error"):
        rows.append(["artefacts", _e(art["error"])])
    rows += [[f"rows: {_e(k)}", v] for k, v in p["rows"].items()]
    rows += [[f"software: {_e(k)}", _e(v)] for k, v in p["software"].items()]
    note = f"<p class='meta'>{_e(art['note'])}.</p>" if art.get("note") else ""
    files = (
        "<p>Written next to this report: <code>tables/*.csv|parquet</code> (the tidy tables), "
        "<code>trial_measures.csv</code>, <code>prediction_measures.csv</code>, <code>measures.csv</code>, "
        "<code>measures.json</code>, <code>codebook.csv</code>, <code>stats.json</code>, <code>figures/*.png</code>, "
        "<code>study.yaml</code>.</p>"
    )
    return _table(["", ""], rows) + note + files


def render_report(result: Analysis, study_yaml: str) -> str:
    """The report's HTML."""
    title = result.study.get("title", result.study.get("slug", "study"))
    stages = {s["stage"]: s["n"] for s in result.stats["participant_flow"]["stages"]}
    counted = ", ".join(f"{stages[k]} {k}" for k in ("completed", "withdrawn", "abandoned", "in progress") if stages[k])
    head = (
        f"<h1>{_e(title)} <small>({_e(result.study.get('slug'))})</small></h1>"
        f"<p class='meta'>Analysed {_e(result.provenance['exported_at'])} from {_e(result.provenance['database'])}. "
        f"Participants: {stages['decided at consent']} decided at consent ({_e(counted or 'none yet')}; "
        "see the participant flow), "
        f"{stages['analysed']} analysed. Conditions: {_e(', '.join(result.conditions))}.</p>"
    )
    if result.problems:
        head += f"<div class='problems'><b>What could not be computed</b>{_list(result.problems)}</div>"
    parts = [
        ("flow", "Participant flow", sections.flow(result)),
        ("planned", "Planned tests (confirmatory)", sections.planned(result)),
        ("glance", "Results at a glance", _glance(result)),
        ("figures", "Figures", _figures(result)),
        ("tests", "Within-subjects tests (exploratory)", _within(result)),
        ("models", "Mixed-effects models (exploratory)", sections.models(result)),
        ("alignment", "Expectation alignment and task performance", sections.alignment(result)),
        ("carry-over", "Carry-over and learning", sections.carry_over(result)),
        ("order", "Order effects", _order(result)),
        ("codebook", "Codebook", sections.codebook(result.codebook)),
        ("measures", "Measures per participant × condition", _measures_table(result)),
        ("provenance", "Data and provenance", _provenance(result)),
        ("config", "Study configuration", f"<pre>{_e(study_yaml)}</pre>"),
    ]
    nav = " · ".join(f"<a href='#{key}'>{_e(name)}</a>" for key, name, _ in parts)
    body = "".join(f"<h2 id='{key}'>{_e(name)}</h2>{content}" for key, name, content in parts)
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>Analysis: {_e(title)}</title><style>{_CSS}</style></head>"
        f"<body>{head}<p>{nav}</p>{body}</body></html>\n"
    )


def _figures(result: Analysis) -> str:
    parts = []
    for name, path in result.figures.items():
        data = base64.b64encode(Path(path).read_bytes()).decode()
        caption = FIGURE_CAPTIONS.get(name, name)
        parts.append(
            f"<figure><img alt='{_e(name)}' src='data:image/png;base64,{data}'>"
            f"<figcaption><b>{_e(name)}.png</b> — {_e(caption)}</figcaption></figure>"
        )
    return "".join(parts)


def _measures_table(result: Analysis) -> str:
    m = result.measures
    if m.empty:
        return "<p>No rows.</p>"
    frame = m.to_html(index=False, na_rep="–", float_format=lambda v: f"{v:.4g}", border=0)
    return f"<details><summary>{len(m)} rows (also in measures.csv)</summary>{frame}</details>"


def write_report(result: Analysis, study_yaml: str, path: Path) -> Path:
    """Write :func:`render_report` to ``path`` and return it."""
    path.write_text(render_report(result, study_yaml), encoding="utf-8")
    return path
