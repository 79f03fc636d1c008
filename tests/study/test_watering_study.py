"""The watering study: its YAML, bad input named by field, and its trials run through the same session logic."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from study.definition import StudyDefinitionError, load_study
from study.design import condition_order
from study.headless import ScriptedParticipantConfig, run_participant, skip_to
from study.memory import MemoryStore
from study.session import Participant, ParticipantSession
from study.task import StudyTask
from study.teleop import TeleopTrial, tick_all

WATERING = Path(__file__).resolve().parents[2] / "frontend_assets" / "studies" / "watering.yaml"


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    loaded: dict[str, Any] = yaml.safe_load(WATERING.read_text())
    return loaded


def test_the_watering_study_loads_and_round_trips() -> None:
    study = load_study(WATERING)
    assert study.task == "plant-watering" and study.user_axes == ("tilt",) and study.policy_variant == "spill-stop"
    again = load_study(study.to_yaml())
    assert again == study and again.sha256 == study.sha256


@pytest.mark.parametrize(
    ("change", "path"),
    [
        ({"task": "cooking"}, "task"),
        ({"user_axes": ["x"]}, "user_axes[0]"),
        ({"user_axes": ["x", "y", "tilt"]}, "user_axes[0]"),
        ({"policy_variant": "exit-penalty"}, "policy_variant"),
        ({"pace": {"robot_speed": 1.0}}, "pace.robot_speed"),
    ],
)
def test_what_does_not_fit_the_task_is_named(data: dict[str, Any], change: dict[str, Any], path: str) -> None:
    with pytest.raises(StudyDefinitionError) as info:
        load_study(data | change)
    assert path in [p for p, _ in info.value.problems], info.value.problems


@pytest.mark.parametrize(
    ("where", "value", "path"),
    [
        ("teleop.trials[0].start", [0.9, -0.3], "teleop.trials[0].start[0]"),
        ("teleop.trials[0].start", [0.5, -0.3, 2.0], "teleop.trials[0].start[2]"),
        ("teleop.trials[0].goal", [0.5], "teleop.trials[0].goal"),
        ("teleop.trials[1].subgoals", [[0.9, 0.0]], "teleop.trials[1].subgoals[0][0]"),
        ("teleop.trials[1].subgoals", [[0.4, 0.0, -1.0]], "teleop.trials[1].subgoals[0][2]"),
        ("teleop.practice.start", [0.55, -0.25, 0.5], "teleop.practice.start[2]"),
        ("predictions[0].user_command", {"x": 1.0}, "predictions[0].user_command.x"),
    ],
)
def test_a_layout_that_does_not_fit_the_task_is_named(
    data: dict[str, Any], edit: Any, where: str, value: Any, path: str
) -> None:
    with pytest.raises(StudyDefinitionError) as info:
        load_study(edit(data, where, value))
    assert path in [p for p, _ in info.value.problems], info.value.problems


@pytest.fixture(scope="module")
def definition():  # type: ignore[no-untyped-def]
    return load_study(WATERING)


@pytest.fixture(scope="module")
def task(definition):  # type: ignore[no-untyped-def]
    return StudyTask.of(definition)


def test_a_scripted_participant_walks_the_whole_watering_study(definition, task) -> None:  # type: ignore[no-untyped-def]
    store = MemoryStore()
    session = ParticipantSession(definition, task, Participant(1, condition_order(definition, 0)), store)
    run_participant(session, ScriptedParticipantConfig(seed=3))
    assert session.finished
    teleop = [r for r in store.trials.values() if r["kind"] == "teleop"]
    assert len(teleop) == len(definition.conditions) * len(definition.teleop.trials)
    first_id = next(i for i, t in store.trials.items() if t is teleop[0])
    first = next(r for r in store.steps.records if r.trial_id == first_id)
    assert len(first.state) == 5 and len(first.user_action) == 3 and first.user_action[:2] == [0.0, 0.0]
    assert len(store.predictions) == len(definition.conditions) * len(definition.predictions)
    assert all(len(p["state_shown"]) == 5 for p in store.predictions)


def test_a_watering_trial_resumes_with_the_water_it_had(definition, task) -> None:  # type: ignore[no-untyped-def]
    store = MemoryStore()
    session = ParticipantSession(definition, task, Participant(1, condition_order(definition, 0)), store)
    skip_to(session, "teleop")
    trial = session.start_teleop()
    for t in range(60):
        store.steps.submit(trial.tick([0.0, 0.0, 1.0 if t % 20 < 10 else -1.0])[0])
    again = ParticipantSession(session.definition, session.task, session.participant, store).start_teleop()
    assert again.t == 60
    # Poured again from the logged states, which are float32 (the observation's): equal to a microlitre.
    np.testing.assert_allclose(again.env.delivered, trial.env.delivered, atol=1e-6)
    assert again.env.spilled[0] == pytest.approx(trial.env.spilled[0], abs=1e-6)
    np.testing.assert_allclose(again.env.pos, trial.env.pos)
    assert again.env.theta[0] == pytest.approx(trial.env.theta[0])


def _trials(task, definition) -> list[TeleopTrial]:  # type: ignore[no-untyped-def]
    out = []
    for i, layout in enumerate(definition.teleop.trials * 2):
        controller = task.controller(("naive", "ioda", "always-project")[i % 3], [0, 1, 2, 3 + i])
        out.append(
            TeleopTrial(
                trial_id=i,
                condition="ioda",
                controller=controller,
                partition=task.partition,
                variant=task.variant,
                start=layout.start,
                goal=layout.goal,
                subgoals=layout.subgoals,
                control_hz=20,
                time_limit_s=3,
                spec=task.spec,
            )
        )
    return out


def test_a_round_of_watering_trials_equals_one_tick_each(task, definition) -> None:  # type: ignore[no-untyped-def]
    together, alone = _trials(task, definition), _trials(task, definition)
    rng = np.random.default_rng(0)
    while any(not t.done for t in together):
        live = [i for i, t in enumerate(together) if not t.done]
        commands = [(0.0, 0.0, float(rng.uniform(-1, 1))) for _ in live]
        batched = tick_all([together[i] for i in live], commands)
        for i, command, (record, view) in zip(live, commands, batched, strict=True):
            ref, ref_view = alone[i].tick(command)
            a, b = dataclasses.asdict(record), dataclasses.asdict(ref)
            for key in a.keys() - {"at"}:
                if isinstance(a[key], list):
                    np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-9, err_msg=key)
                else:
                    assert a[key] == pytest.approx(b[key], abs=1e-9), key
            assert view.subgoals_reached == ref_view.subgoals_reached
    for t, ref in zip(together, alone, strict=True):
        np.testing.assert_allclose(t.env.delivered, ref.env.delivered, atol=1e-12)
