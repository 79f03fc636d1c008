"""Can people do the study? Scripted participants of several kinds through its teleop trials, per condition.

A study whose tasks a person cannot do measures nothing. Before a study runs, its pace and layouts are
checked here with user models that behave as people do: a reaction lag in milliseconds and bang-bang keys
(full left, nothing, full right) rather than a perfect proportional command. Each model walks the whole
study (the same session logic and scripted participant as ``ioda simulate-study``), in memory.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

from study.definition import StudyDefinition
from study.design import condition_order
from study.headless import ScriptedParticipantConfig, run_participant
from study.memory import MemoryStore
from study.session import Participant, ParticipantSession
from study.task import StudyTask

USER_MODELS: Mapping[str, ScriptedParticipantConfig] = {
    "position, no lag (the paper's user)": ScriptedParticipantConfig(tremor_std=0.0, lag_steps=0),
    "position, tremor 0.1, lag 100 ms (simulate-study's)": ScriptedParticipantConfig(),
    "keys, 300 ms reaction": ScriptedParticipantConfig(tremor_std=0.0, keys=True, reaction_ms=300.0),
    "keys, 500 ms reaction": ScriptedParticipantConfig(tremor_std=0.0, keys=True, reaction_ms=500.0),
}
"""The default models, by name. simulate-study's participant lags 2 ticks (100 ms at 20 Hz)."""


@dataclass(frozen=True)
class Cell:
    """One user model under one condition: trials that reached every subgoal and then the goal."""

    successes: int
    trials: int
    mean_steering_s: float

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")


def feasibility(
    definition: StudyDefinition,
    participants: int = 1,
    seed: int = 0,
    models: Mapping[str, ScriptedParticipantConfig] = USER_MODELS,
) -> dict[str, dict[str, Cell]]:
    """``{model: {condition: Cell}}`` over every teleop trial of ``participants`` scripted participants each.

    Participants take consecutive seats, so the condition orders are the Latin square's; each has its own seed
    (tremor and click noise). The practice try is not counted.
    """
    task = StudyTask.of(definition)
    table: dict[str, dict[str, Cell]] = {}
    for name, model in models.items():
        outcomes: dict[str, list[tuple[bool, float]]] = {c: [] for c in definition.conditions}
        for seat in range(participants):
            store = MemoryStore()
            participant = Participant(seat + 1, condition_order(definition, seat))
            run_participant(ParticipantSession(definition, task, participant, store), replace(model, seed=seed + seat))
            for row in store.trials.values():
                if row["kind"] == "teleop":
                    outcomes[row["condition"]].append((row["outcome"] == "success", row["steering_s"]))
        table[name] = {
            c: Cell(sum(ok for ok, _ in rows), len(rows), sum(s for _, s in rows) / max(len(rows), 1))
            for c, rows in outcomes.items()
        }
    return table
