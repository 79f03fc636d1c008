"""The measures on a hand-made study: two participants, two conditions, six teleop trials, worked out by hand.

Layout of the trials (goal (0, 1), subgoal (1, 0) unless said; 10 Hz, so step t ends at t / 10 s):

- A (p1, naive): (0,0) → (0.5,0) → (1,0) subgoal → (1,1) → (0,1) goal: success at t = 4, path 3.0, OOD 2 of 4.
- B (p1, naive): (0,0) → (0,0.5) → (0,1) goal before the subgoal → (0,1): failure, path 1.0, 3 steps, no OOD.
- C (p1, ioda): (0,0) → (1,0) → (1,1) → (0.1,1), 0.1 from the goal: success at t = 3, path 2.9, OOD 1 of 3.
- D (p1, ioda): two steps, never ended (the participant left): not counted.
- E (p2, ioda, no subgoal): (0,0.5) → (0,0.9): success at t = 1, path 0.4, no OOD.
- F (p2, naive): (0,0) → (0.3,0) → (0.6,0): timeout, path 0.6, OOD 2 of 2.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pandas as pd
import pytest

from analysis.measures import distance, measures, prediction_errors, trial_measures
from analysis.tables import COLUMNS

HZ = 10
SUB = [[1.0, 0.0]]


def _frame(name: str, rows: list[dict[str, Any]]) -> pd.DataFrame:
    return pd.DataFrame(rows).reindex(columns=list(COLUMNS[name]))


def _trial(tid: int, pid: int, cond: str, block: int, layout: int, outcome: str | None, **layout_: Any) -> dict:
    start = layout_.get("start", (0.0, 0.0))
    return {
        "trial_id": tid,
        "participant_id": pid,
        "kind": "teleop",
        "condition": cond,
        "block": block,
        "layout_index": layout,
        "outcome": outcome,
        "subgoals": json.dumps(layout_.get("subgoals", SUB)),
        "start_x": start[0],
        "start_y": start[1],
        "goal_x": 0.0,
        "goal_y": 1.0,
    }


def _steps(tid: int, pid: int, cond: str, path: list[tuple[float, float]], ood: list[bool]) -> list[dict]:
    rows = []
    assert len(ood) == len(path) - 1
    for t, ((x0, y0), (x1, y1), flag) in enumerate(zip(path, path[1:], ood, strict=False), start=1):
        rows.append(
            {"trial_id": tid, "participant_id": pid, "trial_kind": "teleop", "condition": cond, "t": t}
            | {"sim_time": t / HZ, "x": x0, "y": y0, "goal_x": 0.0, "goal_y": 1.0, "next_x": x1, "next_y": y1}
            | {"ood": flag}
        )
    return rows


def _answers(pid: int, cond: str, block: int, predictable: int, tlx: list[float]) -> list[dict]:
    rows = [{"item_id": "predictable", "value_number": predictable}]
    subscales = ("mental", "physical", "temporal", "performance", "effort", "frustration")
    rows += [{"item_id": f"tlx.{s}", "value_number": v} for s, v in zip(subscales, tlx, strict=False)]
    return [
        r | {"participant_id": pid, "questionnaire": "after_block", "block": block, "condition": cond} for r in rows
    ]


@pytest.fixture
def hand_made() -> dict[str, pd.DataFrame]:
    participants = _frame(
        "participants",
        [
            {"participant_id": 1, "condition_order": "naive,ioda", "status": "completed"},
            {"participant_id": 2, "condition_order": "ioda,naive", "status": "active"},
        ],
    )
    trials = _frame(
        "trials",
        [
            _trial(10, 1, "naive", 0, 0, "success"),
            _trial(11, 1, "naive", 0, 1, "timeout"),
            _trial(12, 1, "ioda", 1, 0, "success"),
            _trial(13, 1, "ioda", 1, 1, None),
            _trial(20, 2, "ioda", 0, 0, "success", subgoals=[], start=(0.0, 0.5)),
            _trial(21, 2, "naive", 1, 1, "timeout"),
            {"trial_id": 30, "participant_id": 1, "kind": "familiarisation", "outcome": "watched"},
        ],
    )
    steps = _frame(
        "steps",
        _steps(10, 1, "naive", [(0, 0), (0.5, 0), (1, 0), (1, 1), (0, 1)], [False, True, True, False])
        + _steps(11, 1, "naive", [(0, 0), (0, 0.5), (0, 1), (0, 1)], [False, False, False])
        + _steps(12, 1, "ioda", [(0, 0), (1, 0), (1, 1), (0.1, 1)], [True, False, False])
        + _steps(13, 1, "ioda", [(0, 0), (0.2, 0), (0.4, 0)], [True, True])
        + _steps(20, 2, "ioda", [(0, 0.5), (0, 0.9)], [False])
        + _steps(21, 2, "naive", [(0, 0), (0.3, 0), (0.6, 0)], [True, True])
        + [
            r | {"trial_kind": "familiarisation", "condition": None}
            for r in _steps(30, 1, "naive", [(0, 0), (0, 1)], [True])
        ],
    )
    clicks = [  # participant, condition, clicked, true
        (1, "naive", (0.0, 0.0), (0.3, 0.4)),
        (1, "naive", (1.0, 1.0), (1.0, 0.0)),
        (1, "ioda", (0.0, 0.0), (0.1, 0.0)),
        (2, "ioda", (0.2, 0.2), (0.0, 0.0)),
        (2, "naive", (0.0, 0.0), (0.0, -0.6)),
        (2, None, (5.0, 5.0), (0.0, 0.0)),  # a prediction without a condition: in no cell
    ]
    predictions = _frame(
        "predictions",
        [
            {"prediction_id": i, "participant_id": p, "condition": c}
            | {"clicked_x": cx, "clicked_y": cy, "true_x": tx, "true_y": ty}
            for i, (p, c, (cx, cy), (tx, ty)) in enumerate(clicks)
        ],
    )
    answers = (
        _answers(1, "naive", 0, 2, [10, 20, 30, 40, 50, 60])
        + _answers(1, "ioda", 1, 6, [20] * 6)
        + _answers(2, "ioda", 0, 7, [30, 30, 30, 30, 30])  # one TLX subscale missing: no raw TLX
        + _answers(2, "naive", 1, 1, [])
        + [{"participant_id": 1, "questionnaire": "final", "condition": None, "item_id": "overall", "value_number": 5}]
        + [{"participant_id": 2, "questionnaire": "after_block", "condition": "naive", "item_id": "why"}]  # text
    )
    answers = _frame("answers", [a | {"answer_id": i} for i, a in enumerate(answers)])
    return {"participants": participants, "trials": trials, "steps": steps, "predictions": predictions} | {
        "answers": answers
    }


def test_trial_measures_recompute_success_from_the_positions(hand_made: dict[str, pd.DataFrame]) -> None:
    trials = trial_measures(hand_made).set_index("trial_id")
    assert list(trials.index) == [10, 11, 12, 13, 20, 21]  # teleop only
    assert trials["success"].to_dict() == {10: True, 11: False, 12: True, 13: False, 20: True, 21: False}
    assert trials["complete"].to_dict() == {10: True, 11: True, 12: True, 13: False, 20: True, 21: True}
    assert trials.loc[[10, 12, 20], "completion_time_s"].tolist() == pytest.approx([0.4, 0.3, 0.1])
    assert trials.loc[[11, 21], "completion_time_s"].isna().all()
    assert trials.loc[[10, 11, 12, 20, 21], "trial_time_s"].tolist() == pytest.approx([0.4, 0.3, 0.3, 0.1, 0.2])
    assert trials.loc[[10, 11, 12, 20, 21], "path_length"].tolist() == pytest.approx([3.0, 1.0, 2.9, 0.4, 0.6])
    assert trials.loc[[10, 11, 12, 20, 21], "n_ood"].tolist() == [2, 0, 1, 0, 2]
    assert trials.loc[[10, 11, 21], "position"].tolist() == [1, 1, 2]


def test_measures_per_participant_and_condition(hand_made: dict[str, pd.DataFrame]) -> None:
    m = measures(hand_made).set_index(["participant_id", "condition"])
    assert list(m.index) == [(1, "naive"), (1, "ioda"), (2, "ioda"), (2, "naive")]  # each participant's order
    assert m["position"].tolist() == [1, 2, 1, 2]
    assert m["status"].tolist() == ["completed", "completed", "active", "active"]
    assert m["n_trials"].tolist() == [2, 1, 1, 1] and m["n_incomplete"].tolist() == [0, 1, 0, 0]
    assert m["n_success"].tolist() == [1, 1, 1, 0]
    assert m["success_rate"].tolist() == pytest.approx([0.5, 1.0, 1.0, 0.0])
    assert m["completion_time_s"].iloc[:3].tolist() == pytest.approx([0.4, 0.3, 0.1])
    assert np.isnan(m["completion_time_s"].iloc[3])
    assert m["trial_time_s"].tolist() == pytest.approx([0.35, 0.3, 0.1, 0.2])
    assert m["path_length"].tolist() == pytest.approx([2.0, 2.9, 0.4, 0.6])
    assert m["ood_fraction"].tolist() == pytest.approx([2 / 7, 1 / 3, 0.0, 1.0])  # steps pooled over trials
    # d(W(s), actual), L1: |0-0.3|+|0-0.4| and |1-1|+|1-0| for p1 naive
    assert m["n_predictions"].tolist() == [2, 1, 1, 1]
    assert m["prediction_error"].tolist() == pytest.approx([(0.7 + 1.0) / 2, 0.1, 0.4, 0.6])
    assert m["likert_predictable"].tolist() == [2, 6, 7, 1]
    assert m["tlx_raw"].iloc[:2].tolist() == pytest.approx([35.0, 20.0])
    assert m["tlx_raw"].iloc[2:].isna().all()  # a missing subscale, and no TLX at all
    assert m.loc[(1, "naive"), "tlx_performance"] == 40
    assert "likert_overall" not in m and "likert_why" not in m  # final questionnaire, text answers


@pytest.mark.parametrize(("metric", "expected"), [("l1", [0.85, 0.1, 0.4, 0.6]), ("l2", [0.75, 0.1, 0.08**0.5, 0.6])])
def test_prediction_error_metric(hand_made: dict[str, pd.DataFrame], metric: str, expected: list[float]) -> None:
    m = measures(hand_made, metric=metric)
    assert m["prediction_error"].tolist() == pytest.approx(expected)


def test_distances_and_an_unknown_metric() -> None:
    assert distance([3.0], [-4.0], "l1")[0] == 7 and distance([3.0], [-4.0], "l2")[0] == 5
    assert distance([3.0], [-4.0], "linf")[0] == 4
    with pytest.raises(ValueError, match="unknown distance"):
        distance([0.0], [0.0], "cosine")


def test_prediction_errors_equal_the_stored_l1_error(hand_made: dict[str, pd.DataFrame]) -> None:
    p = hand_made["predictions"]
    assert prediction_errors(p).tolist() == pytest.approx([0.7, 1.0, 0.1, 0.4, 0.6, 10.0])


def test_no_rows_gives_the_columns(hand_made: dict[str, pd.DataFrame]) -> None:
    empty = {name: frame.iloc[0:0] for name, frame in hand_made.items()}
    m = measures(empty)
    assert m.empty and {"participant_id", "condition", "success_rate", "prediction_error"} <= set(m.columns)
