"""A :class:`~study.session.SessionStore` in memory, for tests and dry runs of a study."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from study.answers import Answer
from study.plan import PlanPosition
from study.records import MemorySink
from study.session import OpenTrial


@dataclass
class MemoryStore:
    steps: MemorySink = field(default_factory=MemorySink)
    positions: dict[int, PlanPosition] = field(default_factory=dict)
    finished: set[int] = field(default_factory=set)
    trials: dict[int, dict[str, Any]] = field(default_factory=dict)
    predictions: list[dict[str, Any]] = field(default_factory=list)
    answers: list[dict[str, Any]] = field(default_factory=list)

    def save_position(self, participant_id: int, position: PlanPosition, *, finished: bool = False) -> None:
        self.positions[participant_id] = position
        if finished:
            self.finished.add(participant_id)

    def open_trial(
        self,
        participant_id: int,
        plan_index: int,
        kind: str,
        condition: str | None,
        block: int | None,
        layout: dict[str, Any],
    ) -> OpenTrial:
        for tid, row in self.trials.items():
            if (row["participant_id"], row["plan_index"], row["kind"]) == (participant_id, plan_index, kind):
                steps = sorted((r for r in self.steps.records if r.trial_id == tid), key=lambda r: r.t)
                states = np.array([r.next_state for r in steps], dtype=float)
                clicked = next((p["clicked"] for p in self.predictions if p["trial_id"] == tid), None)
                return OpenTrial(tid, states, row["outcome"], clicked)
        tid = len(self.trials) + 1
        self.trials[tid] = {
            "participant_id": participant_id,
            "plan_index": plan_index,
            "kind": kind,
            "condition": condition,
            "block": block,
            "layout": layout,
            "outcome": None,
        }
        return OpenTrial(tid)

    def close_trial(self, trial_id: int, outcome: str, *, steering_s: float | None = None) -> None:
        self.trials[trial_id] |= {"outcome": outcome, "steering_s": steering_s}

    def record_prediction(self, participant_id: int, trial_id: int, values: dict[str, Any]) -> None:
        self.predictions.append({"participant_id": participant_id, "trial_id": trial_id, **values})

    def record_answers(
        self, participant_id: int, questionnaire: str, condition: str | None, answers: Sequence[Answer]
    ) -> None:
        for a in answers:
            self.answers.append(
                {
                    "participant_id": participant_id,
                    "questionnaire": questionnaire,
                    "condition": condition,
                    "item_id": a.item_id,
                    "value_text": a.value_text,
                    "value_number": a.value_number,
                }
            )
