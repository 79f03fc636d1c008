"""A logged trial as the replay needs it, from a study database (the platform's own, or an imported backup that this
server never wrote) or from an export zip; and the list of a source's trials.

Databases are read through the reflected schema (:mod:`analysis.database`), so a backup of an older revision reads
too; exports through :func:`analysis.exported.read_export`. Both give the same :class:`TrialLog`.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import func, select
from sqlalchemy.engine import Connection

from analysis.database import Schema
from policies.partition import AXES
from policies.tasks import DEFAULT_TASK, Task, task_named
from policies.tasks.base import FULL
from study.definition import StudyDefinition, StudyDefinitionError, load_study

AXIS_NAMES = tuple(AXES)


@dataclass
class TrialLog:
    """One trial and its steps in order of ``t`` (arrays of the steps that are in the log; gaps are where t jumps)."""

    trial_id: int
    participant_id: int
    kind: str
    condition: str | None
    block: int | None
    outcome: str | None
    start: tuple[float, ...]
    """As the layout gives it: the position first (a watering start may add the tilt)."""
    goal: tuple[float, float]
    subgoals: list[tuple[float, ...]]
    """As the layout gives them: the position first (a flower pot may add its litres)."""
    study_yaml: str
    t: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """The robot after each step (its ``next_state``, else its ``state``)."""
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """The whole state after each step (what a renderer draws beyond the position: the can's tilt, say)."""
    user: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    policy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    ood: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))
    imagined: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """The imagined state of each step, whole (NaN where the policy acted on the real state)."""
    prediction: dict[str, Any] | None = None
    """A prediction trial's row: ``shown`` (x, y), ``command``, ``clicked``, ``true``, ``steps_ahead``, ``error``."""

    @cached_property
    def definition(self) -> StudyDefinition | None:
        try:
            return load_study(self.study_yaml)
        except StudyDefinitionError:
            return None

    @property
    def task(self) -> str:
        """The study's task (the default one when the stored definition no longer validates)."""
        return self.definition.task if self.definition else DEFAULT_TASK

    @property
    def task_module(self) -> Task:
        return task_named(self.task)

    @property
    def spec(self) -> Any:
        """The task as the study ran it (its pace), which a pot's water depends on."""
        task = self.task_module
        return task.spec_at(self.definition.step_length) if self.definition else task.spec

    @property
    def start_state(self) -> np.ndarray:
        """The state the trial started in (its goal filled in)."""
        return self.task_module.state_of(self.start, self.goal)

    @property
    def user_axis(self) -> int:
        """The participant's axis (the task's default), for the command arrow and the timeline."""
        task = self.task_module
        axes = self.definition.user_axes if self.definition else task.default_user_axes
        return task.axis_names.index(axes[0])

    @property
    def policy_axis(self) -> int:
        """The first axis the policy keeps, for the timeline's policy action."""
        return next(i for i in range(len(self.task_module.axes)) if i != self.user_axis)

    @property
    def words(self) -> tuple[str, str]:
        v = self.definition.vocabulary if self.definition else None
        return (v.subgoal, v.goal) if v else ("checkpoint", "goal")

    def gaps(self) -> list[tuple[int, int]]:
        """Missing step numbers as inclusive ranges: before the first logged step, and wherever ``t`` jumps."""
        if not len(self.t):
            return []
        ts = [0, *self.t.tolist()]
        return [(a + 1, b - 1) for a, b in itertools.pairwise(ts) if b - a > 1]

    @cached_property
    def progress(self) -> np.ndarray:
        """How far along each subgoal is after each logged step, (T, K) in [0, 1], by the task's own test: computed
        once for the trial (a replay frame reads its row instead of pouring the water again up to it)."""
        if not self.subgoals:
            return np.zeros((len(self.states), 0))
        return self.task_module.subgoal_progress(self.states, np.asarray(self.subgoals, float), self.spec)

    def reached(self) -> list[int | None]:
        """For each subgoal, the index of the first step that reached it (None: never), by the task's own test."""
        full = self.progress >= FULL
        return [int(np.argmax(full[:, k])) if full[:, k].any() else None for k in range(full.shape[1])]


def _xy(values: Any) -> tuple[float, float] | None:
    if values is None or (isinstance(values, float) and math.isnan(values)):
        return None
    return float(values[0]), float(values[1])


def _full(values: Any) -> tuple[float, ...] | None:
    return None if _xy(values) is None else tuple(float(v) for v in values)


def _layout(raw: Any) -> tuple[tuple[float, ...], tuple[float, float], list[tuple[float, ...]]]:
    layout = raw if isinstance(raw, dict) else json.loads(raw or "{}")
    start = _full(layout.get("start")) or (0.0, 0.0)
    goal = _xy(layout.get("goal")) or (0.0, 0.0)
    return start, goal, [s for s in (_full(v) for v in layout.get("subgoals") or []) if s is not None]


def _vectors(rows: list[Any], width: int) -> np.ndarray:
    return np.array([[np.nan] * width if r is None else list(r)[:width] for r in rows], float).reshape(-1, width)


# -- a study database ------------------------------------------------------------------------------
def db_trials(conn: Connection, participant_id: int | None = None) -> list[dict[str, Any]]:
    """Every trial of the database (or of one participant), with its study, participant and step count."""
    s = Schema.of(conn)
    counts = select(s.step.c.trial_id, func.count().label("n")).group_by(s.step.c.trial_id).subquery()
    query = (
        select(s.trial, s.study.c.slug, func.coalesce(counts.c.n, 0).label("n_steps"))
        .join(s.participant, s.participant.c.id == s.trial.c.participant_id)
        .join(s.study, s.study.c.id == s.participant.c.study_id)
        .outerjoin(counts, counts.c.trial_id == s.trial.c.id)
        .order_by(s.trial.c.participant_id, s.trial.c.plan_index)
    )
    if participant_id is not None:
        query = query.where(s.trial.c.participant_id == participant_id)
    fields = ("id", "participant_id", "plan_index", "kind", "condition", "block", "outcome", "slug", "n_steps")
    return [{f: r._mapping[f] for f in fields} for r in conn.execute(query)]


def db_trial(conn: Connection, trial_id: int) -> TrialLog | None:
    """The trial ``trial_id`` of the database with all its steps, or None."""
    s = Schema.of(conn)
    row = conn.execute(
        select(s.trial, s.study.c.definition_yaml)
        .join(s.participant, s.participant.c.id == s.trial.c.participant_id)
        .join(s.study, s.study.c.id == s.participant.c.study_id)
        .where(s.trial.c.id == trial_id)
    ).first()
    if row is None:
        return None
    start, goal, subgoals = _layout(row.layout)
    log = TrialLog(
        row.id,
        row.participant_id,
        row.kind,
        row.condition,
        row.block,
        row.outcome,
        start,
        goal,
        subgoals,
        row.definition_yaml,
    )
    st = s.step.c
    steps = conn.execute(
        select(
            st.t.label("n"),
            st.state,
            st.next_state,
            st.user_action,
            st.policy_action,
            st.ood,
            st.ood_score,
            st.imagined_state,
        )
        .where(st.trial_id == trial_id)
        .order_by(st.t)
    ).all()
    fill(
        log,
        t=[r.n for r in steps],
        position=_vectors([r.next_state or r.state for r in steps], 2),
        states=_vectors([r.next_state or r.state for r in steps], len(log.task_module.state)),
        user=_vectors([r.user_action for r in steps], len(log.task_module.axes)),
        policy=_vectors([r.policy_action for r in steps], len(log.task_module.axes)),
        ood=[bool(r.ood) for r in steps],
        score=[np.nan if r.ood_score is None else r.ood_score for r in steps],
        imagined=_vectors([r.imagined_state for r in steps], len(log.task_module.state)),
    )
    if row.kind == "prediction":
        pr = s.prediction.c
        found = conn.execute(select(s.prediction).where(pr.trial_id == trial_id).order_by(pr.id).limit(1)).first()
        if found is not None:
            log.prediction = {
                "shown": _full(found.state_shown),
                "command": _full(found.user_command),
                "clicked": _xy(found.clicked),
                "true": _xy(found.true_outcome),
                "steps_ahead": found.steps_ahead,
                "error": found.error,
            }
    return log


def fill(log: TrialLog, **columns: Any) -> None:
    """Set the step arrays of ``log`` from per-step lists (or arrays), with their dtypes."""
    log.t = np.asarray(columns["t"], int).reshape(-1)
    log.ood = np.asarray(columns["ood"], bool).reshape(-1)
    log.score = np.asarray(columns["score"], float).reshape(-1)
    d = len(log.task_module.state)
    width = {"user": len(log.task_module.axes), "policy": len(log.task_module.axes), "imagined": d}
    for name in ("position", "user", "policy", "imagined"):
        setattr(log, name, np.asarray(columns[name], float).reshape(-1, width.get(name, 2)))
    log.states = np.asarray(columns["states"], float).reshape(-1, d)


# -- an export ---------------------------------------------------------------------------------------
def export_trials(frames: dict[str, pd.DataFrame], slug: str) -> list[dict[str, Any]]:
    """Every trial of an export, as :func:`db_trials` lists them."""
    t = frames["trials"]
    return [
        {
            "id": int(r.trial_id),
            "participant_id": int(r.participant_id),
            "plan_index": int(r.plan_index),
            "kind": str(r.kind),
            "condition": None if pd.isna(r.condition) else str(r.condition),
            "block": None if pd.isna(r.block) else int(r.block),
            "outcome": None if pd.isna(r.outcome) else str(r.outcome),
            "slug": slug,
            "n_steps": int(r.n_steps),
        }
        for r in t.itertuples()
    ]


def _pair(frame: pd.DataFrame, prefix: str, names: tuple[str, ...] = AXIS_NAMES) -> np.ndarray:
    return np.array(frame[[f"{prefix}{n}" for n in names]].to_numpy(float), copy=True)  # writable (Parquet's is not)


def export_trial(frames: dict[str, pd.DataFrame], study_yaml: str, trial_id: int) -> TrialLog | None:
    """The trial ``trial_id`` of an export's tables, or None."""
    found = frames["trials"][frames["trials"]["trial_id"] == trial_id]
    if not len(found):
        return None
    r = found.iloc[0]
    subgoals = json.loads(r.subgoals) if isinstance(r.subgoals, str) else []
    log = TrialLog(
        int(r.trial_id),
        int(r.participant_id),
        str(r.kind),
        None if pd.isna(r.condition) else str(r.condition),
        None if pd.isna(r.block) else int(r.block),
        None if pd.isna(r.outcome) else str(r.outcome),
        (float(r.start_x), float(r.start_y)) if not pd.isna(r.start_x) else (0.0, 0.0),
        (float(r.goal_x), float(r.goal_y)) if not pd.isna(r.goal_x) else (0.0, 0.0),
        [tuple(float(v) for v in sg) for sg in subgoals],
        study_yaml,
    )
    steps = frames["steps"][frames["steps"]["trial_id"] == trial_id].sort_values("t")
    names = log.task_module.state_names
    states = _pair(steps, "next_", names)
    lacking = np.isnan(states).any(axis=1)
    states[lacking] = _pair(steps, "", names)[lacking]
    fill(
        log,
        t=steps["t"].to_numpy(int),
        position=log.task_module.positions(states),
        states=states,
        user=_pair(steps, "user_action_", log.task_module.axis_names),
        policy=_pair(steps, "policy_action_", log.task_module.axis_names),
        ood=steps["ood"].fillna(False).to_numpy(bool),
        score=steps["ood_score"].to_numpy(float),
        imagined=_pair(steps, "imagined_", names),
    )
    if log.kind == "prediction":
        p = frames["predictions"][frames["predictions"]["trial_id"] == trial_id]
        if len(p):
            q = p.iloc[0]

            def vector(prefix: str, names: tuple[str, ...] = AXIS_NAMES) -> tuple[float, ...] | None:
                values = [q.get(f"{prefix}{n}") for n in names]
                return None if any(v is None or pd.isna(v) for v in values) else tuple(float(v) for v in values)

            log.prediction = {
                "shown": vector("shown_", names),
                "command": vector("user_command_", log.task_module.axis_names),
                "clicked": vector("clicked_"),
                "true": vector("true_"),
                "steps_ahead": int(q.steps_ahead),
                "error": None if pd.isna(q.error) else float(q.error),
            }
    return log
