"""What the failed episodes of a simulated batch were doing: the 2-D goal-navigation task's stuck state (Figure 1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from policies.partition import Partition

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
class Tails:
    """Every step of every episode, (n, T, ...): positions (T+1 of them), the states acted on, actions, imagined."""

    trail: np.ndarray
    acted: np.ndarray
    actions: np.ndarray
    imagined: np.ndarray


def failures(env: Any, tails: Tails, partition: Partition) -> dict[str, int]:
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
