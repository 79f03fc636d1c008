"""Tidy tables of one study, read from the study database with SQLAlchemy Core.

One row per participant, trial, step, prediction, answer and event; vectors are expanded to one
column per component (``x, y, goal_x, goal_y`` for a state, ``<name>_x, <name>_y`` for an action),
timestamps are UTC. Every row that belongs to a trial carries its participant, trial, plan place
and condition, so no table needs a join to be analysed.

The tables are read through :mod:`analysis.database` (which reflects the schema, so no server model
is imported) and written by :mod:`analysis.files`. The server's export zip (``server/export.py``)
is built from these same functions.

Example:
    >>> from analysis.database import find_study, open_database, read_snapshot
    >>> engine = open_database("sqlite:///var/ioda.sqlite3")
    >>> with read_snapshot(engine) as conn:
    ...     study = find_study(conn, "steering-demo")
    ...     frames = tables(conn, study.id)
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from functools import cache
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import JSON, ColumnElement, Row, Table, Text, cast, func, not_, select
from sqlalchemy.engine import Connection

from analysis.database import Schema
from policies.tasks import DEFAULT_TASK, task_named
from study.definition import StudyDefinition, StudyDefinitionError, load_study
from study.design import condition_order
from study.plan import PlanPosition, PlanStep, build_plan

__all__ = ["COLUMNS", "PLANE", "STATE", "TABLES", "Plans", "columns", "empty", "frames", "step_chunks", "tables"]

TABLES = ("participants", "trials", "steps", "predictions", "answers", "events")
PLANE = ("x", "y")
"""A point on the task's plane (a prediction's click and true outcome)."""


def _vec(prefix: str, names: Sequence[str]) -> str:
    return " ".join(f"{prefix}{n}" for n in names)


def _spec(text: str) -> dict[str, str]:
    """Columns and kinds from ``"a:int b c:str"``: a kind (or a bare ``:kind``) holds until the next one."""
    out: dict[str, str] = {}
    kind = ""
    for token in text.split():
        name, _, given = token.partition(":")
        kind = given or kind
        if name:
            out[name] = kind
    return out


@cache
def _schema(task: str = DEFAULT_TASK) -> dict[str, dict[str, str]]:
    """Table -> column -> kind for a study of ``task``: the state's and the actions' columns are its components.

    The kinds fix the dtypes, so every chunk of a table has the same Parquet schema.
    """
    found = task_named(task)
    return _tables(found.state_names, found.axis_names)


def _tables(state: Sequence[str], axes: Sequence[str]) -> dict[str, dict[str, str]]:
    return {
        "participants": _spec(
            "participant_id:int seat_index cell study_slug:str condition_order status phase step_index:int"
            " progress:float prolific_pid:str prolific_study_id prolific_session_id created_at:time last_seen_at"
            " completed_at"
        ),
        "trials": _spec(
            "trial_id:int participant_id plan_index trial_number kind:str condition block:int layout_index episode"
            " start_x:float start_y goal_x goal_y subgoals:str n_steps:int last_step outcome:str started_at:time"
            " ended_at duration_s:float steering_s"
        ),
        "steps": _spec(
            "participant_id:int trial_id trial_kind:str plan_index:int trial_number block layout_index condition:str"
            f" t:int sim_time:float at:time :float {_vec('', state)} {_vec('user_action_', axes)}"
            f" {_vec('policy_action_', axes)} {_vec('executed_action_', axes)} ood:bool ood_score:float"
            f" {_vec('imagined_', state)} {_vec('next_', state)}"
        ),
        "predictions": _spec(
            "prediction_id:int participant_id trial_id plan_index trial_number layout_index block condition:str"
            f" :float {_vec('shown_', state)} {_vec('user_command_', axes)} steps_ahead:int :float"
            f" {_vec('clicked_', PLANE)} {_vec('true_', PLANE)} error created_at:time"
        ),
        "answers": _spec(
            "answer_id:int participant_id questionnaire:str block:int condition:str item_id value_number:float"
            " value_text:str created_at:time"
        ),
        "events": _spec("event_id:int participant_id kind:str client_id detail at:time"),
    }


def columns(task: str = DEFAULT_TASK) -> dict[str, tuple[str, ...]]:
    """The columns of each table of a study of ``task``, in order."""
    return {name: tuple(cols) for name, cols in _schema(task).items()}


STATE: tuple[str, ...] = task_named(DEFAULT_TASK).state_names
"""Names of the default task's state components (``[robot x, robot y, goal x, goal y]``)."""
COLUMNS: dict[str, tuple[str, ...]] = columns()
"""The columns of each table of a study of the default task, in order (:func:`columns` for another task)."""
_DTYPES = {"int": "Int64", "float": "float64", "str": pd.StringDtype(), "bool": "boolean"}


def _study(conn: Connection, study_id: int) -> Row[Any]:
    study = Schema.of(conn).study
    row = conn.execute(select(study).where(study.c.id == study_id)).first()
    if row is None:
        raise LookupError(f"no study with id {study_id}")
    return row


def _frame(table: str, data: Mapping[str, Any], task: str = DEFAULT_TASK) -> pd.DataFrame:
    out: dict[str, Any] = {}
    for col, kind in _schema(task)[table].items():
        values = data[col]
        if kind == "float" and isinstance(values, np.ndarray):
            out[col] = values  # expanded vectors: already float64
        elif kind == "time":
            out[col] = pd.to_datetime(pd.Series(values, dtype=object), utc=True).astype("datetime64[us, UTC]")
        else:
            out[col] = pd.Series(values, dtype=object).astype(_DTYPES[kind])
    return pd.DataFrame(out, columns=list(_schema(task)[table]))


def _rows(table: str, rows: Sequence[Mapping[str, Any]], task: str = DEFAULT_TASK) -> pd.DataFrame:
    return _frame(table, {col: [r[col] for r in rows] for col in _schema(task)[table]}, task)


def empty(table: str, task: str = DEFAULT_TASK) -> pd.DataFrame:
    """The table (of a study of ``task``) with its columns and dtypes and no rows."""
    return _rows(table, [], task)


def _expand(values: Sequence[Sequence[float] | None], names: Sequence[str], prefix: str = "") -> dict[str, Any]:
    """A column of vectors (or None) as one float column per component, NaN where missing."""
    blank = [np.nan] * len(names)
    try:  # the common case: every vector has all its components
        arr = np.array([blank if v is None else v for v in values], dtype=float).reshape(len(values), len(names))
    except ValueError:
        arr = np.full((len(values), len(names)), np.nan)
        for i, v in enumerate(values):
            if v is not None:
                if len(v) > len(names):  # a vector of another task than the study's
                    raise ValueError(
                        f"a {len(v)}-vector where {prefix or 'state'} has {len(names)} components"
                    ) from None
                arr[i, : len(v)] = v
    return {f"{prefix}{n}": arr[:, j] for j, n in enumerate(names)}


def _json_column(texts: Sequence[str | None]) -> list[Any]:
    # one json.loads for the whole chunk: parsing row by row is most of an export's time
    return json.loads("[" + ",".join("null" if t is None else t for t in texts) + "]")  # type: ignore[no-any-return]


class Plans:
    """Participants' plans, built once per condition order from the stored definition.

    They place a trial in its participant's plan and measure progress. A stored definition that this
    version no longer reads gives ``None`` for all of it rather than failing. A participant is any
    object with the ``participant`` table's columns as attributes (a database row or the server's model).
    """

    def __init__(self, definition_yaml: str) -> None:
        try:
            self.definition: StudyDefinition | None = load_study(definition_yaml)
        except StudyDefinitionError:
            self.definition = None
        self.task = self.definition.task if self.definition is not None else DEFAULT_TASK
        """The study's task, whose state and axes name the steps' and predictions' columns."""
        self._plans: dict[tuple[str, ...], list[PlanStep]] = {}

    def order(self, p: Any) -> tuple[str, ...] | None:
        """The participant's condition order: as stored, else the one of their seat."""
        if p.condition_order:
            return tuple(p.condition_order)
        return tuple(condition_order(self.definition, p.seat_index)) if self.definition else None

    def plan(self, p: Any) -> list[PlanStep] | None:
        key = self.order(p)
        if self.definition is None or key is None:
            return None
        if key not in self._plans:
            self._plans[key] = build_plan(self.definition, key)  # type: ignore[arg-type]
        return self._plans[key]

    def position(self, p: Any) -> tuple[PlanStep | None, float | None]:
        """The participant's current step and the share of their plan done before it (0 to 1)."""
        plan = self.plan(p)
        try:
            where = PlanPosition(p.phase, p.step_index)
            return (where.step(plan), where.fraction(plan)) if plan else (None, None)
        except KeyError:  # a position the plan does not have (the definition changed): unknown
            return None, None


def _of_study(p: Table, study_id: int) -> ColumnElement[bool]:
    """The study's participants, without the console's preview walks (a database before revision 0003 has none)."""
    clause = p.c.study_id == study_id
    return clause & not_(p.c.preview) if "preview" in p.c else clause


def _participants(conn: Connection, s: Schema, study: Row[Any], plans: Plans) -> tuple[pd.DataFrame, dict[int, Any]]:
    p, seat = s.participant, s.seat
    found = conn.execute(
        select(p, seat.c.cell)
        .outerjoin(seat, (seat.c.study_id == p.c.study_id) & (seat.c.seat_index == p.c.seat_index))
        .where(_of_study(p, study.id))
        .order_by(p.c.id)
    ).all()
    by_id = {r.id: plans.plan(r) for r in found}
    rows = []
    for r in found:
        order = plans.order(r)
        rows.append(
            {c: v for c, v in r._mapping.items() if c in _schema()["participants"]}
            | {"participant_id": r.id, "study_slug": study.slug}
            | {"condition_order": ",".join(order) if order else None, "progress": plans.position(r)[1]}
        )
    return _rows("participants", rows), by_id


def _trials(
    conn: Connection, s: Schema, study_id: int, plans: Mapping[int, Any]
) -> tuple[pd.DataFrame, dict[int, dict[str, Any]]]:
    trial, p = s.trial, s.participant
    n_steps = select(s.step.c.trial_id, func.count().label("n")).group_by(s.step.c.trial_id).subquery()
    found = conn.execute(
        select(trial, n_steps.c.n)
        .join(p, p.c.id == trial.c.participant_id)
        .outerjoin(n_steps, n_steps.c.trial_id == trial.c.id)
        .where(_of_study(p, study_id))
        .order_by(trial.c.participant_id, trial.c.plan_index)
    ).all()
    rows, placement = [], {}
    for t in found:
        plan = plans.get(t.participant_id)
        step = plan[t.plan_index] if plan and 0 <= t.plan_index < len(plan) else None
        step = step if step is not None and step.phase == t.kind else None  # the plan changed under the row
        # what every step and prediction of the trial repeats, to place it without a join
        where = placement[t.id] = {
            "participant_id": t.participant_id,
            "trial_kind": t.kind,
            "plan_index": t.plan_index,
            "trial_number": step.index if step else None,
            "block": t.block,
            "layout_index": step.source if step else None,
        }
        layout, ended = t.layout or {}, t.ended_at
        (sx, sy), (gx, gy) = (layout.get("start") or (None, None))[:2], layout.get("goal") or (None, None)
        rows.append(
            where
            | {c: getattr(t, c) for c in ("kind", "condition", "last_step", "outcome", "started_at", "ended_at")}
            | {"trial_id": t.id, "episode": layout.get("episode"), "n_steps": t.n or 0}
            | {"start_x": sx, "start_y": sy, "goal_x": gx, "goal_y": gy}
            | {"subgoals": json.dumps(layout["subgoals"]) if "subgoals" in layout else None}
            | {"duration_s": (ended - t.started_at).total_seconds() if ended else None}
            # the time steered, without the countdown and the outcome's pause (databases before 0002: absent)
            | {"steering_s": t._mapping.get("steering_s")}
        )
    return _rows("trials", rows), placement


def step_chunks(
    conn: Connection,
    study_id: int,
    trials: Mapping[int, Mapping[str, Any]],
    chunk_size: int = 20_000,
    task: str = DEFAULT_TASK,
) -> Iterator[pd.DataFrame]:
    """The ``steps`` table in chunks of at most ``chunk_size`` rows, ordered by trial and ``t`` (at least one chunk,
    empty when the study has no step, so its columns are always the task's).

    Args:
        conn: a connection, inside the transaction that read ``trials``.
        study_id: the study.
        trials: trial id -> its placement columns (``participant_id``, ``trial_kind``, ``plan_index``, ...).
        chunk_size: rows per chunk; the database streams them (a server-side cursor on PostgreSQL).
        task: the study's task, whose state and axes the columns are.
    """
    found = task_named(task)
    state, axes = found.state_names, found.axis_names
    s = Schema.of(conn)
    step, trial = s.step, s.trial
    plain = [c for c in step.columns if c.name not in ("id", "condition") and not isinstance(c.type, JSON)]
    vectors = [cast(c, Text).label(c.name) for c in step.columns if isinstance(c.type, JSON)]
    query = (
        select(*plain, *vectors, func.coalesce(step.c.condition, trial.c.condition).label("condition"))
        .join(trial, trial.c.id == step.c.trial_id)
        .join(s.participant, s.participant.c.id == trial.c.participant_id)
        .where(_of_study(s.participant, study_id))
        .order_by(step.c.trial_id, step.c.t)
        .execution_options(yield_per=chunk_size)
    )
    sent = False
    for part in conn.execute(query).mappings().partitions():
        data: dict[str, Any] = {c: [r[c] for r in part] for c in ("trial_id", "t", "sim_time", "at", "ood")}
        data |= {c: [r[c] for r in part] for c in ("ood_score", "condition")}
        for key in ("participant_id", "trial_kind", "plan_index", "trial_number", "block", "layout_index"):
            data[key] = [trials[r["trial_id"]][key] for r in part]
        data |= _expand(_json_column([r["state"] for r in part]), state)
        for name in ("user_action", "policy_action", "executed_action"):
            data |= _expand(_json_column([r[name] for r in part]), axes, f"{name}_")
        data |= _expand(_json_column([r["imagined_state"] for r in part]), state, "imagined_")
        data |= _expand(_json_column([r["next_state"] for r in part]), state, "next_")
        sent = True
        yield _frame("steps", data, task)
    if not sent:
        yield empty("steps", task)


def _one(vector: Sequence[float] | None, names: Sequence[str], prefix: str) -> dict[str, Any]:
    return {k: v[0] for k, v in _expand([vector], names, prefix).items()}


def _predictions(
    conn: Connection,
    s: Schema,
    study_id: int,
    placement: Mapping[int, Mapping[str, Any]],
    task: str = DEFAULT_TASK,
) -> pd.DataFrame:
    """Predictions, placed by their trial row: ``block`` is the trial's (empty: predictions come before any block).

    The condition's place in the participant's order is ``participants.condition_order``; the measures
    call it ``position``.
    """
    found = task_named(task)
    pr, p = s.prediction, s.participant
    query = select(pr).join(p, p.c.id == pr.c.participant_id).where(_of_study(p, study_id)).order_by(pr.c.id)
    rows = []
    for r in conn.execute(query):
        where = placement.get(r.trial_id, {}) if r.trial_id is not None else {}
        rows.append(
            {k: where.get(k) for k in ("plan_index", "trial_number", "layout_index", "block")}
            | {c: getattr(r, c) for c in ("participant_id", "trial_id", "condition", "steps_ahead", "error")}
            | {"prediction_id": r.id, "created_at": r.created_at}
            | _one(r.state_shown, found.state_names, "shown_")
            | _one(r.user_command, found.axis_names, "user_command_")
            | _one(r.clicked, PLANE, "clicked_")
            | _one(r.true_outcome, PLANE, "true_")
        )
    return _rows("predictions", rows, task)


def _answers(conn: Connection, s: Schema, study_id: int) -> pd.DataFrame:
    a, p = s.answer, s.participant
    query = select(a).join(p, p.c.id == a.c.participant_id).where(_of_study(p, study_id)).order_by(a.c.id)
    rows = []
    for r in conn.execute(query):
        name, _, block = r.questionnaire.partition(":")  # "after_block:1" or "final"
        rows.append(
            {c: v for c, v in r._mapping.items() if c in _schema()["answers"]}
            | {"answer_id": r.id, "questionnaire": name, "block": int(block) if block.isdigit() else None}
        )
    return _rows("answers", rows)


def _events(conn: Connection, s: Schema, study_id: int) -> pd.DataFrame:
    e, p = s.event, s.participant
    mine = select(p.c.id).where(_of_study(p, study_id))
    query = select(e).where(e.c.participant_id.in_(mine) | e.c.participant_id.is_(None)).order_by(e.c.at, e.c.id)
    rows = []
    for r in conn.execute(query):
        # withdrawals are anonymous (the participant is gone) and name the study in their detail
        if r.participant_id is None and (r.detail or {}).get("study_id") != study_id:
            continue  # a server event, or another study's withdrawal
        rows.append(
            {c: getattr(r, c) for c in ("participant_id", "kind", "client_id", "at")}
            | {"event_id": r.id, "detail": json.dumps(r.detail, sort_keys=True) if r.detail else None}
        )
    return _rows("events", rows)


def frames(
    conn: Connection, study_id: int, chunk_size: int = 20_000
) -> dict[str, pd.DataFrame | Iterator[pd.DataFrame]]:
    """Every table of the study; ``steps`` (listed last) as a lazy iterator of chunks, for streaming.

    Raises:
        LookupError: there is no study ``study_id``.
    """
    s, study = Schema.of(conn), _study(conn, study_id)
    known = Plans(study.definition_yaml)
    participants, plans = _participants(conn, s, study, known)
    trials, placement = _trials(conn, s, study.id, plans)
    return {
        "participants": participants,
        "trials": trials,
        "predictions": _predictions(conn, s, study.id, placement, known.task),
        "answers": _answers(conn, s, study.id),
        "events": _events(conn, s, study.id),
        "steps": step_chunks(conn, study.id, placement, chunk_size, known.task),  # last: it streams while written
    }


def tables(conn: Connection, study_id: int) -> dict[str, pd.DataFrame]:
    """Every tidy table of the study, in memory, keyed by the names in :data:`TABLES` (in that order).

    Raises:
        LookupError: there is no study ``study_id``.
    """
    out: dict[str, pd.DataFrame] = {}
    for name, table in frames(conn, study_id, 50_000).items():
        chunks = [table] if isinstance(table, pd.DataFrame) else list(table)
        out[name] = pd.concat(chunks, ignore_index=True) if chunks else empty(name)  # the steps always have one
    return {name: out[name] for name in TABLES}
