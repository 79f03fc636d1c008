"""A teleop trial lasts as long as the study says, never as long as a training episode; and people can do it.

The training episode's 200-step limit once froze every 30 s trial at step 200 of 600: these tests hold a trial
to its time limit and look at every step up to the last.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from policies.users import ScriptedUser, UserConfig
from study.definition import StudyDefinition, load_study
from study.design import condition_order
from study.feasibility import USER_MODELS, feasibility
from study.headless import drive_teleop, skip_to
from study.memory import MemoryStore
from study.session import Participant, ParticipantSession
from study.task import StudyTask

# Slow enough (5 mm a tick) that a held key moves x for all 600 ticks without reaching the arena's wall.
CRAWL = {"pace": {"robot_speed": 0.1}, "control_rate_hz": 20}
FAR_LAYOUT = {"start": [-1.9, -0.8], "goal": [0.2, 0.8], "subgoals": [[1.9, 1.9]]}


def _study(minimal: dict[str, Any], **changes: Any) -> StudyDefinition:
    data = minimal | changes
    data["teleop"] = {**minimal["teleop"], "time_limit_s": 30, **changes.get("teleop", {})}
    return load_study(data)


def _session(definition: StudyDefinition, store: MemoryStore, seat: int = 0) -> ParticipantSession:
    task = StudyTask.of(definition)
    return ParticipantSession(definition, task, Participant(seat + 1, condition_order(definition, seat)), store)


@pytest.mark.parametrize("condition", ["naive", "ioda"])
def test_a_trial_held_to_its_time_limit_moves_on_every_step(minimal: dict[str, Any], condition: str) -> None:
    definition = _study(minimal, **CRAWL, conditions=[condition], predictions=[], teleop={"trials": [FAR_LAYOUT]})
    store = MemoryStore()
    session = _session(definition, store)
    skip_to(session, "teleop")
    trial = session.start_teleop()
    assert trial.max_steps == 600
    positions = [trial.env.pos[0].copy()]
    while not trial.done:
        record, view = trial.tick([1.0, 0.0])  # the key held the whole time
        store.steps.submit(record)
        positions.append(np.array(view.position))
    steps = np.diff(np.array(positions), axis=0)
    assert len(steps) == 600 and trial.outcome == "timeout" and trial.t == 600
    moved = np.abs(steps[:, 0])
    assert moved.min() == pytest.approx(0.005), f"x stood still at steps {np.flatnonzero(moved < 0.004)[:5] + 1}"
    executed = np.array([r.executed_action for r in store.steps.records if r.trial_id == trial.trial_id])
    assert (executed[:, 0] == 1.0).all()
    session.finish_teleop(trial)
    row = next(r for r in store.trials.values() if r["kind"] == "teleop")
    assert row["outcome"] == "timeout" and row["steering_s"] == pytest.approx(30.0)


def test_a_trial_resumed_at_its_last_step_never_logs_one_more(minimal: dict[str, Any]) -> None:
    """The process stopped after step 600 was written and before the trial was closed: it comes back ended."""
    definition = _study(minimal, **CRAWL, teleop={"trials": [FAR_LAYOUT]})
    store = MemoryStore()
    session = _session(definition, store)
    skip_to(session, "teleop")
    trial = session.start_teleop()
    while not trial.done:
        store.steps.submit(trial.tick([1.0, 0.0])[0])
    # no close: a fresh session reads the same store, as a restarted server reads the database
    again = ParticipantSession(session.definition, session.task, session.participant, store)
    resumed = again.start_teleop()
    assert resumed.t == 600 and resumed.done and resumed.outcome == "timeout"
    with pytest.raises(RuntimeError, match="finished trial"):
        resumed.tick([1.0, 0.0])
    again.finish_teleop(resumed)
    assert max(r.t for r in store.steps.records if r.trial_id == trial.trial_id) == 600
    assert again.step.phase != "teleop" or again.step.index == 1


def test_the_steering_time_excludes_nothing_but_steering(minimal: dict[str, Any]) -> None:
    definition = _study(minimal)
    store = MemoryStore()
    session = _session(definition, store)
    skip_to(session, "teleop")
    trial = session.start_teleop()
    user = ScriptedUser(UserConfig(), session.task.spec)
    drive_teleop(trial, user, store.steps)
    session.finish_teleop(trial)
    row = store.trials[trial.trial_id]
    assert row["steering_s"] == pytest.approx(trial.t / definition.control_rate_hz)


def test_the_pace_sets_the_distance_per_tick(minimal: dict[str, Any]) -> None:
    definition = _study(minimal, pace={"robot_speed": 0.4})
    session = _session(definition, MemoryStore())
    assert session.task.spec.max_step == pytest.approx(0.02) and definition.step_length == pytest.approx(0.02)
    skip_to(session, "teleop")
    trial = session.start_teleop()
    before = trial.env.pos[0].copy()
    _, view = trial.tick([1.0, 0.0])
    assert view.position[0] - before[0] == pytest.approx(0.02)
    # one recorded step of D (1 m/s) lasts 2.5 ticks at 0.4 m/s: familiarisation shows the robot at the same pace
    assert session.task.playback_ticks == pytest.approx(2.5)


def test_a_key_user_acts_late_and_presses_only_full_keys() -> None:
    user = ScriptedUser(UserConfig(keys=True, lag_steps=UserConfig.lag_for(300, 20), dead_band=0.05))
    goal, subs, reached = np.array([[1.0, 0.0]]), np.zeros((1, 0, 2)), np.zeros((1, 0), bool)
    pos, commands = np.zeros((1, 2)), []
    for _ in range(60):
        u = user.command(pos, goal, subs, reached)
        commands.append(float(u[0, 0]))
        pos = pos + np.clip(u, -1, 1) * 0.05
    assert set(commands) <= {-1.0, 0.0, 1.0}
    assert UserConfig.lag_for(300, 20) == 6
    # it overshoots (it sees where it was 6 ticks ago) and comes back: as a person on a keyboard does
    assert max(c for c in commands) == 1.0 and min(c for c in commands) == -1.0
    with pytest.raises(ValueError, match="cannot be negative"):
        UserConfig(lag_steps=-1)


def test_people_on_the_keyboard_can_do_the_demo_study(demo_path: Any) -> None:
    """The demo's pace and layouts: a 300 ms reaction and bang-bang keys reach every checkpoint and the goal
    under IODA in >= 90% of trials; the return-first policy without imagined states stalls outside."""
    definition = load_study(demo_path)
    models = {name: USER_MODELS[name] for name in ("keys, 300 ms reaction", "position, no lag (the paper's user)")}
    table = feasibility(definition, participants=2, seed=0, models=models)
    for name, row in table.items():
        assert row["ioda"].trials == 2 * len(definition.teleop.trials)
        assert row["ioda"].rate >= 0.9, (name, row)
        assert row["naive"].rate <= 0.1, (name, row)
