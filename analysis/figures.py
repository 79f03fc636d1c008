"""The study's figures, drawn with matplotlib's object API (no pyplot, no global state): each function
returns a :class:`matplotlib.figure.Figure`, which :func:`save` writes as PNG.

- :func:`trajectories`: the robot's path in every teleop trial, one panel per condition, over the task
  layout (workspace, starts, subgoals, goals), as in the paper's Figure 1;
- :func:`conditions`: success, completion time and prediction error per condition with 95% CIs and
  each participant's values;
- :func:`alignment`: expectation alignment (prediction error) against task performance, with the
  within-participant fits of the repeated-measures correlation;
- :func:`order_effects`: success and completion time by position in the order, per condition.

The layout helpers (:func:`draw_workspace`, :func:`draw_layout`, :func:`layout_legend`) are shared
with the Figure 1 reproduction.
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from analysis.stats import success_rate, t_interval, wilson
from policies.tasks import Plane, Task, default_task

__all__ = [
    "CONDITION_COLOURS",
    "alignment",
    "condition_colour",
    "conditions",
    "draw_layout",
    "draw_workspace",
    "layout_legend",
    "order_effects",
    "save",
    "trajectories",
]

# Okabe-Ito colours: distinguishable with every common colour-vision deficiency.
WORKSPACE_GRAY = "#d9d9d9"
TRAJECTORY_COLOURS = ("#0072B2", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
CONDITION_COLOURS = {"naive": "#D55E00", "ioda": "#0072B2", "always-project": "#009E73"}
_SPARE = ("#CC79A7", "#E69F00", "#56B4E9", "#000000")


def condition_colour(condition: str, index: int = 0) -> str:
    """A condition's colour, the same in every figure."""
    return CONDITION_COLOURS.get(condition, _SPARE[index % len(_SPARE)])


def save(fig: Figure, path: Path, dpi: int = 130) -> Path:
    """Write ``fig`` as a PNG (creating the folder) and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)  # the constrained layout already fits everything, legends included
    return path


# -- the task layout --------------------------------------------------------------------------------
def draw_workspace(ax: Axes, plane: Plane | None = None) -> None:
    """The gray workspace the policy was trained in (the default task's, or ``plane``'s)."""
    plane = plane or default_task().plane
    lo, hi = np.asarray(plane.workspace[0], float), np.asarray(plane.workspace[1], float)
    ax.add_patch(Rectangle(tuple(lo), *(hi - lo), color=WORKSPACE_GRAY, zorder=0, label=plane.workspace_label))


def draw_layout(
    ax: Axes, start: Sequence[float], subgoals: Sequence[Sequence[float]], goal: Sequence[float], colour: str
) -> None:
    """One task: start (open circle), subgoals (filled circles), goal (star), in the task's colour."""
    ax.plot(*start, "o", color=colour, ms=5, mfc="white", zorder=3)
    for sg in subgoals:
        ax.plot(*sg, "o", color=colour, ms=10, alpha=0.8, zorder=3)
    ax.plot(*goal, "*", color=colour, ms=14, mec="black", mew=0.6, zorder=4)


def layout_legend(plane: Plane | None = None) -> list[Any]:
    """Legend handles for start, subgoal, goal and workspace (the default task's words, or ``plane``'s)."""
    plane = plane or default_task().plane
    return [
        Line2D([], [], marker="o", ls="", color="gray", mfc="white", label="start"),
        Line2D([], [], marker="o", ls="", color="gray", ms=10, label=plane.subgoal_label),
        Line2D([], [], marker="*", ls="", color="gray", mec="black", ms=14, label="goal"),
        Rectangle((0, 0), 1, 1, color=WORKSPACE_GRAY, label=plane.workspace_label),
    ]


def _no_data(fig: Figure, what: str) -> Figure:
    fig.text(0.5, 0.5, f"no data for {what}", ha="center", va="center", fontsize=13, color="0.3")
    return fig


def trajectories(
    tables: Mapping[str, pd.DataFrame], trials: pd.DataFrame, conditions: Sequence[str], task: Task | None = None
) -> Figure:
    """Every teleop trial's path, one panel per condition; colour = layout, dashed = failed.

    Args:
        tables: the tidy tables (``trials`` for the layouts, ``steps`` for the paths).
        trials: :func:`analysis.measures.trial_measures` (success per trial).
        conditions: the panels, in order.
        task: the study's task (default: the default task): its plane, and where it draws the robot.
    """
    task = task or default_task()
    plane = task.plane
    k = max(len(conditions), 1)
    fig = Figure(figsize=(4.6 * k, 5.2), layout="constrained")
    done = trials[trials["complete"]]
    if done.empty or not conditions:
        return _no_data(fig, "teleop trajectories")
    axes = fig.subplots(1, k, squeeze=False, sharey=True)[0]
    layouts = tables["trials"][tables["trials"]["kind"] == "teleop"].drop_duplicates("layout_index")
    layouts = layouts.dropna(subset=["layout_index"]).sort_values("layout_index")
    steps = tables["steps"]
    steps = steps[steps["trial_kind"] == "teleop"].sort_values(["trial_id", "t"])
    paths = {
        tid: task.trace(g[["next_x", "next_y"]].to_numpy(float)) for tid, g in steps.groupby("trial_id", sort=False)
    }
    starts = tables["trials"].set_index("trial_id")[["start_x", "start_y"]]
    per_layout = max(1, int(done.groupby(["condition", "layout_index"]).size().max()))
    alpha = float(np.clip(4 / per_layout, 0.25, 0.85))
    lows, highs = [np.asarray(plane.workspace[0], float) - 0.25], [np.asarray(plane.workspace[1], float) + 0.25]
    for ax, cond in zip(axes, conditions, strict=True):
        draw_workspace(ax, plane)
        mine = done[done["condition"] == cond]
        for tr in mine.itertuples(index=False):
            path = paths.get(tr.trial_id)
            if path is None or pd.isna(tr.layout_index):
                continue
            path = np.vstack([task.trace(starts.loc[tr.trial_id].to_numpy(float)), path])
            colour = TRAJECTORY_COLOURS[int(tr.layout_index) % len(TRAJECTORY_COLOURS)]
            ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.3, alpha=alpha, ls="-" if tr.success else "--", zorder=2)
            lows.append(path.min(axis=0))
            highs.append(path.max(axis=0))
        for lay in layouts.itertuples(index=False):
            subgoals = [sg[:2] for sg in (json.loads(lay.subgoals) if isinstance(lay.subgoals, str) else [])]
            colour = TRAJECTORY_COLOURS[int(lay.layout_index) % len(TRAJECTORY_COLOURS)]
            start, goal = task.trace((lay.start_x, lay.start_y)), task.trace((lay.goal_x, lay.goal_y))
            draw_layout(ax, start, subgoals, goal, colour)
            lows.append(np.min([start, goal, *subgoals], axis=0))
            highs.append(np.max([start, goal, *subgoals], axis=0))
        n, wins = len(mine), int(mine["success"].sum())
        rate = f"{wins / n:.0%}" if n else "–"
        ax.set_title(f"{cond}\nsuccess {wins} of {n} trials ({rate}), {mine['participant_id'].nunique()} participants")
        ax.set_xlabel(plane.axis_labels[0])
        ax.set_aspect("equal")
    margin = 0.15 * max(float(np.max(np.subtract(plane.arena[1], plane.arena[0]))) / 4.0, 0.1)
    lo = np.maximum(np.min(lows, axis=0) - margin, np.asarray(plane.arena[0]) - margin / 3)
    hi = np.minimum(np.max(highs, axis=0) + margin, np.asarray(plane.arena[1]) + margin / 3)
    for ax in axes:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    axes[0].set_ylabel(plane.axis_labels[1])
    handles = [
        *layout_legend(plane),
        Line2D([], [], color="0.3", lw=1.3, label="path, task succeeded"),
        Line2D([], [], color="0.3", lw=1.3, ls="--", label="path, task failed"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=6, frameon=False, fontsize=9)
    return fig


# -- per condition ----------------------------------------------------------------------------------
def _participant_lines(ax: Axes, measures: pd.DataFrame, column: str, conditions: Sequence[str]) -> None:
    """Each participant's values across the conditions, as thin gray lines (the within-subjects view)."""
    table = measures.pivot_table(index="participant_id", columns="condition", values=column, aggfunc="mean")
    table = table.reindex(columns=list(conditions))
    rng = np.random.default_rng(0)
    xs = np.arange(len(conditions))
    for _, row in table.iterrows():
        jitter = rng.uniform(-0.08, 0.08)
        ax.plot(xs + jitter, row.to_numpy(float), "-o", color="0.55", lw=0.7, ms=3, alpha=0.6, zorder=1)


def _mean_ci(ax: Axes, conditions: Sequence[str], centres: Sequence[float], cis: Sequence[Sequence[Any]]) -> None:
    for i, (cond, centre, (lo, hi)) in enumerate(zip(conditions, centres, cis, strict=True)):
        if not np.isfinite(centre):
            ax.annotate("no data", (i, 0.04), xycoords=("data", "axes fraction"), ha="center", color="0.35")
            continue
        colour = condition_colour(cond, i)
        ax.bar(i, centre, width=0.55, color=colour, alpha=0.35, zorder=0)
        if lo is not None and hi is not None:
            yerr = [[max(centre - lo, 0.0)], [max(hi - centre, 0.0)]]
            ax.errorbar(i, centre, yerr=yerr, fmt="D", color=colour, ms=7, capsize=6, lw=2, zorder=3)
        else:
            ax.plot(i, centre, "D", color=colour, ms=7, zorder=3)


def _condition_axis(ax: Axes, conditions: Sequence[str], counts: Sequence[int]) -> None:
    ax.set_xticks(range(len(conditions)), [f"{c}\nn = {n}" for c, n in zip(conditions, counts, strict=True)])
    ax.set_xlim(-0.6, len(conditions) - 0.4)
    ax.grid(axis="y", color="0.9")
    ax.set_axisbelow(True)


def conditions(measures: pd.DataFrame, trials: pd.DataFrame, conditions: Sequence[str]) -> Figure:
    """Success (pooled over trials, Wilson 95% CI), completion time and prediction error (mean over
    participants, t 95% CI) per condition, with every participant's values as gray lines."""
    fig = Figure(figsize=(13.5, 4.6), layout="constrained")
    if measures.empty or not conditions:
        return _no_data(fig, "the conditions")
    ax_s, ax_t, ax_e = fig.subplots(1, 3)
    done = trials[trials["complete"]]
    wins = [int(done.loc[done["condition"] == c, "success"].sum()) for c in conditions]
    n_trials = [int((done["condition"] == c).sum()) for c in conditions]
    _participant_lines(ax_s, measures, "success_rate", conditions)
    _mean_ci(
        ax_s,
        conditions,
        [w / n if n else np.nan for w, n in zip(wins, n_trials, strict=True)],
        [wilson(w, n) for w, n in zip(wins, n_trials, strict=True)],
    )
    _condition_axis(
        ax_s, conditions, [measures.loc[measures["condition"] == c, "success_rate"].notna().sum() for c in conditions]
    )
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_ylabel("task success (share of trials)")
    ax_s.set_title("Task success\n(pooled over trials, Wilson 95% CI; gray: participants)", fontsize=10)
    for ax, column, label, title in (
        (ax_t, "completion_time_s", "completion time of successful trials (s)", "Completion time"),
        (ax_e, "prediction_error", "prediction error d(W(s), actual) (m)", "Prediction error (expectation alignment)"),
    ):
        if column not in measures:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes, color="0.3")
            continue
        values = [measures.loc[measures["condition"] == c, column].dropna() for c in conditions]
        _participant_lines(ax, measures, column, conditions)
        _mean_ci(ax, conditions, [v.mean() if len(v) else np.nan for v in values], [t_interval(v) for v in values])
        _condition_axis(ax, conditions, [len(v) for v in values])
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.set_title(f"{title}\n(mean over participants, t 95% CI; gray: participants)", fontsize=10)
    return fig


# -- alignment against performance -----------------------------------------------------------------------
RANGES = {"success_rate": (0.0, 1.0), "completion_time_s": (0.0, np.inf)}
"""Where a performance measure can lie: a fitted line is drawn only inside it."""


def _within_lines(ax: Axes, data: pd.DataFrame, column: str, slope: float | None) -> None:
    """Each participant's line with the repeated-measures correlation's common slope, through their own means,
    over their own range of prediction error, and only where it stays inside the measure's range."""
    if slope is None or not np.isfinite(slope):
        return
    lo, hi = RANGES.get(column, (-np.inf, np.inf))
    for i, (_, mine) in enumerate(data.groupby("participant_id")):
        x = mine["prediction_error"].to_numpy(float)
        if len(x) < 2 or np.ptp(x) == 0:
            continue
        grid = np.linspace(x.min(), x.max(), 50)
        line = mine[column].mean() + slope * (grid - x.mean())
        line = np.where((line >= lo) & (line <= hi), line, np.nan)
        ax.plot(
            grid, line, color="0.45", lw=0.8, alpha=0.6, zorder=2, label="within-participant fit" if i == 0 else None
        )


def _slope(data: pd.DataFrame, column: str) -> float | None:
    """The common within-participant slope (the repeated-measures correlation's), by least squares."""
    x = data["prediction_error"] - data.groupby("participant_id")["prediction_error"].transform("mean")
    y = data[column] - data.groupby("participant_id")[column].transform("mean")
    ss = float((x * x).sum())
    return float((x * y).sum() / ss) if ss > 0 else None


def _r_text(result: Mapping[str, Any] | None, what: str) -> str:
    if not result:
        return f"{what}: –"
    if result.get("r") is None:
        return f"{what}: {result.get('skipped', 'undefined')}"
    lo, hi = result["ci95"]
    ci = f" [{lo:.2f}, {hi:.2f}]" if lo is not None and hi is not None else ""
    return f"{what}: r = {result['r']:.2f}{ci}, p = {result['p']:.3g}, df = {result['df']}"


def alignment(
    measures: pd.DataFrame, conditions: Sequence[str], correlations: Mapping[str, Any] | None = None
) -> Figure:
    """Prediction error against success and completion time, one point per participant × condition, with each
    participant's within-participant line; the titles give the repeated-measures correlations and the
    per-condition ρ (``correlations``: :func:`analysis.alignment.alignment_correlations`)."""
    fig = Figure(figsize=(12, 5.4), layout="constrained")
    if measures.empty or "prediction_error" not in measures or measures["prediction_error"].isna().all():
        return _no_data(fig, "expectation alignment (no predictions)")
    axes = fig.subplots(1, 2)
    for ax, column, label in (
        (axes[0], "success_rate", "task success (share of trials)"),
        (axes[1], "completion_time_s", "completion time of successful trials (s)"),
    ):
        data = measures[["participant_id", "condition", "prediction_error", column]].dropna()
        found = (correlations or {}).get(f"prediction_error~{column}", {})
        rhos = found.get("per_condition", {})
        for i, cond in enumerate(conditions):
            mine = data[data["condition"] == cond]
            rho = rhos.get(cond, {}).get("rho")
            tag = f"{cond} (ρ = {rho:.2f}, n = {len(mine)})" if rho is not None else f"{cond} (ρ: –, n = {len(mine)})"
            ax.scatter(
                mine["prediction_error"],
                mine[column],
                color=condition_colour(cond, i),
                s=28,
                alpha=0.85,
                edgecolor="white",
                lw=0.5,
                label=tag,
                zorder=3,
            )
        _within_lines(ax, data, column, _slope(data, column))
        lines = [
            _r_text(found.get("adjusted"), "adjusted for condition"),
            _r_text(found.get("repeated_measures"), "rm"),
        ]
        ax.set_title("\n".join(textwrap.fill(line, 78) for line in lines), fontsize=9)
        ax.set_xlabel("prediction error d(W(s), actual) (m): lower = closer to expectation")
        ax.set_ylabel(label)
        ax.grid(color="0.92")
        ax.set_axisbelow(True)
        ax.legend(loc="best", fontsize=8, frameon=False, title="per condition: Spearman ρ", title_fontsize=8)
    axes[0].set_ylim(-0.05, 1.05)
    fig.suptitle(
        "Expectation alignment against task performance: within-participant (repeated-measures) correlations; "
        "one point per participant × condition",
        fontsize=10.5,
    )
    return fig


# -- order effects ----------------------------------------------------------------------------------------
def order_effects(measures: pd.DataFrame, trials: pd.DataFrame, conditions: Sequence[str]) -> Figure:
    """Success (pooled over trials, Wilson 95% CI) and mean completion time (t 95% CI) by position in the order
    (1 = first block), one line per condition."""
    fig = Figure(figsize=(11, 4.4), layout="constrained")
    data = measures.dropna(subset=["position"]) if "position" in measures else measures.iloc[0:0]
    if data.empty:
        return _no_data(fig, "order effects")
    done = trials[trials["complete"]].dropna(subset=["position"])
    axes = fig.subplots(1, 2)
    positions = sorted(int(p) for p in data["position"].unique())
    width = 0.12
    for ax, column, label in (
        (axes[0], "success_rate", "task success (share of trials)"),
        (axes[1], "completion_time_s", "completion time of successful trials (s)"),
    ):
        for i, cond in enumerate(conditions):
            xs, ys, lo, hi, ns = [], [], [], [], []
            for pos in positions:
                if column == "success_rate":
                    wins = done.loc[(done["condition"] == cond) & (done["position"] == pos), "success"]
                    rate = success_rate(wins)
                    centre, (a, b), n = rate["rate"], rate["wilson_ci95"], rate["trials"]
                else:
                    mine = data[(data["condition"] == cond) & (data["position"] == pos)]
                    v = mine[column].dropna().to_numpy(float)
                    centre, (a, b), n = (v.mean() if len(v) else None), t_interval(v), len(v)
                if centre is None or n == 0:
                    continue
                xs.append(pos + (i - (len(conditions) - 1) / 2) * width)
                ys.append(centre)
                lo.append(max(centre - a, 0.0) if a is not None else 0.0)
                hi.append(max(b - centre, 0.0) if b is not None else 0.0)
                ns.append(n)
            if xs:
                colour = condition_colour(cond, i)
                ax.errorbar(xs, ys, yerr=[lo, hi], fmt="-o", color=colour, capsize=4, lw=1.6, ms=5, label=cond)
                for x, y, n in zip(xs, ys, ns, strict=True):
                    ax.annotate(f"{n}", (x, y), textcoords="offset points", xytext=(6, 4), fontsize=7.5, color=colour)
        ax.set_xticks(positions, [f"block {p}" for p in positions])
        ax.set_xlabel("position in the participant's order")
        ax.set_ylabel(label)
        ax.grid(axis="y", color="0.92")
        ax.set_axisbelow(True)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].set_title("success pooled over trials, Wilson 95% CI (numbers: trials)", fontsize=9.5)
    axes[1].set_title("mean over participants, t 95% CI (numbers: participants)", fontsize=9.5)
    axes[0].legend(loc="best", fontsize=8.5, frameon=False)
    fig.suptitle("Order effects by position of the block", fontsize=11)
    return fig
