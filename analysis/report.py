"""``report.html``: one self-contained page (figures embedded as base64 PNG, no external files) with the
results at a glance, the figures, every test and model with its n, assumptions and CIs, the order
effects, the measures table, the data's provenance and the study's configuration.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from analysis.measures import MEASURES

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
    "against task performance; one point per participant × condition, least-squares line with its 95% band.",
    "order_effects": "Order effects: mean success and completion time by position of the block in the participant's "
    "order, per condition, with t 95% CIs; the numbers are participants.",
}


def _e(value: Any) -> str:
    return html.escape(str(value))


def _num(value: Any, digits: int = 3) -> str:
    """A number for a table: ``digits`` significant digits, scientific only for the very small."""
    if value is None or (not isinstance(value, str) and pd.isna(value)):
        return "–"
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return str(value)
    v = float(value)
    if v == 0:
        return "0"
    if abs(v) < 1e-3:
        return f"{v:.{digits - 1}e}"
    return f"{v:.0f}" if abs(v) >= 10**digits else f"{v:.{digits}g}"


def _p(value: Any) -> str:
    if value is None:
        return "–"
    return "< 0.001" if float(value) < 0.001 else f"{float(value):.3f}"


def _p_is(value: Any) -> str:
    """``p = 0.012`` or ``p < 0.001``, for running text."""
    shown = _p(value)
    return f"p {shown}" if shown.startswith("<") else f"p = {shown}"


def _ci(pair: Sequence[Any] | None, digits: int = 3) -> str:
    if not pair or pair[0] is None or pair[1] is None:
        return "–"
    return f"[{_num(pair[0], digits)}, {_num(pair[1], digits)}]"


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _label(measure: str) -> str:
    m = MEASURES.get(measure)
    if m is not None:
        return f"{m.label} ({m.unit}; {m.better} is better)"
    if measure.startswith("likert_"):
        return f"Likert: {measure.removeprefix('likert_')} (1 to 7 or 5; higher = more agreement)"
    if measure.endswith("_raw"):
        return f"raw NASA-TLX {measure.removesuffix('_raw')} (0-100; lower = less workload)"
    return measure


def _flag(text: str | None) -> str:
    return f'<p class="small">⚠ {_e(text)}</p>' if text else ""


def _list(items: Iterable[Any], cls: str = "tight") -> str:
    entries = "".join(f"<li>{_e(i)}</li>" for i in items)
    return f'<ul class="{cls}">{entries}</ul>' if entries else ""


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
        "<p class='meta'>Means over participants with t-based 95% CIs; the participant × condition is the unit. "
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


def _model(name: str, res: Mapping[str, Any]) -> str:
    status = res.get("status", "")
    cls = "ok" if status == "ok" else "bad"
    parts = [f"<h3>{_e(name)}</h3>", f"<p>{_e(res['model'])}: <code>{_e(res['formula'])}</code><br>"]
    parts.append(
        f"status: <b class='{cls}'>{_e(status)}</b>{' — ' + _e(res['reason']) if res.get('reason') else ''}; "
        f"n = {res['n_obs']} trials of {res['n_groups']} participants; reference: {_e(res.get('reference'))}.</p>"
    )
    parts.append(_flag(res.get("small_sample")))
    effects = res.get("fixed_effects") or []
    if effects and "log_odds" in effects[0]:
        rows = [
            [_e(f["term"]), _num(f["log_odds"]), _ci(f["ci95"]), _num(f["odds_ratio"]), _ci(f["odds_ratio_ci95"])]
            for f in effects
        ]
        parts.append(_table(["term", "log-odds", "95% interval", "odds ratio", "95% interval"], rows))
        parts.append(f"<p class='meta'>random-intercept SD (log-odds): {_num(res.get('random_intercept_sd'))}</p>")
    elif effects:
        rows = [[_e(f["term"]), _num(f["estimate"]), _num(f["se"]), _ci(f["ci95"]), _p(f["p"])] for f in effects]
        parts.append(_table(["term", "estimate", "SE", "Wald 95% CI", "p"], rows))
        parts.append(
            f"<p class='meta'>random-intercept variance {_num(res.get('random_intercept_var'))}, "
            f"residual variance {_num(res.get('residual_var'))}</p>"
        )
    notes = [*res.get("notes", []), *(f"warning from the fit: {w}" for w in res.get("warnings", []))]
    parts.append(_list(notes))
    parts.append(f"<details><summary>Assumptions</summary>{_list(res['assumptions'])}</details>")
    return "".join(parts)


def _correlations(result: Analysis) -> str:
    rows = []
    for res in result.stats["correlations"].values():
        if res.get("skipped"):
            rows.append([f"{_e(res['x'])} ~ {_e(res['y'])}", res["n"], "–", "–", "–", _e(res["skipped"])])
            continue
        flag = _e(res["small_sample"]) if res.get("small_sample") else ""
        rows.append(
            [f"{_e(res['x'])} ~ {_e(res['y'])}", res["n"], _num(res["rho"]), _ci(res["ci95"]), _p(res["p"]), flag]
        )
    first = next(iter(result.stats["correlations"].values()))
    return (
        _table(["pair", "n", "Spearman ρ", "95% CI (Fisher z)", "p", "note"], rows)
        + f"<p class='meta'>Unit: {_e(first['unit'])}.</p>"
        + f"<details><summary>Assumptions</summary>{_list(first['assumptions'])}</details>"
    )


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
        "<code>trial_measures.csv</code>, <code>measures.csv</code>, <code>measures.json</code>, "
        "<code>stats.json</code>, <code>figures/*.png</code>, <code>study.yaml</code>.</p>"
    )
    return _table(["", ""], rows) + note + files


def render_report(result: Analysis, study_yaml: str) -> str:
    """The report's HTML."""
    title = result.study.get("title", result.study.get("slug", "study"))
    people = result.tables["participants"]
    statuses = ", ".join(f"{n} {s}" for s, n in people["status"].value_counts().items()) if len(people) else "none"
    head = (
        f"<h1>{_e(title)} <small>({_e(result.study.get('slug'))})</small></h1>"
        f"<p class='meta'>Analysed {_e(result.provenance['exported_at'])} from {_e(result.provenance['database'])}. "
        f"Participants: {len(people)} ({_e(statuses)}). Conditions: {_e(', '.join(result.conditions))}.</p>"
    )
    if result.problems:
        head += f"<div class='problems'><b>What could not be computed</b>{_list(result.problems)}</div>"
    sections = [
        ("glance", "Results at a glance", _glance(result)),
        ("figures", "Figures", _figures(result)),
        ("tests", "Within-subjects tests", _within(result)),
        (
            "models",
            "Mixed-effects models",
            "".join(
                _model(name, result.stats["mixed_models"][key])
                for key, name in (
                    ("success_logistic", "Task success: logistic mixed model"),
                    ("success_linear", "Task success: linear probability mixed model"),
                    ("completion_time", "Completion time (successful trials): linear mixed model"),
                )
            ),
        ),
        ("alignment", "Expectation alignment and task performance", _correlations(result)),
        ("order", "Order effects", _order(result)),
        ("measures", "Measures per participant × condition", _measures_table(result)),
        ("provenance", "Data and provenance", _provenance(result)),
        ("config", "Study configuration", f"<pre>{_e(study_yaml)}</pre>"),
    ]
    nav = " · ".join(f"<a href='#{key}'>{_e(name)}</a>" for key, name, _ in sections)
    body = "".join(f"<h2 id='{key}'>{_e(name)}</h2>{content}" for key, name, content in sections)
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
