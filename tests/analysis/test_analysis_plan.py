"""The study YAML's analysis plan: what it accepts, and the field path of every problem it refuses."""

from __future__ import annotations

import pytest
import yaml

from server.headless import DEMO_STUDY
from study.definition import StudyDefinitionError, load_study


def _demo() -> dict:
    return yaml.safe_load(DEMO_STUDY.read_text())


def test_the_demo_declares_its_hypotheses() -> None:
    plan = load_study(DEMO_STUDY).analysis
    assert plan is not None and plan.primary == "prediction_error" and plan.alpha == 0.05
    assert [c.name for c in plan.primary_contrasts] == [
        "prediction_error: ioda − naive",
        "prediction_error: ioda − always-project",
    ]
    assert {c.claim for c in plan.contrasts} == {"alignment", "performance"}
    assert plan.composites[0].column == "scale_ease"


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (lambda a: a.update(primary="speed"), "analysis.primary: 'speed' is not a measure of this study"),
        (lambda a: a["contrasts"][0].update(a="robot"), "analysis.contrasts[0].a: 'robot' is not a study condition"),
        (lambda a: a["contrasts"][0].update(b="ioda"), "analysis.contrasts[0].b: must differ from a"),
        (lambda a: a["contrasts"][2].update(test="anova"), "analysis.contrasts[2].test"),
        (lambda a: a["correlations"][0].update(y="fun"), "analysis.correlations[0].y: 'fun' is not a measure"),
        (
            lambda a: a["composites"][0].update(items=["easy", "nope"]),
            "not Likert items of the block questionnaire: nope",
        ),
        (lambda a: a["composites"][0].update(items=["easy"]), "analysis.composites[0].items"),
        (lambda a: a.update(contrasts=a["contrasts"][2:]), "analysis.contrasts: no contrast of the primary outcome"),
        (lambda a: a.update(alhpa=0.1), "analysis.alhpa: unknown field; did you mean 'alpha'?"),
    ],
)
def test_a_plan_that_does_not_fit_the_study_names_the_field(change, expected: str) -> None:  # type: ignore[no-untyped-def]
    data = _demo()
    change(data["analysis"])
    with pytest.raises(StudyDefinitionError) as raised:
        load_study(data)
    assert expected in str(raised.value)


def test_reverse_coded_items_are_declared_on_the_item() -> None:
    data = _demo()
    data["questionnaires"]["after_block"][1]["reverse"] = True
    easy = load_study(data).questionnaires.after_block[1]
    assert easy.id == "easy" and easy.reverse  # type: ignore[union-attr]
    assert not load_study(DEMO_STUDY).questionnaires.after_block[0].reverse  # type: ignore[union-attr]
