"""Headless, batched scripted-user episodes on novel tasks, with the paper's measures.

The expectation error makes the problem setting's equation (1) measurable. W, the paper's model of
the user, assumes the user expects the robot to do what it did in the nearest state they have seen
in D; so W(s) = T(s, u∘a_D) with a_D the action recorded at that nearest state, and the error of a
step is d(W(s), T(s, u∘a)) on the robot's position, L1 in world units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from policies.controllers import Controller
from policies.envs import GoalNav2DVec, Variant, task
from policies.history import History
from policies.layouts import Layouts
from policies.partition import Partition
from policies.projection import Projector
from policies.users import ScriptedUser


@dataclass(frozen=True)
class Expectation:
    """W_D: the user's expectation, from the history they watched."""

    history: History
    projector: Projector

    def predict(self, pos: np.ndarray, states: np.ndarray, user: np.ndarray, partition: Partition) -> np.ndarray:
        _, idx = self.projector.nearest(states)
        return task.move(pos, partition.combine(user, self.history.actions[idx]))


@dataclass
class SimResult:
    success: np.ndarray
    steps: np.ndarray
    path_length: np.ndarray
    step_errors: np.ndarray
    """Expectation error of every executed step, pooled over episodes."""
    ood_steps: int
    total_steps: int
    trajectories: list[np.ndarray] = field(default_factory=list)

    def summary(self, control_hz: float = 20.0) -> dict[str, float | int]:
        ok = self.success
        return {
            "episodes": len(ok),
            "success_rate": float(ok.mean()) if len(ok) else 0.0,
            "time_to_complete_steps": float(self.steps[ok].mean()) if ok.any() else float("nan"),
            "time_to_complete_s": float(self.steps[ok].mean() / control_hz) if ok.any() else float("nan"),
            "path_length": float(self.path_length.mean()),
            "path_length_success": float(self.path_length[ok].mean()) if ok.any() else float("nan"),
            "expectation_error": float(self.step_errors.mean()) if len(self.step_errors) else float("nan"),
            "ood_fraction": self.ood_steps / max(self.total_steps, 1),
        }


def simulate(
    controller: Controller,
    variant: Variant,
    layouts: Layouts,
    user: ScriptedUser,
    partition: Partition,
    expectation: Expectation,
    *,
    keep_trajectories: bool = False,
) -> SimResult:
    """Run every layout as one episode, all in lock-step: user → controller → u∘a → env step."""
    env = GoalNav2DVec(variant)
    obs = env.reset(layouts.starts, layouts.goals, layouts.subgoals, novel=True)
    user.reset()
    errors: list[np.ndarray] = []
    ood_steps = total = 0
    trail = [env.pos.copy()] if keep_trajectories else []
    while not env.done.all():
        active = ~env.done
        u = user.command(env.pos, env.goal, env.subgoals, env.reached)
        decision = controller.decide(obs)
        executed = partition.combine(u, decision.action)
        expected = expectation.predict(env.pos, obs, u, partition)
        res = env.step(executed)
        errors.append(np.abs(expected - env.pos).sum(axis=1)[active])
        ood_steps += int(decision.ood[active].sum())
        total += int(active.sum())
        obs = res.obs
        if keep_trajectories:
            trail.append(env.pos.copy())
    trajectories: list[np.ndarray] = []
    if keep_trajectories:
        stacked = np.stack(trail, axis=1)  # (n, T+1, 2); frozen episodes repeat their last point
        trajectories = [stacked[i, : int(env.t[i]) + 1] for i in range(env.n)]
    return SimResult(
        success=env.success.copy(),
        steps=env.t.copy(),
        path_length=env.path_length.copy(),
        step_errors=np.concatenate(errors) if errors else np.zeros(0),
        ood_steps=ood_steps,
        total_steps=total,
        trajectories=trajectories,
    )
