"""Study YAML validation: good files load and round-trip; every kind of bad input names its field."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pydantic
import pytest
import yaml

from study.definition import (
    ARENA,
    WORKSPACE,
    NasaTlxItem,
    StudyDefinition,
    StudyDefinitionError,
    expand_items,
    load_study,
)

BAD_FIELDS: list[tuple[str, Any, str]] = [
    # (field to set, bad value, path the error must name)
    ("slug", "Not A Slug", "slug"),
    ("slug", "ab", "slug"),
    ("slug", "x" * 65, "slug"),
    ("slug", "-lead", "slug"),
    ("title", "", "title"),
    ("title", 12, "title"),
    ("conditions", [], "conditions"),
    ("conditions", ["ioda", "ioda"], "conditions"),
    ("conditions", ["ioda", "robot"], "conditions[1]"),
    ("conditions", "ioda", "conditions"),
    ("policy_variant", "soft-penalty", "policy_variant"),
    ("user_axes", [], "user_axes"),
    ("user_axes", ["x", "y"], "user_axes"),
    ("user_axes", ["z"], "user_axes[0]"),
    ("familiarisation", {"rollouts": 0}, "familiarisation.rollouts"),
    ("familiarisation", {"rollouts": "many"}, "familiarisation.rollouts"),
    ("familiarisation", {"seed": -1}, "familiarisation.seed"),
    ("familiarisation", {"playback_speed": 0}, "familiarisation.playback_speed"),
    ("familiarisation", {"show_trails": "sometimes"}, "familiarisation.show_trails"),
    ("familiarisation", {"rollout": 5}, "familiarisation.rollout"),
    ("predictions[0].start", [math.nan, 0.0], "predictions[0].start[0]"),
    ("predictions[0].start", [0.0, math.inf], "predictions[0].start[1]"),
    ("predictions[0].start", [ARENA + 0.1, 0.0], "predictions[0].start[0]"),
    ("predictions[0].start", [0.0], "predictions[0].start"),
    ("predictions[0].start", "middle", "predictions[0].start"),
    ("predictions[0].goal", [WORKSPACE + 0.2, 0.0], "predictions[0].goal"),
    ("predictions[0].subgoals", [[0.0, -3.0]], "predictions[0].subgoals[0][1]"),
    ("predictions[0].user_command", {"x": 1.5}, "predictions[0].user_command.x"),
    ("predictions[0].user_command", {"x": "left"}, "predictions[0].user_command.x"),
    ("predictions[0].user_command", {"z": 0.5}, "predictions[0].user_command.z"),
    ("predictions[1].user_command", {"y": 0.5}, "predictions[1].user_command"),
    ("predictions[1].user_command", {}, "predictions[1].user_command"),
    ("predictions[0].steps_ahead", 0, "predictions[0].steps_ahead"),
    ("predictions[0].steps_ahead", 2.5, "predictions[0].steps_ahead"),
    ("predictions[1].condition", "always-project", "predictions[1].condition"),
    ("predictions[1].condition", "robot-a", "predictions[1].condition"),
    ("predictions[0].show_outcome", "perhaps", "predictions[0].show_outcome"),
    ("predictions[0].k", 3, "predictions[0].k"),
    ("teleop.trials", [], "teleop.trials"),
    ("teleop.trials[2].goal", [0.0, 1.5], "teleop.trials[2].goal"),
    ("teleop.trials[2].start", [0.0, -2.5], "teleop.trials[2].start[1]"),
    ("teleop.trials[0].subgoals", [[-1.35]], "teleop.trials[0].subgoals[0]"),
    ("teleop.trials[0].subgoals", [-1.35, 0.2], "teleop.trials[0].subgoals[0]"),
    ("teleop.trials[1].sub_goals", [], "teleop.trials[1].sub_goals"),
    ("teleop.time_limit_s", 0, "teleop.time_limit_s"),
    ("teleop.time_limit_s", -5, "teleop.time_limit_s"),
    ("teleop.countdown_s", -1, "teleop.countdown_s"),
    ("teleop.time_limit", 20, "teleop.time_limit"),
    ("teleop", "<delete>", "teleop"),
    ("control_rate_hz", 0, "control_rate_hz"),
    ("control_rate_hz", 61, "control_rate_hz"),
    ("control_rate_hz", 20.5, "control_rate_hz"),
    ("questionnaires.after_block[0].points", 6, "questionnaires.after_block[0].points"),
    ("questionnaires.after_block[0].id", "Bad Id", "questionnaires.after_block[0].id"),
    ("questionnaires.after_block[0].prompt", "  ", "questionnaires.after_block[0].prompt"),
    ("questionnaires.after_block[0].kind", "slider", "questionnaires.after_block[0].kind"),
    ("questionnaires.after_block[0].kind", "<delete>", "questionnaires.after_block[0].kind"),
    ("questionnaires.after_block[1].id", "predictable", "questionnaires.after_block[1].id"),
    ("questionnaires.after_block[1].scale", 21, "questionnaires.after_block[1].scale"),
    ("questionnaires.final[0].max_length", 0, "questionnaires.final[0].max_length"),
    ("questionnaires.between", [], "questionnaires.between"),
    ("consent", "", "consent"),
    ("consent", "<delete>", "consent"),
    ("instructions.teleop", "<delete>", "instructions.teleop"),
    ("instructions.outro", "Bye", "instructions.outro"),
    ("completion", {}, "completion"),
    ("completion", {"code": "ABC", "redirect_url": "https://app.prolific.com/"}, "completion"),
    ("completion", {"redirect_url": "ftp://example.org/x"}, "completion.redirect_url"),
    ("completion", {"redirect_url": "prolific"}, "completion.redirect_url"),
    ("completion", {"code": "has space"}, "completion.code"),
    ("conditons", ["ioda"], "conditons"),
    # the pace: a speed outside 0.1-2 m/s, or one that makes a tick longer than 0.1 m (or shorter than 5 mm)
    ("pace", {"robot_speed": 0}, "pace.robot_speed"),
    ("pace", {"robot_speed": 5.0}, "pace.robot_speed"),
    ("pace", {"robot_speed": math.nan}, "pace.robot_speed"),
    ("pace", {"robot_speed": "slow"}, "pace.robot_speed"),
    ("pace", {"speed": 0.4}, "pace.speed"),
    ("control_rate_hz", 5, "pace.robot_speed"),  # 1 m/s at 5 Hz: 0.2 m a tick
    ("vocabulary", {"subgoal": ""}, "vocabulary.subgoal"),
    ("vocabulary", {"target": "flag"}, "vocabulary.target"),
    # the practice try lies inside the workspace, so it shows only familiar behaviour
    ("teleop.practice", {"start": [1.5, -0.8], "goal": [0.0, 0.7]}, "teleop.practice.start"),
    ("teleop.practice", {"start": [0, -0.8], "goal": [0, 0.7], "subgoals": [[1.4, 0]]}, "teleop.practice.subgoals[0]"),
    ("teleop.practice", {"start": [0.0, -0.8], "goal": [0.0, 0.7], "time_limit_s": 0}, "teleop.practice.time_limit_s"),
]


def _error(data: Any) -> StudyDefinitionError:
    with pytest.raises(StudyDefinitionError) as info:
        load_study(data)
    return info.value


def test_minimal_loads(minimal: dict[str, Any]) -> None:
    study = load_study(minimal)
    assert study.user_axes == ("x",)
    assert study.control_rate_hz == 20
    assert study.teleop.time_limit_s == 30.0
    assert study.predictions[0].condition == "each"
    assert study.predictions[0].steps_ahead == 10


@pytest.mark.parametrize(("path", "value", "expected"), BAD_FIELDS)
def test_bad_field_is_named(minimal: dict[str, Any], edit: Any, path: str, value: Any, expected: str) -> None:
    err = _error(edit(minimal, path, value))
    assert expected in [p for p, _ in err.problems], err.problems
    assert expected in str(err)


@pytest.mark.parametrize(
    ("path", "value", "hint"),
    [("teleop.time_limit", 20, "time_limit_s"), ("conditons", ["ioda"], "conditions"), ("predictions[0].k", 3, "")],
)
def test_unknown_field_suggests(minimal: dict[str, Any], edit: Any, path: str, value: Any, hint: str) -> None:
    (msg,) = [m for p, m in _error(edit(minimal, path, value)).problems if p == path]
    assert "unknown field" in msg
    assert hint in msg
    if not hint:  # nothing close: list what is allowed
        assert "steps_ahead" in msg


def test_all_problems_reported_at_once(minimal: dict[str, Any], edit: Any) -> None:
    data = edit(edit(minimal, "slug", "NO"), "teleop.trials[1].goal", [3.0, 0.0])
    paths = [p for p, _ in _error(data).problems]
    assert "slug" in paths
    assert "teleop.trials[1].goal[0]" in paths


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("slug: [unclosed\n", "line 2"),
        ("slug: a\n  title: b\n: :\n", "line"),
        ("slug: a\nslug: b\n", "line 2"),
        ("- just\n- a list\n", "<study>"),
        ("", "<study>"),
        ("42", "<study>"),
        ("slug: !!python/object:os.system echo\n", "line 1"),
    ],
)
def test_malformed_yaml(text: str, where: str) -> None:
    err = _error(text)
    assert where in str(err)


def test_duplicate_key_is_named() -> None:
    assert "duplicate key 'slug'" in str(_error("slug: a\nslug: b\n"))


def test_merge_keys_still_work(minimal: dict[str, Any]) -> None:
    minimal.pop("teleop")
    text = yaml.safe_dump(minimal) + (
        "layout: &base {start: [0.0, -0.8], goal: [0.0, 0.8]}\n"
        "teleop:\n  trials:\n    - *base\n    - {<<: *base, goal: [0.5, 0.8]}\n"
    )
    err = _error(text)  # the anchor's own top-level key is unknown, but merging must not count as a duplicate
    assert [p for p, _ in err.problems] == ["layout"]


def test_missing_file(tmp_path: Path) -> None:
    err = _error(tmp_path / "nope.yaml")
    assert "<file>" in str(err)
    assert "nope.yaml" in str(err)


@pytest.mark.parametrize("as_str", [False, True])
def test_demo_loads_from_path(demo_path: Path, as_str: bool) -> None:
    study = load_study(str(demo_path) if as_str else demo_path)
    assert study.conditions == ("naive", "ioda", "always-project")
    assert study.policy_variant == "return-first"
    assert study.user_axes == ("x",)
    assert study.familiarisation.rollouts == 20 and study.pace.robot_speed == 0.4
    assert len(study.teleop.trials) == 3
    assert any(max(abs(c) for c in t.start) > WORKSPACE for t in study.predictions)
    assert study.completion.code is not None


def test_demo_layouts_are_reachable(demo_path: Path) -> None:
    """Figure 1 layouts: x (the user's axis) can reach each outside subgoal before y passes it."""
    for layout in load_study(demo_path).teleop.trials:
        (x0, y0), (gx, gy) = layout.start, layout.goal
        assert y0 < -0.5 < 0.5 < gy
        assert max(abs(gx), abs(gy)) <= WORKSPACE
        assert len(layout.subgoals) == 1
        sx, sy = layout.subgoals[0]
        assert abs(sx) > WORKSPACE >= abs(sy)
        assert y0 < sy < gy
        assert abs(sy - y0) >= abs(sx - x0) + 0.2 - 1e-9


def test_demo_texts_never_name_a_condition(demo_path: Path) -> None:
    study = load_study(demo_path)
    shown = [study.slug, study.title, study.consent, *study.instructions.model_dump().values()]
    for item in (*study.questionnaires.after_block, *study.questionnaires.final):
        shown.append(getattr(item, "prompt", ""))
    for text in shown:
        for name in ("naive", "ioda", "project"):
            assert name not in text.lower()


@pytest.mark.parametrize("source", ["minimal", "demo"])
def test_round_trip(minimal: dict[str, Any], demo_path: Path, source: str) -> None:
    study = load_study(minimal if source == "minimal" else demo_path)
    again = load_study(study.to_yaml())
    assert again == study
    assert again.sha256 == study.sha256
    assert again.to_yaml() == study.to_yaml()


def test_multiline_text_is_a_block_scalar(demo_path: Path) -> None:
    assert "consent: |" in load_study(demo_path).to_yaml()


def test_sha256_is_normalised(minimal: dict[str, Any], edit: Any) -> None:
    study = load_study(minimal)
    assert len(study.sha256) == 64
    explicit = edit(edit(minimal, "control_rate_hz", 20), "user_axes", ["x"])  # the defaults, spelled out
    assert load_study(explicit).sha256 == study.sha256
    assert load_study(yaml.safe_dump(minimal, default_flow_style=True)).sha256 == study.sha256
    assert load_study(edit(minimal, "control_rate_hz", 30)).sha256 != study.sha256


def test_definition_is_frozen(minimal: dict[str, Any]) -> None:
    study = load_study(minimal)
    with pytest.raises(pydantic.ValidationError):
        study.slug = "other"  # type: ignore[misc]


def test_redirect_completion(minimal: dict[str, Any], edit: Any) -> None:
    url = "https://app.prolific.com/submissions/complete?cc=C1234ABC"
    study = load_study(edit(minimal, "completion", {"redirect_url": url}))
    assert study.completion.redirect_url == url
    assert study.completion.code is None


def test_nasa_tlx_expands_to_six_subscales() -> None:
    subscales = NasaTlxItem(kind="nasa_tlx", id="load").subscales()
    names = ("mental", "physical", "temporal", "performance", "effort", "frustration")
    assert [s.subscale for s in subscales] == list(names)
    assert [s.id for s in subscales] == [f"load.{n}" for n in names]
    assert subscales[3].anchors == ("Perfect", "Failure")
    assert subscales[0].anchors == ("Very low", "Very high")


def test_expand_items_keeps_order(demo_path: Path) -> None:
    questions = expand_items(load_study(demo_path).questionnaires.after_block)
    assert [q.id for q in questions][:3] == ["predictable", "easy", "tlx.mental"]
    assert len(questions) == 2 + 6
    assert len({q.id for q in questions}) == len(questions)


def test_two_tlx_items_need_distinct_ids(minimal: dict[str, Any], edit: Any) -> None:
    items = [{"kind": "nasa_tlx"}, {"kind": "nasa_tlx"}]
    err = _error(edit(minimal, "questionnaires.final", items))
    assert "questionnaires.final[1].id" in [p for p, _ in err.problems]


def test_model_validate_directly_names_paths(minimal: dict[str, Any], edit: Any) -> None:
    """Callers that bypass load_study still get the path of a cross-field problem in the message."""
    with pytest.raises(pydantic.ValidationError, match=r"predictions\[1\]\.condition"):
        StudyDefinition.model_validate(edit(minimal, "predictions[1].condition", "always-project"))


def test_arena_matches_the_task() -> None:
    task = pytest.importorskip("policies.envs.task")
    assert task.SPEC.arena == ARENA
    assert task.SPEC.workspace_high == (WORKSPACE, WORKSPACE)
    assert task.SPEC.workspace_low == (-WORKSPACE, -WORKSPACE)
