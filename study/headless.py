"""Scripted participants that walk a whole study through the same session logic as the browser.

A scripted participant accepts consent, watches every rollout, predicts with the paper's model of
the user (W: the robot does what it did in the nearest state of the participant's D, plus their
own command) blurred by click noise, teleoperates with the scripted user, and answers the
questionnaires from how their block went. Everything lands in the same rows as a browser session.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from policies.projection import Projector
from policies.tasks import TaskUser
from policies.users import UserConfig
from study.definition import LikertItem, TextItem, TlxSubscale
from study.records import RecordSink
from study.session import ParticipantSession
from study.teleop import TeleopTrial


@dataclass(frozen=True)
class ScriptedParticipantConfig:
    seed: int = 0
    click_noise: float = 0.05
    """Std of the predicted click around W's prediction (world units)."""
    tremor_std: float = 0.1
    lag_steps: int = 2
    reaction_ms: float | None = None
    """A reaction time in milliseconds; when set, it replaces ``lag_steps`` at the study's control rate."""
    keys: bool = False
    """Steer with bang-bang keys (full left, nothing, full right) as a person on a keyboard does, not a slider."""
    dead_band: float = 0.05
    """With ``keys``: no key is held while the remaining distance is within this (metres)."""
    by_condition: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    """Overrides of the fields above under one condition, e.g. ``{"naive": {"lag_steps": 10, "click_noise": 0.3}}``:
    a simulated study with a known effect of its own, on top of the one the controllers make."""

    def under(self, condition: str | None) -> ScriptedParticipantConfig:
        """The config in force under ``condition`` (``self`` when nothing is overridden for it)."""
        changes = self.by_condition.get(condition or "", {})
        return replace(self, **changes, by_condition={}) if changes else self  # type: ignore[arg-type]


def expected_position(
    session: ParticipantSession, start: np.ndarray, goal: np.ndarray, command: np.ndarray, steps: int
) -> np.ndarray:
    """W iterated ``steps`` times: at each state, the action recorded at the nearest state of D (with the
    participant's own command on their axes), stepped by the task's env at the study's pace."""
    study_task = session.task
    history = study_task.seen_history(session.participant.watched)
    projector = Projector(history.states, study_task.bundle.projection)
    env = study_task.task.vector_env(study_task.variant, study_task.spec, max_steps=None)
    first, target, _ = study_task.task.layout_arrays(start, goal, [])
    env.reset(first[None], target[None], novel=True)
    for _ in range(steps):
        _, idx = projector.nearest(env.state()[0])
        env.step(study_task.partition.combine(command, history.actions[int(idx)])[None])
        env.done[:] = False  # W is asked where the robot is after k steps, goal or not
    return env.pos[0].copy()


def scripted_user(session: ParticipantSession, config: ScriptedParticipantConfig) -> TaskUser:
    """The participant's steering (the task's scripted user), at the study's pace and control rate."""
    hz = session.definition.control_rate_hz
    lag = config.lag_steps if config.reaction_ms is None else UserConfig.lag_for(config.reaction_ms, hz)
    user = UserConfig(
        tremor_std=config.tremor_std, lag_steps=lag, keys=config.keys, dead_band=config.dead_band, seed=config.seed
    )
    return session.task.task.scripted_user(user, session.task.spec)


def skip_to(session: ParticipantSession, phase: str) -> None:
    """Walk the session to the first step of ``phase`` the quickest way (tests, demos, admins)."""
    while session.step.phase != phase and not session.finished:
        current = session.step.phase
        if current == "familiarisation":
            session.finish_rollout()
        elif current == "prediction":
            session.submit_prediction([0.0, 0.0])
        elif current in ("consent", "instructions"):
            session.accept()
        elif current in ("practice", "teleop"):  # left alone until its time is up
            trial = session.start_teleop()
            while not trial.done:
                session.store.steps.submit(trial.tick(np.zeros(len(trial.task.axes)))[0])
            session.finish_teleop(trial)
        elif current in ("questionnaire", "final_questionnaire"):
            session.submit_answers(scripted_answers(session, 0.5, np.random.default_rng(0)))
        else:
            raise ValueError(f"skip_to({phase!r}) cannot skip a {current} step")


def scripted_command(trial: TeleopTrial, user: TaskUser) -> np.ndarray:
    """The scripted user's command for the trial's current state."""
    return user.act(trial.env)[0]


def drive_teleop(trial: TeleopTrial, user: TaskUser, sink: RecordSink) -> None:
    """Run a trial to its end with a scripted user, as fast as the machine allows."""
    while not trial.done:
        record, _ = trial.tick(scripted_command(trial, user))
        sink.submit(record)


def run_participant(session: ParticipantSession, config: ScriptedParticipantConfig) -> None:
    """Walk the session from wherever it stands to the completion step."""
    rng = np.random.default_rng(config.seed)
    users: dict[str | None, TaskUser] = {}  # one per condition that overrides the user, else the shared one

    def user_for(condition: str | None) -> TaskUser:
        own = config.under(condition)
        key = condition if own is not config else None
        if key not in users:
            users[key] = scripted_user(session, own)
        return users[key]

    block_results: dict[int, list[bool]] = {}
    while not session.finished:
        phase = session.step.phase
        if phase in ("consent", "instructions"):
            session.accept()
        elif phase == "familiarisation":
            session.finish_rollout()
        elif phase == "prediction":
            prompt = session.prediction()
            guess = expected_position(
                session,
                np.array(prompt.trial.start),
                np.array(prompt.trial.goal),
                prompt.command,
                prompt.trial.steps_ahead,
            )
            session.submit_prediction(guess + rng.normal(0, config.under(session.step.condition).click_noise, 2))
        elif phase == "practice":
            trial = session.start_teleop()
            user = user_for(None)
            user.reset()
            drive_teleop(trial, user, session.store.steps)
            session.finish_teleop(trial)
        elif phase == "teleop":
            block = session.step.block or 0
            user = user_for(session.step.condition)
            trial = session.start_teleop()
            user.reset()
            drive_teleop(trial, user, session.store.steps)
            block_results.setdefault(block, []).append(trial.outcome == "success")
            session.finish_teleop(trial)
        elif phase in ("questionnaire", "final_questionnaire"):
            rate = np.mean(block_results.get(session.step.block or 0, [True])) if phase == "questionnaire" else 0.5
            session.submit_answers(scripted_answers(session, float(rate), rng))


def scripted_answers(session: ParticipantSession, success_rate: float, rng: np.random.Generator) -> dict[str, object]:
    """Answers that follow how the block went: more success, higher agreement and lower workload."""
    answers: dict[str, object] = {}
    for q in session.questions():
        if isinstance(q, LikertItem):
            centre = 1 + (q.points - 1) * success_rate
            answers[q.id] = int(np.clip(round(centre + rng.normal(0, 0.7)), 1, q.points))
        elif isinstance(q, TlxSubscale):
            load = 20 + 60 * (1 - success_rate) + rng.normal(0, 8)
            answers[q.id] = int(np.clip(round(load / 5) * 5, 0, 100))
        elif isinstance(q, TextItem):
            answers[q.id] = "scripted participant"
    return answers
