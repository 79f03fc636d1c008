"""What the study loop emits: one record per step, prediction, answer and event.

The loop hands records to a :class:`RecordSink` and never waits on storage; the server's sink is
the batching database writer, the tests' is a list.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Protocol


def utcnow() -> datetime:
    return datetime.now(UTC)


@dataclass(frozen=True)
class StepRecord:
    """One control tick of a shown rollout or a teleop trial."""

    trial_id: int
    t: int
    sim_time: float
    state: list[float]
    user_action: list[float]
    policy_action: list[float]
    executed_action: list[float]
    condition: str | None
    ood: bool
    ood_score: float
    imagined_state: list[float] | None
    next_state: list[float]
    at: datetime = field(default_factory=utcnow)

    def row(self) -> dict[str, Any]:
        """The ``step`` table's columns."""
        return {
            "trial_id": self.trial_id,
            "t": self.t,
            "at": self.at,
            "sim_time": self.sim_time,
            "state": self.state,
            "user_action": self.user_action,
            "policy_action": self.policy_action,
            "executed_action": self.executed_action,
            "condition": self.condition,
            "ood": self.ood,
            "ood_score": self.ood_score,
            "imagined_state": self.imagined_state,
            "next_state": self.next_state,
        }


class RecordSink(Protocol):
    def submit(self, record: StepRecord) -> None:
        """Queue a step for storage; must not block the control loop."""
        ...


class MemorySink:
    """Keeps records in a list (tests, dry runs)."""

    def __init__(self) -> None:
        self.records: list[StepRecord] = []

    def submit(self, record: StepRecord) -> None:
        self.records.append(record)
