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

import numpy as np

from policies.controllers import Controller
from policies.envs import GoalNav2DVec, Variant, task
from policies.history import History
from policies.layouts import Layouts
from policies.partition import Partition
from policies.projection import Projector
from policies.users import ScriptedUser

TAIL_STEPS = 40
"""How many final steps of a failed episode :func:`failures` looks at."""
STUCK_METRES = 0.1
"""A failed episode whose robot moved less than this on the policy's axis over its tail was stuck."""
FAILURE_COUNTS = (
    *("failed", "subgoal_missed", "stuck", "not_imagined", "frozen"),
    *("tail_imagined_steps", "user_axis_dominates", "away_from_own_goal"),
)
"""The keys of :func:`failures`: episodes, then imagined steps of their tails."""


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
    episode_errors_independent: np.ndarray | None = None
    """Per episode, the mean expectation error under the independent W (None without one)."""
    failure_counts: dict[str, int] = field(default_factory=dict)
    trajectories: list[np.ndarray] = field(default_factory=list)

    def summary(self, control_hz: float = 20.0) -> dict[str, float | int | dict[str, int]]:
        ok = self.success
        out: dict[str, float | int | dict[str, int]] = {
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
        return out


def simulate(
    controller: Controller,
    variant: Variant,
    layouts: Layouts,
    user: ScriptedUser,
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
    env = GoalNav2DVec(variant)
    obs = env.reset(layouts.starts, layouts.goals, layouts.subgoals, novel=True)
    user.reset()
    errors: list[np.ndarray] = []
    independent_sum = np.zeros(env.n)
    ood_steps = total = 0
    trail = [env.pos.copy()]
    acted: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    imagined: list[np.ndarray] = []
    while not env.done.all():
        active = ~env.done
        u = user.command(env.pos, env.goal, env.subgoals, env.reached)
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
        acted.append(decision.acted_on)
        actions.append(decision.action)
        imagined.append(decision.imagined & active)
    stacked = np.stack(trail, axis=1)  # (n, T+1, 2); frozen episodes repeat their last point
    trajectories = [stacked[i, : int(env.t[i]) + 1] for i in range(env.n)] if keep_trajectories else []
    tails = Tails(stacked, np.stack(acted, axis=1), np.stack(actions, axis=1), np.stack(imagined, axis=1))
    counts = failures(env, tails, partition) if acted else {}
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
    )


@dataclass(frozen=True)
class Tails:
    """Every step of every episode, (n, T, ...): positions (T+1 of them), the states acted on, actions, imagined."""

    trail: np.ndarray
    acted: np.ndarray
    actions: np.ndarray
    imagined: np.ndarray


def failures(env: GoalNav2DVec, tails: Tails, partition: Partition) -> dict[str, int]:
    """What the failed episodes were doing over their last ``TAIL_STEPS`` steps.

    Episodes: ``subgoal_missed``, the robot never reached the subgoal (else it missed the goal after it). Of all
    failed ones, ``stuck``: the policy's axes moved less than ``STUCK_METRES``; ``not_imagined``: fewer than
    half of those steps acted on an imagined state (the detector let the real state through); ``frozen``:
    at least half did, on at most 3 distinct states of D.

    Imagined steps of those tails (``tail_imagined_steps``): in how many the imagined state was farther from
    its own goal on the user's axes than on the policy's (``user_axis_dominates``: there the reward barely
    constrains the policy's axis), and in how many the action on the policy's axis led away from the imagined
    state's own goal (``away_from_own_goal``).
    """
    failed = np.flatnonzero(~env.success)
    user = partition.user_mask
    counts = dict.fromkeys(FAILURE_COUNTS, 0)
    counts["failed"] = len(failed)
    for i in failed:
        end = int(env.t[i])
        tail = slice(max(0, end - TAIL_STEPS), end)
        moved = np.abs(tails.trail[i, end, ~user] - tails.trail[i, tail.start, ~user]).sum()
        shown = tails.imagined[i, tail]
        states, actions = tails.acted[i, tail][shown], tails.actions[i, tail][shown]
        counts["subgoal_missed"] += int(not env.reached[i].all())
        counts["stuck"] += int(moved < STUCK_METRES)
        if shown.mean() < 0.5:
            counts["not_imagined"] += 1
        elif len(np.unique(states, axis=0)) <= 3:
            counts["frozen"] += 1
        to_goal = states[:, 2:] - states[:, :2]  # [x, y, gx, gy]: the imagined state's way to its own goal
        counts["tail_imagined_steps"] += len(states)
        counts["user_axis_dominates"] += int((np.abs(to_goal[:, user]).sum(1) > np.abs(to_goal[:, ~user]).sum(1)).sum())
        counts["away_from_own_goal"] += int(((actions[:, ~user] * to_goal[:, ~user]).sum(1) < 0).sum())
    return counts
