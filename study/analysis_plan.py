"""A study's analysis plan, declared in its YAML before the data exist: the hypotheses the report tests first.

The ``analysis:`` block of a study names the primary outcome, the planned contrasts (paired, ``a − b``
on the participant × condition means of one measure), the planned correlations and the composite
scales of the block questionnaire. Everything the report computes beyond it is labelled exploratory.

Example (YAML)::

    analysis:
      primary: prediction_error
      alpha: 0.05
      contrasts:
        - {measure: prediction_error, a: ioda, b: naive, expect: lower, claim: alignment}
        - {measure: success_rate, a: ioda, b: naive, expect: higher, claim: performance, test: wilcoxon}
      correlations:
        - {x: prediction_error, y: success_rate}
      composites:
        - {id: ease, items: [predictable, easy], label: perceived ease}

Measures are named as in ``measures.csv``: the task measures of :data:`TASK_MEASURES` and the study's task's own
(``water_per_pot_l``, ``pots_watered_rate``, ``spilled_l`` for plant watering), ``likert_<item>``
for a block Likert item, ``<tlx>_raw`` and ``<tlx>_<subscale>`` for a NASA-TLX item, and
``scale_<composite>`` for a composite.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints

if TYPE_CHECKING:
    from study.definition import StudyDefinition

__all__ = [
    "TASK_MEASURES",
    "AnalysisPlan",
    "Composite",
    "Contrast",
    "PlannedCorrelation",
    "plan_problems",
    "study_measures",
]

TASK_MEASURES = ("success_rate", "completion_time_s", "trial_time_s", "path_length", "ood_fraction", "prediction_error")
"""The task and alignment measures of every study (``analysis.measures.MEASURES`` defines them)."""
Claim = Literal["performance", "alignment", "correlation"]
"""The paper's three claims: IODA improves performance; it improves alignment; alignment goes with performance."""
Test = Literal["paired_t", "wilcoxon"]
Name = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=80)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Contrast(_Model):
    """A planned paired contrast ``a − b`` of one measure, two-sided."""

    measure: Name
    a: Name
    """The condition of interest (a study condition)."""
    b: Name
    """The condition it is compared with."""
    expect: Literal["lower", "higher"] | None = None
    """The hypothesis: ``a``'s values lower (or higher) than ``b``'s; the test stays two-sided."""
    claim: Claim | None = None
    test: Test | None = None
    """The confirmatory test; default the plan's ``test``."""

    @property
    def name(self) -> str:
        return f"{self.measure}: {self.a} − {self.b}"


class PlannedCorrelation(_Model):
    """A planned repeated-measures correlation (Bakdash & Marusich 2017) between two measures, with the
    conditions' means removed as well, so that the condition effects themselves do not make it."""

    x: Name
    y: Name
    claim: Claim = "correlation"

    @property
    def name(self) -> str:
        return f"{self.x} ~ {self.y} (repeated-measures r, adjusted for condition)"


def _two_or_more(items: tuple[str, ...]) -> tuple[str, ...]:
    if len(items) < 2 or len(set(items)) != len(items):
        raise ValueError("needs two or more different item ids")
    return items


class Composite(_Model):
    """A scale score: the mean of block Likert items, reverse-coded ones scored ``points + 1 − answer``."""

    id: Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,39}$")]
    items: Annotated[tuple[str, ...], AfterValidator(_two_or_more)]
    label: Name | None = None

    @property
    def column(self) -> str:
        return f"scale_{self.id}"


class AnalysisPlan(_Model):
    """The hypotheses: a primary outcome, planned contrasts and correlations, composite scales."""

    primary: Name
    """The primary outcome: its contrasts are the first family, Holm-corrected at ``alpha``."""
    alpha: float = Field(0.05, gt=0.0, lt=0.5)
    test: Test = "paired_t"
    """The default confirmatory test of a contrast: a paired t-test on the means (d_z), or Wilcoxon signed-rank."""
    contrasts: tuple[Contrast, ...] = Field(min_length=1)
    correlations: tuple[PlannedCorrelation, ...] = ()
    composites: tuple[Composite, ...] = ()

    @property
    def primary_contrasts(self) -> tuple[Contrast, ...]:
        return tuple(c for c in self.contrasts if c.measure == self.primary)

    @property
    def secondary_contrasts(self) -> tuple[Contrast, ...]:
        return tuple(c for c in self.contrasts if c.measure != self.primary)


def study_measures(definition: StudyDefinition) -> list[str]:
    """Every measure of ``measures.csv`` that varies by condition, for this study's task, questionnaires and plan."""
    from study.definition import task_named  # the task's module, as the definition asks it

    names = [*TASK_MEASURES, *task_named(definition.task).measures]
    for item in definition.questionnaires.after_block:
        if item.kind == "likert":
            names.append(f"likert_{item.id}")
        elif item.kind == "nasa_tlx":
            names += [f"{item.id}_raw", *(f"{item.id}_{s.subscale}" for s in item.subscales())]
    if definition.analysis is not None:
        names += [c.column for c in definition.analysis.composites]
    return names


def _problems(definition: StudyDefinition, plan: AnalysisPlan) -> Iterator[tuple[tuple[str | int, ...], str]]:
    known = study_measures(definition)
    hint = f"one of {', '.join(known)}"
    if plan.primary not in known:
        yield ("primary",), f"{plan.primary!r} is not a measure of this study; {hint}"
    if not plan.primary_contrasts:
        yield ("contrasts",), f"no contrast of the primary outcome {plan.primary!r}"
    for i, c in enumerate(plan.contrasts):
        if c.measure not in known:
            yield ("contrasts", i, "measure"), f"{c.measure!r} is not a measure of this study; {hint}"
        for side in ("a", "b"):
            if getattr(c, side) not in definition.conditions:
                yield ("contrasts", i, side), f"{getattr(c, side)!r} is not a study condition"
        if c.a == c.b:
            yield ("contrasts", i, "b"), "must differ from a"
    for i, r in enumerate(plan.correlations):
        for side in ("x", "y"):
            if getattr(r, side) not in known:
                yield ("correlations", i, side), f"{getattr(r, side)!r} is not a measure of this study; {hint}"
    likert = {item.id: item for item in definition.questionnaires.after_block if item.kind == "likert"}
    for i, comp in enumerate(plan.composites):
        missing = [item for item in comp.items if item not in likert]
        if missing:
            yield ("composites", i, "items"), f"not Likert items of the block questionnaire: {', '.join(missing)}"
        elif len({likert[item].points for item in comp.items}) > 1:
            yield ("composites", i, "items"), "the items have different numbers of scale points"


def plan_problems(definition: StudyDefinition) -> list[tuple[tuple[str | int, ...], str]]:
    """The plan's cross-checks against the study, as ``(path inside the plan, message)`` pairs."""
    return [] if definition.analysis is None else list(_problems(definition, definition.analysis))
