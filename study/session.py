"""A participant's session: the state machine that walks their plan, step by step.

The session holds no I/O of its own. It persists through a :class:`SessionStore` (the database in
the server, memory in tests), and the browser adapter and the headless runner both drive it
through the same methods, so they write the same rows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from study.answers import Answer, check_answers
from study.definition import (
    Completion,
    Layout,
    PracticeTrial,
    PredictionTrial,
    Question,
    StudyDefinition,
    expand_items,
)
from study.plan import PlanPosition, PlanStep, Rollout, build_plan
from study.records import RecordSink, StepRecord
from study.task import StudyTask
from study.teleop import TeleopTrial


class SessionError(Exception):
    """An action that does not fit the participant's current step (a stale tab, a replayed request)."""


@dataclass(frozen=True)
class OpenTrial:
    """A trial row, new or found again on resume, with the positions logged for it so far."""

    id: int
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """The state after each logged step (a teleop or practice trial: its ``next_state``), in order."""
    outcome: str | None = None
    """Set when the trial was already closed (a reload after the click, before the step moved on)."""
    clicked: list[float] | None = None
    """A prediction answered before a reload: where the participant clicked."""


class SessionStore(Protocol):
    steps: RecordSink

    def save_position(self, participant_id: int, position: PlanPosition, *, finished: bool = False) -> None: ...

    def open_trial(
        self,
        participant_id: int,
        plan_index: int,
        kind: str,
        condition: str | None,
        block: int | None,
        layout: dict[str, Any],
    ) -> OpenTrial: ...

    def close_trial(self, trial_id: int, outcome: str, *, steering_s: float | None = None) -> None: ...

    def record_prediction(self, participant_id: int, trial_id: int, values: dict[str, Any]) -> None: ...

    def record_answers(
        self, participant_id: int, questionnaire: str, condition: str | None, answers: Sequence[Answer]
    ) -> None: ...


@dataclass
class Participant:
    id: int
    condition_order: list[str]
    position: PlanPosition | None = None
    watched: list[int] = field(default_factory=list)
    """Shipped-history episode ids of the rollouts watched so far: this participant's D."""


@dataclass(frozen=True)
class PredictionPrompt:
    trial: PredictionTrial
    command: np.ndarray
    label: str | None


@dataclass(frozen=True)
class PredictionResult:
    path: np.ndarray
    clicked: np.ndarray
    error: float
    show: bool


def layout_dict(layout: Layout) -> dict[str, Any]:
    return {"start": list(layout.start), "goal": list(layout.goal), "subgoals": [list(s) for s in layout.subgoals]}


class ParticipantSession:
    def __init__(
        self, definition: StudyDefinition, task: StudyTask, participant: Participant, store: SessionStore
    ) -> None:
        self.definition = definition
        self.task = task
        self.participant = participant
        self.store = store
        self.plan = build_plan(definition, participant.condition_order)  # type: ignore[arg-type]
        if participant.position is None:
            participant.position = PlanPosition.first(self.plan)
        self._offset = participant.position.locate(self.plan)

    # -- where we are -------------------------------------------------------------------------
    @property
    def step(self) -> PlanStep:
        return self.plan[self._offset]

    @property
    def offset(self) -> int:
        return self._offset

    @property
    def finished(self) -> bool:
        return self.step.phase == "done"

    def _expect(self, *phases: str) -> PlanStep:
        if self.step.phase not in phases:
            needed = " or ".join(phases)
            raise SessionError(f"this action needs a {needed} step, the participant is at {self.step.phase}")
        return self.step

    def advance(self) -> PlanStep:
        if self.finished:
            raise SessionError("the session is already complete")
        self._offset += 1
        self.participant.position = self.step.position
        self.store.save_position(self.participant.id, self.step.position, finished=self.finished)
        return self.step

    def accept(self) -> PlanStep:
        """Consent given, or instructions read."""
        self._expect("consent", "instructions")
        return self.advance()

    # -- familiarisation -----------------------------------------------------------------------
    def rollout(self) -> tuple[int, np.ndarray]:
        """(episode id, states) of the rollout to watch now."""
        payload = self._expect("familiarisation").payload
        assert isinstance(payload, Rollout)
        episode = self.task.episode_for(payload.seed, self.definition.familiarisation.min_steps)
        return episode, self.task.rollout(episode)

    def finish_rollout(self) -> PlanStep:
        """The rollout was watched to the end: log its steps, add it to D, move on."""
        episode, states = self.rollout()
        h = self.task.bundle.history
        rows = np.flatnonzero(h.episode == episode)
        task = self.task.task
        first = states[0]
        layout = {"episode": episode, "start": first[list(task.start)].tolist(), "goal": task.goals(first).tolist()}
        trial = self.store.open_trial(self.participant.id, self._offset, "familiarisation", None, None, layout)
        scores = self.task.bundle.svdd.score(h.states[rows])
        flags = scores > self.task.bundle.svdd.threshold
        for t, (row, score, flag) in enumerate(zip(rows, scores, flags, strict=True), start=1):
            act = h.actions[row].astype(float).tolist()
            self.store.steps.submit(
                StepRecord(
                    trial_id=trial.id,
                    t=t,
                    sim_time=t / self.definition.control_rate_hz,
                    state=h.states[row].astype(float).tolist(),
                    user_action=[0.0] * len(task.axes),
                    policy_action=act,
                    executed_action=act,
                    condition=None,
                    ood=bool(flag),
                    ood_score=float(score),
                    imagined_state=None,
                    next_state=h.next_states[row].astype(float).tolist(),
                )
            )
        self.store.close_trial(trial.id, "watched")
        if episode not in self.participant.watched:
            self.participant.watched.append(episode)
        return self.advance()

    # -- predictions ---------------------------------------------------------------------------
    def prediction(self) -> PredictionPrompt:
        step = self._expect("prediction")
        trial = step.payload
        assert isinstance(trial, PredictionTrial)
        command = np.array([float(trial.user_command.get(a, 0.0)) for a in self.task.task.axis_names])
        return PredictionPrompt(trial, command, step.label)

    def _prediction_row(self, trial: PredictionTrial) -> OpenTrial:
        step = self.step
        return self.store.open_trial(
            self.participant.id, self._offset, "prediction", step.condition, None, layout_dict(trial)
        )

    def _result(self, prompt: PredictionPrompt, click: np.ndarray) -> tuple[PredictionResult, np.ndarray]:
        """The true outcome of the prompt under the step's condition, and the result for this click."""
        trial = prompt.trial
        controller = self.task.controller(self.step.condition or "naive", self.participant.watched)
        outcome = self.task.outcome(controller, trial.start, trial.goal, prompt.command, trial.steps_ahead)
        error = float(np.abs(outcome.final - click).sum())
        return PredictionResult(outcome.path, click, error, trial.show_outcome), outcome.final

    def answered_prediction(self) -> PredictionResult | None:
        """The current prediction's result if it was clicked before a reload (its outcome is then shown again)."""
        prompt = self.prediction()
        row = self._prediction_row(prompt.trial)
        if row.outcome is None or row.clicked is None:
            return None
        return self._result(prompt, np.asarray(row.clicked, float))[0]

    def submit_prediction(self, clicked: Sequence[float], *, advance: bool = True) -> PredictionResult:
        """Record the click and the true outcome; ``advance=False`` leaves the step for the caller to
        end with :meth:`advance` once the outcome has been shown (a reload before then shows it again)."""
        prompt = self.prediction()
        click = np.asarray(clicked, float)
        bound = self.task.task.plane.click_bound
        if click.shape != (2,) or not np.all(np.isfinite(click)) or np.any(np.abs(click) > bound):
            raise SessionError(f"a prediction is a point on the plane within ±{bound}, got {list(clicked)}")
        trial = prompt.trial
        row = self._prediction_row(trial)
        if row.outcome is not None:  # already answered before a reload: keep the first answer only
            first = np.asarray(row.clicked, float) if row.clicked is not None else click
            result = self._result(prompt, first)[0]
            if advance:
                self.advance()
            return result
        result, final = self._result(prompt, click)
        self.store.record_prediction(
            self.participant.id,
            row.id,
            {
                "condition": self.step.condition,
                "state_shown": self.task.task.state_of(trial.start, trial.goal).tolist(),
                "user_command": prompt.command.tolist(),
                "steps_ahead": trial.steps_ahead,
                "clicked": click.tolist(),
                "true_outcome": final.tolist(),
                "error": result.error,
            },
        )
        self.store.close_trial(row.id, "predicted")
        if advance:
            self.advance()
        return result

    # -- teleop (and the practice try, which runs the same way) ------------------------------------
    def start_teleop(self) -> TeleopTrial:
        """The current teleop or practice trial, resumed from its last logged step if it was started before.

        A trial that had already ended (the process stopped between its last step and the move to the next
        step) comes back ended: it never runs past its time limit, whatever the moment of a crash.
        """
        step = self._expect("teleop", "practice")
        layout = step.payload
        assert isinstance(layout, Layout)
        if isinstance(layout, PracticeTrial):  # the policy as in familiarisation; no condition is shown or logged
            condition, policy, time_limit = None, "naive", layout.time_limit_s
        else:
            assert step.condition is not None
            condition, policy, time_limit = step.condition, step.condition, self.definition.teleop.time_limit_s
        row = self.store.open_trial(
            self.participant.id, self._offset, step.phase, condition, step.block, layout_dict(layout)
        )
        trial = TeleopTrial(
            trial_id=row.id,
            condition=condition,
            controller=self.task.controller(policy, self.participant.watched),
            partition=self.task.partition,
            variant=self.task.variant,
            start=layout.start,
            goal=layout.goal,
            subgoals=layout.subgoals,
            control_hz=self.definition.control_rate_hz,
            time_limit_s=time_limit,
            spec=self.task.spec,
        )
        if len(row.states):
            trial.resume(row.states)
        if row.outcome is not None:
            trial.outcome, trial.closed = row.outcome, True  # type: ignore[assignment]
        return trial

    def end_teleop(self, trial: TeleopTrial) -> None:
        """Close the ended trial's row (outcome, time steered) at once: before any pause that shows the outcome."""
        if trial.outcome is None:
            raise SessionError("the teleop trial has not ended yet")
        if not trial.closed:
            self.store.close_trial(trial.trial_id, trial.outcome, steering_s=trial.steering_s)
            trial.closed = True

    def finish_teleop(self, trial: TeleopTrial) -> PlanStep:
        """Close the ended trial (if :meth:`end_teleop` has not) and move on."""
        self._expect("teleop", "practice")
        self.end_teleop(trial)
        return self.advance()

    # -- questionnaires ------------------------------------------------------------------------
    def questions(self) -> tuple[Question, ...]:
        step = self._expect("questionnaire", "final_questionnaire")
        return expand_items(step.payload)  # type: ignore[arg-type]

    def submit_answers(self, given: Mapping[str, object]) -> PlanStep:
        answers = check_answers(self.questions(), given)
        step = self.step
        name = f"after_block:{step.block}" if step.phase == "questionnaire" else "final"
        self.store.record_answers(self.participant.id, name, step.condition, answers)
        return self.advance()

    # -- the end -------------------------------------------------------------------------------
    @property
    def completion(self) -> Completion:
        return self.definition.completion
