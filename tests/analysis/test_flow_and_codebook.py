"""The participant flow from the participants and the withdrawal events; the codebook from the demo study."""

from __future__ import annotations

import json

import pandas as pd

from analysis.codebook import codebook
from analysis.flow import participant_flow
from server.headless import DEMO_STUDY
from study.definition import load_study

CONDITIONS = ["naive", "ioda"]


def test_the_flow_counts_every_stage_and_says_why_participants_are_left_out() -> None:
    people = pd.DataFrame(
        {
            "participant_id": [1, 2, 3, 4, 5, 6],
            "status": ["completed", "completed", "abandoned", "abandoned", "active", "active"],
            "phase": ["done", "done", "consent", "teleop", "consent", "prediction"],
        }
    )
    events = pd.DataFrame(
        {
            "kind": ["connect", "withdraw", "declined", "declined"],
            "detail": [None, json.dumps({"study_id": 1, "status": "completed"})] + [json.dumps({"study_id": 1})] * 2,
        }
    )
    measures = pd.DataFrame(
        {
            "participant_id": [1, 1, 2, 2, 4],
            "condition": ["naive", "ioda", "naive", "ioda", "naive"],
            "prediction_error": [0.3, 0.1, 0.2, 0.1, 0.4],
        }
    )
    flow = participant_flow(people, events, measures, CONDITIONS, "prediction_error")
    stages = {s["stage"]: s["n"] for s in flow["stages"]}
    assert stages == {
        "decided at consent": 8,  # 3 declined (2 visitors, 1 participant made without consent), 4 + 1 consented
        "declined consent": 3,
        "still at consent": 1,
        "consented": 4,
        "abandoned": 1,
        "in progress": 1,
        "withdrawn": 1,
        "completed": 2,
        "analysed": 3,
        "analysed, primary outcome complete": 2,
    }
    reasons = {x["reason"].split(":")[0]: x["n"] for x in flow["excluded"]}
    assert reasons == {
        "declined consent": 3,
        "withdrawn": 1,
        "consented but no trial or prediction under a condition yet": 1,
        "no prediction_error under every condition": 1,
    }
    assert flow["withdrawn_status"] == ["completed"]


def test_the_codebook_describes_every_measure_and_item_of_the_demo() -> None:
    definition = load_study(DEMO_STUDY)
    columns = ["participant_id", "condition", "position", "success_rate", "prediction_error", "likert_easy"]
    columns += ["scale_ease", "tlx_raw", "tlx_performance", "final_overall_natural", "something_else"]
    book = {r["column"]: r for r in codebook(columns, definition, metric="l2")}
    assert list(book) == columns
    assert book["prediction_error"]["unit"] == "m" and "L2 here" in book["prediction_error"]["definition"]
    easy = next(q for q in definition.questionnaires.after_block if q.id == "easy")
    assert book["likert_easy"]["prompt"] == easy.prompt and easy.prompt
    assert book["likert_easy"]["scale"] == "7 points: 1 = Strongly disagree … 7 = Strongly agree"
    assert book["scale_ease"]["items"] == "predictable, easy" and book["scale_ease"]["kind"] == "composite scale"
    assert book["tlx_performance"]["scale"] == "21 points, 0 = Perfect … 100 = Failure"
    assert "one per participant" in book["final_overall_natural"]["definition"]
    assert book["something_else"]["kind"] == "unknown"
