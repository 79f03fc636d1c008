"""The paper's Figure 1 from our own code, on every shipped training seed: a scripted x-user on novel tasks.

(a) IODA on the exit-penalty policy, (b) the exit-penalty policy without imagined states,
(c) the return-first policy without imagined states. Every seed of a variant runs the same layouts;
each panel draws one representative seed and states the across-seed numbers in its title.
``figure1.json`` holds each panel's across-seed measures with ``ci95`` and ``per_seed``, the extras,
and a grid over subgoal distances, projections and the IODA variants.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.figures import TRAJECTORY_COLOURS, draw_layout, draw_workspace, layout_legend
from analysis.json_values import write_json
from policies.bundle import DEFAULT_PROJECTION_NAME, PROJECTIONS, independent_of
from policies.evaluate import Run, Seeds, across, representative, run_seed
from policies.layouts import figure1_layouts
from policies.tasks import task_of
from policies.users import UserConfig


@dataclass(frozen=True)
class Panel:
    key: str
    title: str
    run: Run


PANELS = (
    Panel("ioda", "(a) IODA", Run("exit-penalty", "ioda")),
    Panel("naive_exit_penalty", "(b) Out-of-distribution,\nno imagined state", Run("exit-penalty", "naive")),
    Panel("naive_return_first", "(c) Must return to workspace,\nno imagined state", Run("return-first", "naive")),
)
EXTRAS = {
    "ioda_return_first": Run("return-first", "ioda"),
    "always_project_exit_penalty": Run("exit-penalty", "always-project"),
}
BANDS: tuple[tuple[float, float], ...] = ((0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 0.95))
"""How far beyond the workspace edge the subgoals lie; the first is Figure 1's."""
GRID_CONDITIONS = ("naive", "ioda", "ioda-mean", "ioda-follow")
VARIANTS = ("exit-penalty", "return-first")


def _across_seeds(
    seeds: Seeds, run: Run, chosen: Sequence[int], episodes: int, seed: int, beyond: tuple[float, float]
) -> dict[str, Any]:
    layouts = figure1_layouts(episodes, seed=seed, beyond=beyond)
    per_seed = {s: run_seed(seeds, run, s, layouts, UserConfig(seed=seed)).summary() for s in chosen}
    return {"variant": run.variant, "condition": run.condition, "projection": run.projection, **across(per_seed)}


def grid(seeds: Seeds, chosen: Sequence[int], episodes: int, seed: int) -> list[dict[str, Any]]:
    """Every band × variant × projection × condition of :data:`GRID_CONDITIONS`, across seeds."""
    rows = []
    for beyond in BANDS:
        for variant in VARIANTS:
            for projection in PROJECTIONS:
                for condition in GRID_CONDITIONS:
                    entry = _across_seeds(seeds, Run(variant, condition, projection), chosen, episodes, seed, beyond)
                    rows.append({"beyond": list(beyond), **entry})
    return rows


def figure1(
    out: Path,
    episodes: int = 100,
    seed: int = 0,
    shown: int = 6,
    policy_seeds: Sequence[int] | None = None,
    with_grid: bool = True,
) -> dict[str, Any]:
    """Write ``figure1.png`` and ``figure1.json`` into ``out`` and return the JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    started = time.perf_counter()
    seeds = Seeds()
    chosen = sorted(set.intersection(*(set(seeds.check(v, policy_seeds)) for v in VARIANTS)))
    layouts = figure1_layouts(episodes, seed=seed)
    user = UserConfig(seed=seed)

    fig, axes = plt.subplots(1, 3, figsize=(13.5, 5.0), constrained_layout=True)
    summary: dict[str, Any] = {}
    for ax, panel in zip(axes, PANELS, strict=True):
        results = {s: run_seed(seeds, panel.run, s, layouts, user, keep_trajectories=True) for s in chosen}
        per_seed = {s: r.summary() for s, r in results.items()}
        entry = across(per_seed)
        shown_seed = representative(per_seed)
        entry["shown_seed"] = shown_seed
        summary[panel.key] = {"variant": panel.run.variant, "condition": panel.run.condition, **entry}
        draw_workspace(ax)
        for i in range(min(shown, episodes)):
            colour = TRAJECTORY_COLOURS[i % len(TRAJECTORY_COLOURS)]
            traj = results[shown_seed].trajectories[i]
            ax.plot(traj[:, 0], traj[:, 1], color=colour, lw=1.6, alpha=0.9, zorder=2)
            draw_layout(ax, layouts.starts[i], layouts.subgoals[i], layouts.goals[i], colour)
        ax.set_title(_title(panel.title, entry, episodes, shown_seed), fontsize=10)
        arena = task_of(panel.run.variant).plane.arena[1][0]
        ax.set_xlim(-arena * 0.85, arena * 0.85)
        ax.set_ylim(-1.25, 1.25)
        ax.set_aspect("equal")
        ax.set_xlabel("x (user)")
        ax.set_ylabel("y (policy)")
    fig.legend(handles=layout_legend(), loc="lower center", ncol=4, bbox_to_anchor=(0.5, -0.01), frameon=False)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "figure1.png", dpi=130, bbox_inches="tight")
    plt.close(fig)

    for key, run in EXTRAS.items():
        summary[key] = _across_seeds(seeds, run, chosen, episodes, seed, BANDS[0])
    if with_grid:
        summary["grid"] = grid(seeds, chosen, episodes, seed)
    summary["config"] = {
        "episodes": episodes,
        "seed": seed,
        "policy_seeds": chosen,
        "projection": DEFAULT_PROJECTION_NAME,
        "expectation_error": f"W on IODA's own projection ({DEFAULT_PROJECTION_NAME}), pooled over steps: "
        "circular for IODA and always-project",
        "expectation_error_independent": f"W on {independent_of(DEFAULT_PROJECTION_NAME)} (not IODA's distance), "
        "mean per episode, then over episodes",
        "ci95": "Student's t over the policy seeds (one value per seed); rates clipped to [0, 1]",
        "user": "x-position controller, no noise",
        "layouts": "figure1_layouts: one subgoal 0.2-0.4 beyond the side of the workspace (grid: every band)",
        "seconds": round(time.perf_counter() - started, 1),
    }
    write_json(out / "figure1.json", summary)
    return summary


def describe(summary: dict[str, Any], out: Path) -> list[str]:
    """What ``ioda figure1`` prints: each panel's success across seeds, and the files written."""
    lines = []
    for panel in PANELS:
        entry = summary[panel.key]
        low, high = entry["ci95"]["success_rate"]
        per_seed = ", ".join(f"{s}: {v['success_rate']:.1%}" for s, v in entry["per_seed"].items())
        lines.append(f"{panel.key:>20}: success {entry['success_rate']:.1%} [{low:.1%}, {high:.1%}] (seeds {per_seed})")
    return [*lines, f"wrote {out / 'figure1.png'} and {out / 'figure1.json'}"]


def _title(title: str, entry: dict[str, Any], episodes: int, shown_seed: int) -> str:
    low, high = entry["ci95"]["success_rate"]
    seconds = entry["time_to_complete_s"]
    timing = "never completed" if seconds != seconds else f"{seconds:.1f} s to complete"
    shown = entry["per_seed"][str(shown_seed)]["success_rate"]
    n = len(entry["seeds"])
    return (
        f"{title}\nsuccess {entry['success_rate']:.0%} [{low:.0%}, {high:.0%}] over {n} policy seeds\n"
        f"{timing}; drawn: seed {shown_seed} ({shown:.0%} of {episodes})"
    )
