"""The paper's Figure 1 from our own code: a scripted x-user on novel tasks, three panels.

(a) IODA on the exit-penalty policy, (b) the exit-penalty policy without imagined states,
(c) the return-first policy without imagined states. All three run on the same layouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.figures import TRAJECTORY_COLOURS, draw_layout, draw_workspace, layout_legend
from analysis.json_values import write_json
from policies.bundle import Bundle, load_bundle
from policies.envs import SPEC
from policies.layouts import Layouts, figure1_layouts
from policies.partition import Partition
from policies.simulate import Expectation, SimResult, simulate
from policies.users import ScriptedUser, UserConfig


@dataclass(frozen=True)
class Panel:
    key: str
    title: str
    variant: str
    condition: str


PANELS = (
    Panel("ioda", "(a) IODA", "exit-penalty", "ioda"),
    Panel("naive_exit_penalty", "(b) Out-of-distribution,\nno imagined state", "exit-penalty", "naive"),
    Panel("naive_return_first", "(c) Must return to workspace,\nno imagined state", "return-first", "naive"),
)


def run_panel(bundle: Bundle, condition: str, layouts: Layouts, seed: int) -> SimResult:
    return simulate(
        bundle.controller(condition),
        bundle.variant,
        layouts,
        ScriptedUser(UserConfig(seed=seed)),
        Partition(),
        Expectation(bundle.history, bundle.projector),
        keep_trajectories=True,
    )


def figure1(out: Path, episodes: int = 100, seed: int = 0, shown: int = 6) -> dict[str, Any]:
    """Write ``figure1.png`` and ``figure1.json`` into ``out`` and return the JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layouts = figure1_layouts(episodes, seed=seed)
    bundles = {v: load_bundle(v) for v in {p.variant for p in PANELS}}
    results = {p.key: run_panel(bundles[p.variant], p.condition, layouts, seed) for p in PANELS}

    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.9), constrained_layout=True)
    for ax, panel in zip(axes, PANELS, strict=True):
        res = results[panel.key]
        draw_workspace(ax)
        for i in range(min(shown, episodes)):
            colour = TRAJECTORY_COLOURS[i % len(TRAJECTORY_COLOURS)]
            traj = res.trajectories[i]
            ax.plot(traj[:, 0], traj[:, 1], color=colour, lw=1.6, alpha=0.9, zorder=2)
            draw_layout(ax, layouts.starts[i], layouts.subgoals[i], layouts.goals[i], colour)
        rate = res.summary()["success_rate"]
        ax.set_title(f"{panel.title}\nsuccess {rate:.0%} of {episodes} tasks", fontsize=11)
        ax.set_xlim(-SPEC.arena * 0.85, SPEC.arena * 0.85)
        ax.set_ylim(-1.25, 1.25)
        ax.set_aspect("equal")
        ax.set_xlabel("x (user)")
        ax.set_ylabel("y (policy)")
    fig.legend(handles=layout_legend(), loc="lower center", ncol=4, bbox_to_anchor=(0.5, -0.08), frameon=False)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "figure1.png", dpi=130, bbox_inches="tight")
    plt.close(fig)

    summary: dict[str, Any] = {p.key: results[p.key].summary() for p in PANELS}
    summary["config"] = {
        "episodes": episodes,
        "seed": seed,
        "user": "x-position controller, no noise",
        "layouts": "figure1_layouts: one subgoal 0.2-0.4 beyond the side of the workspace",
    }
    write_json(out / "figure1.json", summary)
    return summary
