"""Headless, batched scripted-user episodes on novel tasks, with the paper's measures.

The expectation error makes the problem setting's equation (1) measurable. W, the paper's model of
the user, assumes the user expects the robot to do what it did in the nearest state they have seen
in D; so W(s) = T(s, u∘a_D) with a_D the action recorded at that nearest state, and the error of a
step is d(W(s), T(s, u∘a)) on the robot's position, L1 in world units.

"Nearest" needs a distance. Built on the same distance as IODA's projection, W scores IODA (and
always-project) 0 on every imagined step by construction: that figure is circular for them. So every
run can carry a second W, on a distance the projection does not use, and its error is averaged per
episode, then over episodes, so that the long episodes of failures do not dominate it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from policies.controllers import Controller
from policies.failures import Tails
from policies.history import History
from policies.layouts import Layouts
from policies.partition import Partition
from policies.projection import Projector
from policies.tasks import Task, TaskUser, default_task, task_of


@dataclass(frozen=True)
class Expectation:
    """W_D: the user's expectation, from the history they watched."""

    history: History
    projector: Projector
    task: Task = field(default_factory=default_task)

    def predict(self, pos: np.ndarray, states: np.ndarray, user: np.ndarray, partition: Partition) -> np.ndarray:
        _, idx = self.projector.nearest(states)
        return self.task.move(pos, partition.combine(user, self.history.actions[idx]))


@dataclass
class SimResult:
    success: np.ndarray
    steps: np.ndarray
    path_length: np.ndarray
    step_errors: np.ndarray
    """Expectation error of every executed step, pooled over episodes."""
    ood_steps: int
    total_steps: int
    episode_errors_independent: np.ndarray | None = None
    """Per episode, the mean expectation error under the independent W (None without one)."""
    failure_counts: dict[str, int] = field(default_factory=dict)
    trajectories: list[np.ndarray] = field(default_factory=list)
    """With ``keep_trajectories``: each episode's positions, from its start."""
    states: list[np.ndarray] = field(default_factory=list)
    """With ``keep_trajectories``: each episode's full states (float64), from its start (the tilt, for watering)."""
    task_measures: dict[str, Any] = field(default_factory=dict)
    """The task's own measures of the batch (``Task.episode_measures``: water per pot, spilled, …)."""

    def summary(self, control_hz: float = 20.0) -> dict[str, float | int | dict[str, int]]:
        ok = self.success
        out: dict[str, Any] = {
            "episodes": len(ok),
            "success_rate": float(ok.mean()) if len(ok) else 0.0,
            "time_to_complete_steps": float(self.steps[ok].mean()) if ok.any() else float("nan"),
            "time_to_complete_s": float(self.steps[ok].mean() / control_hz) if ok.any() else float("nan"),
            "path_length": float(self.path_length.mean()),
            "path_length_success": float(self.path_length[ok].mean()) if ok.any() else float("nan"),
            "expectation_error": float(self.step_errors.mean()) if len(self.step_errors) else float("nan"),
            "ood_fraction": self.ood_steps / max(self.total_steps, 1),
        }
        if self.episode_errors_independent is not None:
            out["expectation_error_independent"] = float(np.mean(self.episode_errors_independent))
        if self.failure_counts:
            out["failures"] = dict(self.failure_counts)
        return out | self.task_measures


def simulate(
    controller: Controller,
    variant: str,
    layouts: Layouts,
    user: TaskUser,
    partition: Partition,
    expectation: Expectation,
    *,
    independent: Expectation | None = None,
    keep_trajectories: bool = False,
) -> SimResult:
    """Run every layout as one episode, all in lock-step: user → controller → u∘a → env step.

    ``expectation`` gives ``step_errors`` (pooled over steps); ``independent``, a W on another distance,
    gives ``episode_errors_independent`` (mean per episode).
    """
    task = task_of(variant)
    env = task.vector_env(variant)
    obs = env.reset(layouts.starts, layouts.goals, layouts.subgoals, novel=True)
    user.reset()
    errors: list[np.ndarray] = []
    independent_sum = np.zeros(env.n)
    ood_steps = total = 0
    trail = [env.pos.copy()]
    seen = [env.state()] if keep_trajectories else []
    acted: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    imagined: list[np.ndarray] = []
    while not env.done.all():
        active = ~env.done
        u = user.act(env)
        decision = controller.decide(obs)
        executed = partition.combine(u, decision.action)
        # W only for running episodes: most have ended long before the last failure times out.
        rows = np.flatnonzero(active)
        expected = expectation.predict(env.pos[rows], obs[rows], u[rows], partition)
        other = None if independent is None else independent.predict(env.pos[rows], obs[rows], u[rows], partition)
        res = env.step(executed)
        errors.append(np.abs(expected - env.pos[rows]).sum(axis=1))
        if other is not None:
            independent_sum[rows] += np.abs(other - env.pos[rows]).sum(axis=1)
        ood_steps += int(decision.ood[active].sum())
        total += int(active.sum())
        obs = res.obs
        trail.append(env.pos.copy())
        if keep_trajectories:
            seen.append(env.state())
        acted.append(decision.acted_on)
        actions.append(decision.action)
        imagined.append(decision.imagined & active)
    stacked = np.stack(trail, axis=1)  # (n, T+1, 2); frozen episodes repeat their last point
    trajectories = [stacked[i, : int(env.t[i]) + 1] for i in range(env.n)] if keep_trajectories else []
    full = np.stack(seen, axis=1) if keep_trajectories else None
    states = [full[i, : int(env.t[i]) + 1] for i in range(env.n)] if full is not None else []
    tails = Tails(stacked, np.stack(acted, axis=1), np.stack(actions, axis=1), np.stack(imagined, axis=1))
    counts = task.failures(env, tails, partition) if acted else {}
    return SimResult(
        success=env.success.copy(),
        steps=env.t.copy(),
        path_length=env.path_length.copy(),
        step_errors=np.concatenate(errors) if errors else np.zeros(0),
        ood_steps=ood_steps,
        total_steps=total,
        episode_errors_independent=independent_sum / np.maximum(env.t, 1) if independent is not None else None,
        failure_counts=counts,
        trajectories=trajectories,
        states=states,
        task_measures=task.episode_measures(env),
    )
