"""The declared sequence of steps a participant walks, from consent to the completion screen.

The plan is pure data built from a study definition and the participant's condition order, so the
browser flow and the headless runner walk the same list, and a participant's place in it is just a
:class:`PlanPosition` ``(phase, index)`` that the database stores and a reload resumes from.

Order: consent; then for each phase that has steps, its instructions followed by its steps
(familiarisation rollouts, prediction trials, then the practice try if the study has one and the
teleop blocks, each block followed by its questionnaire); then the final questionnaire and ``done``.
Labels shown to the participant use blind labels only (see :mod:`study.design`), never condition names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from study.definition import (
    Completion,
    Condition,
    Item,
    Layout,
    PredictionTrial,
    StudyDefinition,
    StudyDefinitionError,
)
from study.design import labels_for_order

Phase = Literal[
    "consent",
    "instructions",
    "familiarisation",
    "prediction",
    "practice",
    "teleop",
    "questionnaire",
    "final_questionnaire",
    "done",
]
PHASES: tuple[Phase, ...] = get_args(Phase)
InstructedPhase = Literal["familiarisation", "prediction", "teleop"]


@dataclass(frozen=True)
class ConsentPage:
    """The consent text (markdown)."""

    text: str


@dataclass(frozen=True)
class InstructionPage:
    """Instructions (markdown) shown before ``for_phase`` begins."""

    for_phase: InstructedPhase
    text: str


@dataclass(frozen=True)
class Rollout:
    """One familiarisation rollout to watch.

    ``seed`` is derived from the study's seed and the rollout number, so every participant sees the
    same rollouts and a resumed participant can redraw rollout ``number`` without replaying the others.
    """

    number: int
    seed: int
    playback_speed: float
    show_trails: bool


Payload = ConsentPage | InstructionPage | Rollout | PredictionTrial | Layout | tuple[Item, ...] | Completion | None
"""A practice step's payload is a :class:`~study.definition.PracticeTrial` (a Layout)."""


@dataclass(frozen=True)
class PlanStep:
    """One step of the plan.

    Attributes:
        phase: what kind of step this is.
        index: position within the phase, counted across blocks; ``(phase, index)`` is unique in a plan.
        condition: the condition in force (prediction, teleop, questionnaire), else ``None``. Never shown.
        block: position of ``condition`` in the participant's order for teleop and its questionnaire, else ``None``.
        label: the blind label of ``condition`` ("Robot B"), or ``None``.
        progress: what the participant is told about where they are ("Robot B — trial 1 of 4").
        source: index of the payload in the definition's list (prediction trial, teleop layout), else ``None``.
        payload: what the step shows: page text, rollout, prediction trial, layout, questionnaire items
            or the completion.
    """

    phase: Phase
    index: int
    condition: Condition | None
    block: int | None
    label: str | None
    progress: str
    source: int | None = None
    payload: Payload = field(default=None, hash=False)

    @property
    def position(self) -> PlanPosition:
        """Where this step is, as stored for resuming."""
        return PlanPosition(self.phase, self.index)


@dataclass(frozen=True)
class PlanPosition:
    """A participant's place in a plan: ``(phase, index)``, the form stored in the database."""

    phase: Phase
    index: int

    @classmethod
    def first(cls, plan: Sequence[PlanStep]) -> PlanPosition:
        """The position of the plan's first step."""
        return plan[0].position

    def locate(self, plan: Sequence[PlanStep]) -> int:
        """The step's offset in ``plan``.

        Raises:
            KeyError: no step of ``plan`` is at this position (e.g. the study changed under a participant).
        """
        for offset, step in enumerate(plan):
            if step.phase == self.phase and step.index == self.index:
                return offset
        raise KeyError(f"no step {self.phase}[{self.index}] in this plan")

    def step(self, plan: Sequence[PlanStep]) -> PlanStep:
        """The step at this position."""
        return plan[self.locate(plan)]

    def next(self, plan: Sequence[PlanStep]) -> PlanPosition | None:
        """The position after this one, or ``None`` at the last step (``done``)."""
        offset = self.locate(plan) + 1
        return plan[offset].position if offset < len(plan) else None

    def fraction(self, plan: Sequence[PlanStep]) -> float:
        """Share of the plan completed before this step, for a progress bar."""
        return self.locate(plan) / max(len(plan) - 1, 1)


def rollout_seed(study_seed: int, number: int) -> int:
    """A reproducible, well-mixed seed for familiarisation rollout ``number`` (0-based)."""
    return int(np.random.SeedSequence([study_seed, number]).generate_state(1)[0])


def build_plan(definition: StudyDefinition, condition_order: Sequence[Condition]) -> list[PlanStep]:
    """The participant's whole sequence of steps.

    Args:
        definition: the study.
        condition_order: the participant's presentation order of the study's conditions
            (see :func:`study.design.condition_order`).

    Raises:
        StudyDefinitionError: ``condition_order`` is not a permutation of the study's conditions.
    """
    if sorted(condition_order) != sorted(definition.conditions):
        want = ", ".join(definition.conditions)
        raise StudyDefinitionError([("condition_order", f"must be a permutation of ({want}), got {condition_order}")])
    labels = labels_for_order(condition_order)
    steps: list[PlanStep] = [
        PlanStep("consent", 0, None, None, None, "Consent", payload=ConsentPage(definition.consent))
    ]
    n_instructions = 0

    def instructions(phase: InstructedPhase) -> None:
        nonlocal n_instructions
        text: str = getattr(definition.instructions, phase)
        steps.append(
            PlanStep(
                "instructions", n_instructions, None, None, None, "Instructions", payload=InstructionPage(phase, text)
            )
        )
        n_instructions += 1

    fam = definition.familiarisation
    instructions("familiarisation")
    for i in range(fam.rollouts):
        rollout = Rollout(i, rollout_seed(fam.seed, i), fam.playback_speed, fam.show_trails)
        steps.append(
            PlanStep(
                "familiarisation", i, None, None, None, f"Rollout {i + 1} of {fam.rollouts}", payload=rollout
            )
        )

    # "each" repeats a trial in place, once per condition in the participant's order: the declared
    # trial order is kept, and the Latin square varies which condition comes first at each state.
    predictions = [
        (src, trial, cond)
        for src, trial in enumerate(definition.predictions)
        for cond in (condition_order if trial.condition == "each" else [trial.condition])
    ]
    if predictions:
        instructions("prediction")
    for i, (src, trial, cond) in enumerate(predictions):
        progress = f"Prediction {i + 1} of {len(predictions)}"
        steps.append(PlanStep("prediction", i, cond, None, labels[cond], progress, src, trial))

    instructions("teleop")
    practice = definition.teleop.practice
    if practice is not None:  # before the first block: no condition, never analysed
        steps.append(PlanStep("practice", 0, None, None, None, "Practice try", None, practice))
    after_block = definition.questionnaires.after_block
    n_trials = len(definition.teleop.trials)
    for block, cond in enumerate(condition_order):
        label = labels[cond]
        for j, layout in enumerate(definition.teleop.trials):
            progress = f"{label} — trial {j + 1} of {n_trials}"
            steps.append(PlanStep("teleop", block * n_trials + j, cond, block, label, progress, j, layout))
        if after_block:
            steps.append(
                PlanStep("questionnaire", block, cond, block, label, f"{label} — questionnaire", None, after_block)
            )

    if definition.questionnaires.final:
        final = definition.questionnaires.final
        steps.append(PlanStep("final_questionnaire", 0, None, None, None, "Final questionnaire", None, final))
    steps.append(PlanStep("done", 0, None, None, None, "Done", None, definition.completion))
    return steps
