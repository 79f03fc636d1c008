"""The plant-watering result, like Figure 1: the scripted user tilts the can while the policy carries it, under (a)
IODA on the ``spill-stop`` policy, (b) ``spill-stop`` without imagined states and (c) ``upright-only`` without
imagined states; once for a user who tilts over each pot in turn, once for the paper's Sally, who pours along the
way (the ``_along`` keys).

``watering.png`` shows the spout's top-down paths over the pots (thick where the can poured) per condition, and the
water each pot got; ``watering.json`` holds each condition's across-seed measures (success, water per pot, pots
watered, spilled, time, expectation errors) with ``ci95`` and ``per_seed``, and the extras.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from analysis.figure1 import Panel
from analysis.figures import TRAJECTORY_COLOURS, draw_workspace, layout_legend
from analysis.json_values import write_json
from policies.bundle import DEFAULT_PROJECTION_NAME, independent_of
from policies.evaluate import Run, Seeds, across, representative, run_seed
from policies.tasks import task_named
from policies.users import UserConfig

TASK = "plant-watering"
PANELS = (
    Panel("ioda", "(a) IODA, spill-stop policy", Run("spill-stop", "ioda")),
    Panel("naive_spill_stop", "(b) spill-stop policy,\nno imagined state", Run("spill-stop", "naive")),
    Panel("naive_upright_only", "(c) upright-only policy,\nno imagined state", Run("upright-only", "naive")),
)
EXTRAS = {
    "ioda_upright_only": Run("upright-only", "ioda"),
    "always_project_spill_stop": Run("spill-stop", "always-project"),
    "ioda_follow_spill_stop": Run("spill-stop", "ioda-follow"),
}
BAR_COLOURS = ("#0072B2", "#D55E00", "#009E73")
HABITS = {"": "", "_along": "along"}
"""The figure's two rows, by key suffix: the user who waters each pot in turn, and Sally, who pours along the way."""
USER_LABELS = {
    "": "user: tilts over each pot,\nrights the can between them",
    "_along": "user: pours along the way\n(the paper's Sally)",
}


def watering_figure(
    out: Path, episodes: int = 200, seed: int = 0, shown: int = 4, policy_seeds: Sequence[int] | None = None
) -> dict[str, Any]:
    """Write ``watering.png`` and ``watering.json`` into ``out`` and return the JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    started = time.perf_counter()
    task = task_named(TASK)
    seeds = Seeds()
    chosen = sorted(set.intersection(*(set(seeds.check(v, policy_seeds)) for v in task.variants)))
    layouts = task.novel_layouts(episodes, seed=seed)

    ratios = {"width_ratios": [1, 1, 1, 1.25]}
    fig, grid = plt.subplots(2, 4, figsize=(19.5, 11.0), constrained_layout=True, gridspec_kw=ratios)
    summary: dict[str, Any] = {}
    spec = task.spec
    for row, (suffix, habit) in zip(grid, HABITS.items(), strict=True):
        user = UserConfig(seed=seed, habit=habit)
        for ax, panel in zip(row[:3], PANELS, strict=True):
            results = {s: run_seed(seeds, panel.run, s, layouts, user, keep_trajectories=True) for s in chosen}
            per_seed = {s: r.summary() for s, r in results.items()}
            entry = across(per_seed)
            shown_seed = representative(per_seed)
            run = panel.run
            key = panel.key + suffix
            summary[key] = {"variant": run.variant, "condition": run.condition, **entry, "shown_seed": shown_seed}
            draw_workspace(ax, task.plane)
            for i in range(min(shown, episodes)):
                colour = TRAJECTORY_COLOURS[i % len(TRAJECTORY_COLOURS)]
                states = results[shown_seed].states[i]
                path = task.trace(states[:, :2])
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.2, alpha=0.9, zorder=2)
                pouring = np.flatnonzero(states[1:, 2] > spec.pour_angle)  # the step into state k+1 poured
                for k in pouring:
                    ax.plot(
                        path[k : k + 2, 0],
                        path[k : k + 2, 1],
                        color=colour,
                        lw=4.5,
                        alpha=0.55,
                        zorder=2,
                        solid_capstyle="round",
                    )
                for pot in layouts.subgoals[i]:
                    ax.add_patch(Circle(pot[:2], spec.pot_radius, fill=False, ec=colour, lw=1.3, ls="--", zorder=3))
                ax.plot(*path[0], "o", color=colour, ms=5, mfc="white", zorder=4)
                goal = task.trace(layouts.goals[i])
                ax.plot(*goal, "*", color=colour, ms=13, mec="black", mew=0.6, zorder=4)
            ax.set_title(_title(panel.title, entry, episodes, shown_seed), fontsize=9.5)
            (lo_x, lo_y), (hi_x, hi_y) = task.plane.arena
            ax.set_xlim(lo_x - 0.1, hi_x + 0.1)
            ax.set_ylim(lo_y - 0.12, hi_y + 0.12)
            ax.set_aspect("equal")
            ax.set_xlabel("x (m), spout")
            ax.set_ylabel(f"{USER_LABELS[suffix]}\n\ny (m), spout")
        _bars(row[3], summary, spec.target_volume, suffix)
    handles = layout_legend(task.plane)
    handles[0].set_label("start (spout)")
    handles[2].set_label("goal (spout at the arm's goal)")
    from matplotlib.lines import Line2D

    handles.append(Line2D([], [], color="0.4", lw=4.5, alpha=0.55, label="the can pouring"))
    fig.legend(handles=handles, loc="lower center", ncol=5, bbox_to_anchor=(0.42, -0.035), frameon=False)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "watering.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    user = UserConfig(seed=seed)
    for key, run in EXTRAS.items():
        per_seed = {s: run_seed(seeds, run, s, layouts, user).summary() for s in chosen}
        summary[key] = {"variant": run.variant, "condition": run.condition, **across(per_seed)}
    summary["config"] = {
        "task": TASK,
        "episodes": episodes,
        "seed": seed,
        "policy_seeds": chosen,
        "projection": DEFAULT_PROJECTION_NAME,
        "expectation_error": f"W on IODA's own projection ({DEFAULT_PROJECTION_NAME}), pooled over steps: "
        "circular for IODA and always-project",
        "expectation_error_independent": f"W on {independent_of(DEFAULT_PROJECTION_NAME, task)} (not IODA's distance), "
        "mean per episode, then over episodes",
        "user": "tilts towards full tilt while the spout is over the next pot that needs water, rights the can "
        "everywhere else; no noise",
        "user_along": "the '_along' keys: once the spout reaches the first pot it keeps the can tilted until every "
        "pot has its volume, expecting the arm to carry it on (the paper's Sally); no noise",
        "layouts": "task.novel_layouts: an upright start and a goal across the table, two pots on the spout's way",
        "target_volume_l": spec.target_volume,
        "ci95": "Student's t over the policy seeds (one value per seed); rates clipped to [0, 1]",
        "seconds": round(time.perf_counter() - started, 1),
    }
    write_json(out / "watering.json", summary)
    return summary


def _bars(ax: Any, summary: dict[str, Any], target: float, suffix: str) -> None:
    """Water per pot (litres, mean over the layouts) and spilled, per condition, with the target volume."""
    n_pots = max(len(summary[p.key + suffix]["water_by_pot_l"]) for p in PANELS)
    groups = [*(f"pot {k + 1}" for k in range(n_pots)), "spilled"]
    width = 0.26
    for j, (panel, colour) in enumerate(zip(PANELS, BAR_COLOURS, strict=True)):
        entry = summary[panel.key + suffix]
        values = [*entry["water_by_pot_l"], entry["spilled_l"]]
        xs = np.arange(len(groups)) + (j - 1) * width
        ax.bar(xs, values, width=width * 0.95, color=colour, alpha=0.8, label=panel.title.replace("\n", " "))
        for x, v in zip(xs, values, strict=True):
            ax.annotate(f"{v:.2f}", (x, v), textcoords="offset points", xytext=(0, 2), ha="center", fontsize=7.5)
    ax.axhline(target, color="0.3", ls="--", lw=1, label=f"target volume ({target:g} L)")
    top = max(
        [
            target,
            *(
                v
                for p in PANELS
                for v in (*summary[p.key + suffix]["water_by_pot_l"], summary[p.key + suffix]["spilled_l"])
            ),
        ]
    )
    ax.set_ylim(0, top * 1.5)  # headroom for the legend above the bars
    ax.set_xticks(range(len(groups)), groups)
    ax.set_ylabel("litres (mean over the layouts)")
    ax.set_title("Water per pot, and water spilled\n(pots in the order the spout passes them)", fontsize=9.5)
    ax.legend(fontsize=8, frameon=False, loc="upper right")
    ax.grid(axis="y", color="0.92")
    ax.set_axisbelow(True)


def _title(title: str, entry: dict[str, Any], episodes: int, shown_seed: int) -> str:
    low, high = entry["ci95"]["success_rate"]
    n = len(entry["seeds"])
    across_seeds = f" [{low:.0%}, {high:.0%}] over {n} seeds" if n > 1 else f" (policy seed {shown_seed})"
    seconds = entry["time_to_complete_s"]
    timing = "never completed" if seconds != seconds else f"{seconds:.1f} s to complete"
    return (
        f"{title}\nsuccess {entry['success_rate']:.0%}{across_seeds} of {episodes} layouts; {timing}\n"
        f"pots watered {entry['pots_watered_rate']:.0%}, spilled {entry['spilled_l']:.2f} L per layout"
    )


def describe(summary: dict[str, Any], out: Path) -> list[str]:
    """What ``ioda figure --task plant-watering`` prints: each condition's measures, and the files written."""
    lines = []
    for key in (*(p.key + suffix for suffix in HABITS for p in PANELS), *EXTRAS):
        e = summary[key]
        pots = ", ".join(f"{v:.3f}" for v in e["water_by_pot_l"])
        lines.append(
            f"{key:>26}: success {e['success_rate']:.1%}, water per pot [{pots}] L, pots watered "
            f"{e['pots_watered_rate']:.1%}, spilled {e['spilled_l']:.3f} L, time {e['time_to_complete_s']:.2f} s, "
            f"expectation error {e['expectation_error']:.4f} / independent {e['expectation_error_independent']:.4f}"
        )
    return [*lines, f"wrote {out / 'watering.png'} and {out / 'watering.json'}"]
