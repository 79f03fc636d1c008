"""One teleop trial, tick by tick: user command → controller → u∘a → env step → record.

The trial knows nothing of clocks, browsers or databases: a driver calls :meth:`tick` at the
control rate with the participant's latest command and forwards the record to a sink. That is
why the browser loop and the headless runner are the same code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from policies.controllers import Controller
from policies.envs import GoalNav2DVec
from policies.partition import Partition
from study.records import StepRecord

Outcome = Literal["success", "timeout"]


@dataclass(frozen=True)
class TrialView:
    """What a renderer needs after a tick."""

    position: tuple[float, float]
    subgoals_reached: tuple[bool, ...]
    t: int
    done: bool
    outcome: Outcome | None
    newly_reached: tuple[int, ...]


class TeleopTrial:
    def __init__(
        self,
        *,
        trial_id: int,
        condition: str,
        controller: Controller,
        partition: Partition,
        variant: str,
        start: Sequence[float],
        goal: Sequence[float],
        subgoals: Sequence[Sequence[float]],
        control_hz: float,
        time_limit_s: float,
    ) -> None:
        self.trial_id = trial_id
        self.condition = condition
        self.controller = controller
        self.partition = partition
        self.control_hz = control_hz
        self.max_steps = max(1, round(time_limit_s * control_hz))
        self.env = GoalNav2DVec(variant)  # type: ignore[arg-type]
        subs = np.asarray(subgoals, float).reshape(1, -1, 2)
        self.obs = self.env.reset(np.array([start], float), np.array([goal], float), subs, novel=True)
        self.t = 0
        self.outcome: Outcome | None = None

    def resume(self, state: Sequence[float], t: int, reached: Sequence[bool], path_length: float = 0.0) -> None:
        """Continue from the last logged step: its next state, step count and subgoals reached."""
        self.env.pos[0] = np.asarray(state[:2], float)
        self.env.reached[0] = np.asarray(reached, bool) | ~self.env.has_subgoal[0]
        self.env.path_length[0] = path_length
        self.env.t[0] = t
        self.obs = self.env.obs()
        self.t = t

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def tick(self, user_command: Sequence[float]) -> tuple[StepRecord, TrialView]:
        if self.done:
            raise RuntimeError("tick on a finished trial")
        u = np.clip(np.asarray(user_command, float), -1.0, 1.0)
        state = self.obs[0].astype(float)
        before = self.env.reached[0].copy()
        decision = self.controller.decide(self.obs)
        executed = self.partition.combine(u, decision.action[0])
        self.obs = self.env.step(executed[None, :]).obs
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
        )
        reached = self.env.reached[0]
        view = TrialView(
            position=(float(self.env.pos[0, 0]), float(self.env.pos[0, 1])),
            subgoals_reached=tuple(bool(r) for r in reached[self.env.has_subgoal[0]]),
            t=self.t,
            done=self.done,
            outcome=self.outcome,
            newly_reached=tuple(int(i) for i in np.flatnonzero(reached & ~before)),
        )
        return record, view
