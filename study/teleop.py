"""One teleop trial, tick by tick: user command → controller → u∘a → env step → record.

The trial knows nothing of clocks, browsers or databases: a driver calls :meth:`tick` at the
control rate with the participant's latest command and forwards the record to a sink. That is
why the browser loop and the headless runner are the same code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

import numpy as np

from policies.controllers import Controller, Decision, decide_each
from policies.partition import Partition
from policies.tasks import task_of
from study.records import StepRecord, utcnow

Outcome = Literal["success", "timeout"]


@dataclass(frozen=True)
class TrialView:
    """What a renderer needs after a tick."""

    position: tuple[float, float]
    subgoals_reached: tuple[bool, ...]
    fill: tuple[float, ...]
    """How far along each subgoal is (0-1): a pot's water against its target; 0 or 1 where it is reached or not."""
    state: tuple[float, ...]
    """The task's whole state (the renderer draws what it needs of it: the can's tilt, say)."""
    t: int
    done: bool
    outcome: Outcome | None
    newly_reached: tuple[int, ...]


class TeleopTrial:
    def __init__(
        self,
        *,
        trial_id: int,
        condition: str | None,
        controller: Controller,
        partition: Partition,
        variant: str,
        start: Sequence[float],
        goal: Sequence[float],
        subgoals: Sequence[Sequence[float]],
        control_hz: float,
        time_limit_s: float,
        spec: Any = None,
    ) -> None:
        """A trial of the variant's task; ``start``, ``goal`` and ``subgoals`` as the study's layout gives them."""
        self.trial_id = trial_id
        self.condition = condition
        self.controller = controller
        self.partition = partition
        self.control_hz = control_hz
        self.max_steps = max(1, round(time_limit_s * control_hz))
        task = self.task = task_of(variant)
        # The trial's length is the study's (time limit x control rate), never the training episode's.
        self.env = task.vector_env(variant, spec, max_steps=None)
        first, target, subs = task.layout_arrays(start, goal, subgoals)
        self.obs = self.env.reset(first[None], target[None], subs[None], novel=True)
        self.t = 0
        self.outcome: Outcome | None = None
        self.closed = False
        """Whether the trial's row has its outcome (the session closes it once, at once when it ends)."""
        self.path_so_far = self.env.pos[:1].copy()
        """Where the robot has been when the trial (re)starts: the start, and on resume every logged position."""

    def resume(self, states: np.ndarray) -> None:
        """Continue after the logged steps: ``states`` is the state after each (its ``next_state``), in order.

        The task's env takes its progress from them (subgoals reached, water poured). A trial whose log already
        reaches its time limit, or ends at the goal after every subgoal, is over: it is never ticked again (no step
        past the limit, whatever the moment the process stopped).
        """
        states = np.asarray(states, float).reshape(-1, len(self.task.state))
        if not len(states):
            return
        self.path_so_far = np.vstack([self.path_so_far[:1], self.task.positions(states)])
        self.env.resume(states)
        self.t = len(states)
        self.obs = self.env.obs()
        if self.env.success[0]:
            self.outcome = "success"
        elif self.t >= self.max_steps:
            self.outcome = "timeout"

    @property
    def steering_s(self) -> float:
        """Seconds steered so far: the steps taken over the control rate (no countdown, no pause)."""
        return self.t / self.control_hz

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def tick(self, user_command: Sequence[float]) -> tuple[StepRecord, TrialView]:
        return tick_all([self], [user_command])[0]

    def _finish_step(
        self,
        u: np.ndarray,
        state: np.ndarray,
        before: np.ndarray,
        decision: Decision,
        executed: np.ndarray,
        at: datetime,
    ) -> tuple[StepRecord, TrialView]:
        """After the env step: outcome, the step's record and what the renderer shows."""
        self.obs = self.env.obs()
        self.t += 1
        if self.env.success[0]:
            self.outcome = "success"
        elif self.env.at_goal[0]:
            self.env.done[0] = False  # the goal before every subgoal is not the task: keep going
            self.env.at_goal[0] = False
        if self.outcome is None and self.t >= self.max_steps:
            self.outcome = "timeout"
        imagined = decision.imagined_state(0)
        record = StepRecord(
            trial_id=self.trial_id,
            t=self.t,
            sim_time=self.t / self.control_hz,
            state=state.tolist(),
            user_action=self.partition.user_part(u).tolist(),
            policy_action=decision.action[0].tolist(),
            executed_action=executed.tolist(),
            condition=self.condition,
            ood=bool(decision.ood[0]),
            ood_score=float(decision.score[0]),
            imagined_state=None if imagined is None else imagined.tolist(),
            next_state=self.obs[0].astype(float).tolist(),
            at=at,
        )
        return record, self.view(before)

    def view(self, before: np.ndarray | None = None) -> TrialView:
        """What a renderer shows now; ``before``: the subgoals reached before the last step (for what is new)."""
        reached = self.env.reached[0]
        has = self.env.has_subgoal[0]
        newly = () if before is None else tuple(int(i) for i in np.flatnonzero(reached & ~before))
        return TrialView(
            position=(float(self.env.pos[0, 0]), float(self.env.pos[0, 1])),
            subgoals_reached=tuple(bool(r) for r in reached[has]),
            fill=tuple(float(f) for f in self.env.fill()[0][has]),
            state=tuple(float(v) for v in self.env.state()[0]),
            t=self.t,
            done=self.done,
            outcome=self.outcome,
            newly_reached=newly,
        )


def tick_all(
    trials: Sequence[TeleopTrial], commands: Sequence[Sequence[float]], at: datetime | None = None
) -> list[tuple[StepRecord, TrialView]]:
    """One control step of every trial, each with its participant's command; the same as one tick each.

    A served study ticks all its running trials on one clock: the policy, the detector and the env
    each run once for all of them rather than once per participant (see ``decide_each``). ``at`` is the
    step's time, the moment the commands were read (default: now), the same for every trial of the round.
    """
    if any(t.done for t in trials):
        raise RuntimeError("tick on a finished trial")
    at = at or utcnow()
    us = [np.clip(np.asarray(c, float), -1.0, 1.0) for c in commands]
    states = [t.obs[0].astype(float) for t in trials]
    befores = [t.env.reached[0].copy() for t in trials]
    decisions = decide_each([t.controller for t in trials], np.stack(states))
    executed = [t.partition.combine(u, d.action[0]) for t, u, d in zip(trials, us, decisions, strict=True)]
    groups: dict[tuple[object, ...], list[int]] = {}
    for i, t in enumerate(trials):
        groups.setdefault(t.env.kind(), []).append(i)
    for rows in groups.values():
        envs = [trials[i].env for i in rows]
        if len(envs) == 1:
            envs[0].step(executed[rows[0]][None, :])
            continue
        joined = type(envs[0]).join(envs)
        joined.step(np.stack([executed[i] for i in rows]))
        joined.split(envs)
    return [
        t._finish_step(u, s, b, d, e, at)
        for t, u, s, b, d, e in zip(trials, us, states, befores, decisions, executed, strict=True)
    ]
