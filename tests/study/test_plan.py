"""The participant plan: counts, order, blind progress labels, "each" expansion, positions."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from study.definition import (
    CONDITIONS,
    Condition,
    Layout,
    PredictionTrial,
    StudyDefinition,
    StudyDefinitionError,
    load_study,
)
from study.design import condition_order, square_size
from study.plan import PHASES, ConsentPage, InstructionPage, PlanPosition, PlanStep, Rollout, build_plan

CONDITION_WORDS = ("naive", "ioda", "always", "project")


@pytest.fixture
def demo(demo_path: Path) -> StudyDefinition:
    return load_study(demo_path)


def _expected_predictions(study: StudyDefinition) -> int:
    return sum(len(study.conditions) if t.condition == "each" else 1 for t in study.predictions)


@pytest.mark.parametrize("seat", range(6))
def test_counts(demo: StudyDefinition, seat: int) -> None:
    plan = build_plan(demo, condition_order(demo, seat))
    counts = Counter(step.phase for step in plan)
    n_cond, n_trials = len(demo.conditions), len(demo.teleop.trials)
    assert counts == {
        "consent": 1,
        "instructions": 3,
        "familiarisation": demo.familiarisation.rollouts,
        "prediction": 6 * n_cond,
        "practice": 1,
        "teleop": n_trials * n_cond,
        "questionnaire": n_cond,
        "final_questionnaire": 1,
        "done": 1,
    }
    assert plan[0].phase == "consent"
    assert plan[-1].phase == "done"
    # the practice try comes right after the teleop instructions, before the first block's first trial
    practice = next(i for i, step in enumerate(plan) if step.phase == "practice")
    assert plan[practice - 1].payload.for_phase == "teleop"  # type: ignore[union-attr]
    assert plan[practice + 1].phase == "teleop" and plan[practice + 1].index == 0
    assert plan[practice].condition is None and plan[practice].label is None


@pytest.mark.parametrize("seat", range(6))
def test_phase_indices_are_contiguous_and_unique(demo: StudyDefinition, seat: int) -> None:
    plan = build_plan(demo, condition_order(demo, seat))
    positions = [step.position for step in plan]
    assert len(set(positions)) == len(positions)
    for phase in PHASES:
        assert [s.index for s in plan if s.phase == phase] == list(range(sum(s.phase == phase for s in plan)))


def test_phase_order(demo: StudyDefinition) -> None:
    plan = build_plan(demo, condition_order(demo, 0))
    first = {phase: next(i for i, s in enumerate(plan) if s.phase == phase) for phase in PHASES}
    assert first["consent"] < first["familiarisation"] < first["prediction"] < first["practice"] < first["teleop"]
    assert first["teleop"] < first["questionnaire"] < first["final_questionnaire"] < first["done"]
    # each phase's instructions come right before it
    for phase in ("familiarisation", "prediction", "teleop"):
        before = plan[first["practice" if phase == "teleop" else phase] - 1]  # the practice try opens teleop
        assert isinstance(before.payload, InstructionPage)
        assert before.payload.for_phase == phase
        assert before.payload.text == getattr(demo.instructions, phase)
    assert isinstance(plan[0].payload, ConsentPage)
    assert plan[-1].payload == demo.completion


def test_progress_labels(demo: StudyDefinition) -> None:
    order = condition_order(demo, 3)
    plan = build_plan(demo, order)
    by_phase = {phase: [s.progress for s in plan if s.phase == phase] for phase in PHASES}
    assert by_phase["familiarisation"][1] == f"Rollout 2 of {demo.familiarisation.rollouts}"
    assert by_phase["prediction"][2] == "Prediction 3 of 18"
    assert by_phase["teleop"][:4] == [
        "Robot A — trial 1 of 3",
        "Robot A — trial 2 of 3",
        "Robot A — trial 3 of 3",
        "Robot B — trial 1 of 3",
    ]
    assert by_phase["questionnaire"] == [
        "Robot A — questionnaire",
        "Robot B — questionnaire",
        "Robot C — questionnaire",
    ]


@pytest.mark.parametrize("seat", range(6))
def test_labels_never_name_a_condition(demo: StudyDefinition, seat: int) -> None:
    for step in build_plan(demo, condition_order(demo, seat)):
        shown = f"{step.progress} {step.label or ''}".lower()
        assert not any(word in shown for word in CONDITION_WORDS), step


@pytest.mark.parametrize("seat", range(6))
def test_teleop_blocks_follow_the_order(demo: StudyDefinition, seat: int) -> None:
    order = condition_order(demo, seat)
    plan = build_plan(demo, order)
    blocks = [s for s in plan if s.phase in ("teleop", "questionnaire")]
    per_block = len(demo.teleop.trials) + 1
    for block, condition in enumerate(order):
        steps = blocks[block * per_block : (block + 1) * per_block]
        assert all(s.condition == condition and s.block == block for s in steps)
        assert {s.label for s in steps} == {f"Robot {'ABC'[block]}"}
        assert [s.payload for s in steps[:-1]] == list(demo.teleop.trials)
        assert [s.source for s in steps[:-1]] == list(range(len(demo.teleop.trials)))
        assert steps[-1].phase == "questionnaire"
        assert steps[-1].payload == demo.questionnaires.after_block


@pytest.mark.parametrize("seat", range(6))
def test_each_expands_in_participant_order(demo: StudyDefinition, seat: int) -> None:
    order = condition_order(demo, seat)
    predictions = [s for s in build_plan(demo, order) if s.phase == "prediction"]
    assert len(predictions) == _expected_predictions(demo)
    for src, trial in enumerate(demo.predictions):
        copies = [s for s in predictions if s.source == src]
        assert [s.condition for s in copies] == order
        assert all(s.payload is trial and s.block is None for s in copies)
        assert [s.label for s in copies] == ["Robot A", "Robot B", "Robot C"]


def test_fixed_condition_prediction_is_not_expanded(minimal: dict[str, Any]) -> None:
    study = load_study(minimal)  # trial 0 is "each", trial 1 is "ioda" only
    order: list[Condition] = ["ioda", "naive"]
    predictions = [s for s in build_plan(study, order) if s.phase == "prediction"]
    assert [(s.source, s.condition, s.label) for s in predictions] == [
        (0, "ioda", "Robot A"),
        (0, "naive", "Robot B"),
        (1, "ioda", "Robot A"),
    ]
    assert all(isinstance(s.payload, PredictionTrial) for s in predictions)


def test_optional_phases_are_left_out(minimal: dict[str, Any], edit: Any) -> None:
    data = edit(edit(edit(minimal, "predictions", []), "questionnaires.after_block", []), "questionnaires.final", [])
    plan = build_plan(load_study(data), ["naive", "ioda"])
    phases = Counter(s.phase for s in plan)
    assert "prediction" not in phases
    assert "questionnaire" not in phases
    assert "final_questionnaire" not in phases
    assert [s.payload.for_phase for s in plan if isinstance(s.payload, InstructionPage)] == [
        "familiarisation",
        "teleop",
    ]
    assert phases["teleop"] == 6


def test_familiarisation_rollouts(demo: StudyDefinition) -> None:
    steps = [s for s in build_plan(demo, list(CONDITIONS)) if s.phase == "familiarisation"]
    rollouts = [s.payload for s in steps if isinstance(s.payload, Rollout)]
    assert len(rollouts) == len(steps)
    assert [r.number for r in rollouts] == list(range(demo.familiarisation.rollouts))
    assert len({r.seed for r in rollouts}) == demo.familiarisation.rollouts
    assert all(r.show_trails == demo.familiarisation.show_trails for r in rollouts)
    again = [s.payload for s in build_plan(demo, list(CONDITIONS)) if s.phase == "familiarisation"]
    assert again == rollouts  # every participant watches the same rollouts


@pytest.mark.parametrize("order", [["naive", "ioda"], ["naive", "ioda", "always-project", "ioda"], ["ioda", "ioda"]])
def test_bad_order_rejected(demo: StudyDefinition, order: list[str]) -> None:
    with pytest.raises(StudyDefinitionError, match="condition_order"):
        build_plan(demo, order)  # type: ignore[arg-type]


@pytest.mark.parametrize("seat", range(square_size(3)))
def test_walk_the_plan(demo: StudyDefinition, seat: int) -> None:
    """A bot walks the whole plan by position, as the state machine will, and resumes anywhere."""
    plan = build_plan(demo, condition_order(demo, seat))
    position: PlanPosition | None = PlanPosition.first(plan)
    walked: list[PlanStep] = []
    while position is not None:
        step = position.step(plan)
        walked.append(step)
        # a reload rebuilds the plan from the definition and the stored order: the position still fits
        rebuilt = build_plan(demo, condition_order(demo, seat))
        assert PlanPosition(position.phase, position.index).step(rebuilt) == step
        position = position.next(plan)
    assert walked == plan
    assert PlanPosition("consent", 0).fraction(plan) == 0.0
    assert PlanPosition("done", 0).fraction(plan) == 1.0


@pytest.mark.parametrize(("phase", "index"), [("teleop", 99), ("prediction", -1), ("questionnaire", 3)])
def test_missing_position(demo: StudyDefinition, phase: Any, index: int) -> None:
    plan = build_plan(demo, condition_order(demo, 0))
    with pytest.raises(KeyError, match=re.escape(f"{phase}[{index}]")):
        PlanPosition(phase, index).locate(plan)


def test_steps_are_frozen_and_hashable(demo: StudyDefinition) -> None:
    plan = build_plan(demo, condition_order(demo, 0))
    assert len(set(plan)) == len(plan)
    with pytest.raises(AttributeError):
        plan[0].index = 5  # type: ignore[misc]
    assert isinstance(next(s for s in plan if s.phase == "teleop").payload, Layout)
