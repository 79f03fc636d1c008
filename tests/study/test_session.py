"""The participant session and the scripted participant, on the shipped policies, in memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from policies.users import ScriptedUser
from study.answers import AnswerError
from study.definition import load_study
from study.design import condition_order
from study.headless import ScriptedParticipantConfig, run_participant, scripted_command, skip_to
from study.memory import MemoryStore
from study.session import Participant, ParticipantSession, SessionError
from study.task import StudyTask

DEMO = Path(__file__).resolve().parents[2] / "frontend_assets" / "studies" / "demo.yaml"


@pytest.fixture(scope="module")
def demo():  # type: ignore[no-untyped-def]
    definition = load_study(DEMO)
    return definition, StudyTask.of(definition)


def _session(demo, store: MemoryStore, pid: int = 1, seat: int = 0) -> ParticipantSession:  # type: ignore[no-untyped-def]
    definition, task = demo
    return ParticipantSession(definition, task, Participant(pid, condition_order(definition, seat)), store)


def test_scripted_participant_walks_the_whole_study(demo) -> None:  # type: ignore[no-untyped-def]
    definition, _ = demo
    store = MemoryStore()
    session = _session(demo, store)
    run_participant(session, ScriptedParticipantConfig(seed=3))
    assert session.finished and 1 in store.finished
    n_fam = definition.familiarisation.rollouts
    kinds = [t["kind"] for t in store.trials.values()]
    assert kinds.count("familiarisation") == n_fam
    assert kinds.count("teleop") == len(definition.teleop.trials) * len(definition.conditions)
    assert len(store.predictions) == len(definition.predictions) * len(definition.conditions)
    watched = session.participant.watched
    shown = [t["layout"]["episode"] for t in store.trials.values() if t["kind"] == "familiarisation"]
    assert watched and len(watched) == len(set(watched)) <= n_fam  # a D, and each episode in it once
    assert watched == list(dict.fromkeys(shown))  # exactly the rollouts shown, in the order shown
    teleop_ids = {tid for tid, t in store.trials.items() if t["kind"] == "teleop"}
    steps = [r for r in store.steps.records if r.trial_id in teleop_ids]
    assert steps and all(r.condition in definition.conditions for r in steps)
    assert all(r.user_action[1] == 0.0 for r in steps)  # the participant owns x only
    assert {a["questionnaire"] for a in store.answers} == {"after_block:0", "after_block:1", "after_block:2", "final"}


def test_teleop_resumes_from_its_last_logged_step(demo) -> None:  # type: ignore[no-untyped-def]
    store = MemoryStore()
    session = _session(demo, store)
    skip_to(session, "teleop")
    trial = session.start_teleop()
    user = ScriptedUser()
    for _ in range(25):
        store.steps.submit(trial.tick(scripted_command(trial, user))[0])
    position = trial.env.pos[0].copy()

    # A reload: a fresh session object from the stored position, the same trial row, the same state.
    again = ParticipantSession(session.definition, session.task, session.participant, store)
    resumed = again.start_teleop()
    assert resumed.trial_id == trial.trial_id and resumed.t == 25
    np.testing.assert_allclose(resumed.env.pos[0], position)
    record, _ = resumed.tick([0.0, 0.0])
    assert record.t == 26


def test_actions_out_of_turn_and_bad_answers_are_refused(demo) -> None:  # type: ignore[no-untyped-def]
    session = _session(demo, MemoryStore())
    with pytest.raises(SessionError, match="needs a teleop or practice step"):
        session.start_teleop()
    while session.step.phase != "prediction":
        session.finish_rollout() if session.step.phase == "familiarisation" else session.accept()
    with pytest.raises(SessionError, match="point on the plane"):
        session.submit_prediction([float("nan"), 0.0])
    while session.step.phase != "questionnaire":
        if session.step.phase == "prediction":
            session.submit_prediction([0.0, 0.0])
        elif session.step.phase in ("practice", "teleop"):
            trial = session.start_teleop()
            while not trial.done:
                trial.tick([0.0, 0.0])
            session.finish_teleop(trial)
        else:
            session.accept()
    with pytest.raises(AnswerError, match="predictable: expected a whole number from 1 to 7"):
        session.submit_answers({"predictable": 9})
    with pytest.raises(AnswerError, match="unknown questionnaire item 'hack'"):
        session.submit_answers({"hack": 1})


def test_a_prediction_answered_before_a_reload_is_kept_once(demo) -> None:  # type: ignore[no-untyped-def]
    store = MemoryStore()
    session = _session(demo, store)
    skip_to(session, "prediction")
    first = session.submit_prediction([0.1, 0.2], advance=False)  # the scene shows the outcome first
    again = ParticipantSession(session.definition, session.task, session.participant, store)
    assert again.step.phase == "prediction"  # a reload before Next: the same step
    again.submit_prediction([0.9, 0.9])
    assert len(store.predictions) == 1 and store.predictions[0]["clicked"] == [0.1, 0.2]
    assert first.error == pytest.approx(store.predictions[0]["error"])


def test_iodas_history_is_exactly_the_rollouts_the_participant_watched(demo) -> None:  # type: ignore[no-untyped-def]
    _, task = demo
    store = MemoryStore()
    session = _session(demo, store)
    with pytest.raises(ValueError, match="watched no rollout"):
        session.task.controller("ioda", session.participant.watched)  # before familiarisation: no D at all
    skip_to(session, "prediction")
    watched = session.participant.watched
    assert watched, "familiarisation left no rollout in D"
    h = task.bundle.history
    controller = task.controller("ioda", watched)
    np.testing.assert_array_equal(controller.projector.states, h.states[np.isin(h.episode, watched)])
    assert len(controller.projector.states) == sum(int((h.episode == e).sum()) for e in watched)
    # and never a state of a rollout they did not watch
    unseen = {tuple(row) for row in h.states[~np.isin(h.episode, watched)]}
    assert not unseen & {tuple(row) for row in controller.projector.states}
