"""Tidy tables of one study, read from the database, and the export zip of them as CSV and Parquet.

One row per participant, trial, step, prediction, answer and event; vectors are expanded to one
column per component (``x, y, goal_x, goal_y`` for a state, ``<name>_x, <name>_y`` for an action),
timestamps are UTC. The analysis package reads the same shapes, from the zip or from :func:`tables`.

Example:
    >>> with platform.sessions() as s:
    ...     snapshot(s)
    ...     frames = tables(s, study_id)
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import itertools
import json
import platform as pyplatform
import shutil
import tempfile
import zipfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import IO, Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from sqlalchemy import JSON, Text, cast, func, select
from sqlalchemy.orm import Session

from policies.partition import AXES
from server.db.models import Answer, Event, Participant, Prediction, Seat, Step, Study, Trial
from study.definition import StudyDefinition, StudyDefinitionError, load_study
from study.design import condition_order
from study.plan import PlanPosition, PlanStep, build_plan

__all__ = ["COLUMNS", "TABLES", "Plans", "export_study", "snapshot", "step_chunks", "tables", "write_zip"]

STATE = ("x", "y", "goal_x", "goal_y")
"""Names of the state's components (the task's layout ``[robot x, robot y, goal x, goal y]``)."""
TABLES = ("participants", "trials", "steps", "predictions", "answers", "events")
# the header is written by hand; timestamps come out as "2025-01-31 12:00:00.123456Z"
_CSV = pacsv.WriteOptions(include_header=False, quoting_style="needed")


def _vec(prefix: str, names: Sequence[str] = AXES) -> str:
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


# Table -> column -> kind; the kinds fix the dtypes, so every chunk of a table has the same Parquet schema.
_SCHEMA: dict[str, dict[str, str]] = {
    "participants": _spec(
        "participant_id:int seat_index cell study_slug:str condition_order status phase step_index:int"
        " progress:float prolific_pid:str prolific_study_id prolific_session_id created_at:time last_seen_at"
        " completed_at"
    ),
    "trials": _spec(
        "trial_id:int participant_id plan_index trial_number kind:str condition block:int layout_index episode"
        " start_x:float start_y goal_x goal_y subgoals:str n_steps:int last_step outcome:str started_at:time"
        " ended_at duration_s:float"
    ),
    "steps": _spec(
        "participant_id:int trial_id trial_kind:str plan_index:int trial_number block layout_index condition:str"
        f" t:int sim_time:float at:time :float {_vec('', STATE)} {_vec('user_action_')} {_vec('policy_action_')}"
        f" {_vec('executed_action_')} ood:bool ood_score:float {_vec('imagined_', STATE)} {_vec('next_', STATE)}"
    ),
    "predictions": _spec(
        "prediction_id:int participant_id trial_id plan_index trial_number layout_index condition:str"
        f" :float {_vec('shown_', STATE)} {_vec('user_command_')} steps_ahead:int :float {_vec('clicked_')}"
        f" {_vec('true_')} error created_at:time"
    ),
    "answers": _spec(
        "answer_id:int participant_id questionnaire:str block:int condition:str item_id value_number:float"
        " value_text:str created_at:time"
    ),
    "events": _spec("event_id:int participant_id kind:str client_id detail at:time"),
}
COLUMNS: dict[str, tuple[str, ...]] = {name: tuple(cols) for name, cols in _SCHEMA.items()}
"""The columns of each table, in order."""
_DTYPES = {"int": "Int64", "float": "float64", "str": pd.StringDtype(), "bool": "boolean"}


def snapshot(session: Session) -> None:
    """Start a read transaction that sees one consistent state of every table.

    SQLite's WAL read transactions are snapshots already; PostgreSQL's default (read committed)
    would let steps written between two SELECTs appear for trials the export has not listed.
    """
    if session.get_bind().dialect.name == "postgresql":
        session.connection(execution_options={"isolation_level": "REPEATABLE READ"})


def _frame(table: str, data: Mapping[str, Any]) -> pd.DataFrame:
    out: dict[str, Any] = {}
    for col, kind in _SCHEMA[table].items():
        values = data[col]
        if kind == "float" and isinstance(values, np.ndarray):
            out[col] = values  # expanded vectors: already float64
        elif kind == "time":
            out[col] = pd.to_datetime(pd.Series(values, dtype=object), utc=True).astype("datetime64[us, UTC]")
        else:
            out[col] = pd.Series(values, dtype=object).astype(_DTYPES[kind])
    return pd.DataFrame(out, columns=list(_SCHEMA[table]))


def _rows(table: str, rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    return _frame(table, {col: [r[col] for r in rows] for col in _SCHEMA[table]})


def _empty(table: str) -> pd.DataFrame:
    return _rows(table, [])


def _expand(values: Sequence[Sequence[float] | None], names: Sequence[str], prefix: str = "") -> dict[str, Any]:
    """A column of vectors (or None) as one float column per component, NaN where missing."""
    blank = [np.nan] * len(names)
    try:  # the common case: every vector has all its components
        arr = np.array([blank if v is None else v for v in values], dtype=float).reshape(len(values), len(names))
    except ValueError:
        arr = np.full((len(values), len(names)), np.nan)
        for i, v in enumerate(values):
            if v is not None:
                if len(v) > len(names):  # a task with a longer state needs its own column names here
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
    version no longer reads gives ``None`` for all of it rather than failing the export.
    """

    def __init__(self, definition_yaml: str) -> None:
        try:
            self.definition: StudyDefinition | None = load_study(definition_yaml)
        except StudyDefinitionError:
            self.definition = None
        self._plans: dict[tuple[str, ...], list[PlanStep]] = {}

    def order(self, p: Participant) -> tuple[str, ...] | None:
        """The participant's condition order: as stored, else the one of their seat."""
        if p.condition_order:
            return tuple(p.condition_order)
        return tuple(condition_order(self.definition, p.seat_index)) if self.definition else None

    def plan(self, p: Participant) -> list[PlanStep] | None:
        key = self.order(p)
        if self.definition is None or key is None:
            return None
        if key not in self._plans:
            self._plans[key] = build_plan(self.definition, key)  # type: ignore[arg-type]
        return self._plans[key]

    def position(self, p: Participant) -> tuple[PlanStep | None, float | None]:
        """The participant's current step and the share of their plan done before it (0 to 1)."""
        plan = self.plan(p)
        try:
            where = PlanPosition(p.phase, p.step_index)  # type: ignore[arg-type]
            return (where.step(plan), where.fraction(plan)) if plan else (None, None)
        except KeyError:  # a position the plan does not have (the definition changed): unknown
            return None, None


def _participants(session: Session, study: Study, plans: Plans) -> tuple[pd.DataFrame, dict[int, Any]]:
    found = session.execute(
        select(Participant, Seat.cell)
        .outerjoin(Seat, (Seat.study_id == Participant.study_id) & (Seat.seat_index == Participant.seat_index))
        .where(Participant.study_id == study.id)
        .order_by(Participant.id)
    ).all()
    by_id = {p.id: plans.plan(p) for p, _ in found}
    rows = []
    for p, cell in found:
        order = plans.order(p)
        rows.append(
            {c: getattr(p, c) for c in _SCHEMA["participants"] if hasattr(Participant, c)}
            | {"participant_id": p.id, "study_slug": study.slug, "cell": cell}
            | {"condition_order": ",".join(order) if order else None, "progress": plans.position(p)[1]}
        )
    return _rows("participants", rows), by_id


def _trials(session: Session, study_id: int, plans: dict[int, Any]) -> tuple[pd.DataFrame, dict[int, dict[str, Any]]]:
    n_steps = select(Step.trial_id, func.count().label("n")).group_by(Step.trial_id).subquery()
    found = session.execute(
        select(Trial, n_steps.c.n)
        .join(Participant)
        .outerjoin(n_steps, n_steps.c.trial_id == Trial.id)
        .where(Participant.study_id == study_id)
        .order_by(Trial.participant_id, Trial.plan_index)
    ).all()
    rows, placement = [], {}
    for trial, n in found:
        plan = plans.get(trial.participant_id)
        step = plan[trial.plan_index] if plan and 0 <= trial.plan_index < len(plan) else None
        step = step if step is not None and step.phase == trial.kind else None  # the plan changed under the row
        # what every step and prediction of the trial repeats, to place it without a join
        where = placement[trial.id] = {
            "participant_id": trial.participant_id,
            "trial_kind": trial.kind,
            "plan_index": trial.plan_index,
            "trial_number": step.index if step else None,
            "block": trial.block,
            "layout_index": step.source if step else None,
        }
        layout, ended = trial.layout or {}, trial.ended_at
        (sx, sy), (gx, gy) = layout.get("start") or (None, None), layout.get("goal") or (None, None)
        rows.append(
            where
            | {c: getattr(trial, c) for c in ("kind", "condition", "last_step", "outcome", "started_at", "ended_at")}
            | {"trial_id": trial.id, "episode": layout.get("episode"), "n_steps": n or 0}
            | {"start_x": sx, "start_y": sy, "goal_x": gx, "goal_y": gy}
            | {"subgoals": json.dumps(layout["subgoals"]) if "subgoals" in layout else None}
            | {"duration_s": (ended - trial.started_at).total_seconds() if ended else None}
        )
    return _rows("trials", rows), placement


def step_chunks(
    session: Session, study_id: int, trials: Mapping[int, Mapping[str, Any]], chunk_size: int = 20_000
) -> Iterator[pd.DataFrame]:
    """The ``steps`` table in chunks of at most ``chunk_size`` rows, ordered by trial and ``t``.

    Args:
        session: a session, inside the transaction that read ``trials``.
        study_id: the study.
        trials: trial id -> its placement columns (``participant_id``, ``trial_kind``, ``plan_index``, ...).
        chunk_size: rows per chunk; the database streams them (a server-side cursor on PostgreSQL).
    """
    plain = [c for c in Step.__table__.columns if c.name not in ("id", "condition") and not isinstance(c.type, JSON)]
    vectors = [cast(c, Text).label(c.name) for c in Step.__table__.columns if isinstance(c.type, JSON)]
    query = (
        select(*plain, *vectors, func.coalesce(Step.condition, Trial.condition).label("condition"))
        .join(Trial, Trial.id == Step.trial_id)
        .join(Participant, Participant.id == Trial.participant_id)
        .where(Participant.study_id == study_id)
        .order_by(Step.trial_id, Step.t)
        .execution_options(yield_per=chunk_size)
    )
    for part in session.connection().execute(query).mappings().partitions():  # Core: no ORM row overhead
        data: dict[str, Any] = {c: [r[c] for r in part] for c in ("trial_id", "t", "sim_time", "at", "ood")}
        data |= {c: [r[c] for r in part] for c in ("ood_score", "condition")}
        for key in ("participant_id", "trial_kind", "plan_index", "trial_number", "block", "layout_index"):
            data[key] = [trials[r["trial_id"]][key] for r in part]
        data |= _expand(_json_column([r["state"] for r in part]), STATE)
        for name in ("user_action", "policy_action", "executed_action"):
            data |= _expand(_json_column([r[name] for r in part]), AXES, f"{name}_")
        data |= _expand(_json_column([r["imagined_state"] for r in part]), STATE, "imagined_")
        data |= _expand(_json_column([r["next_state"] for r in part]), STATE, "next_")
        yield _frame("steps", data)


def _one(vector: Sequence[float] | None, names: Sequence[str], prefix: str) -> dict[str, Any]:
    return {k: v[0] for k, v in _expand([vector], names, prefix).items()}


def _predictions(session: Session, study_id: int, placement: Mapping[int, Mapping[str, Any]]) -> pd.DataFrame:
    query = select(Prediction).join(Participant).where(Participant.study_id == study_id).order_by(Prediction.id)
    rows = []
    for p in session.scalars(query):
        where = placement.get(p.trial_id, {}) if p.trial_id is not None else {}
        rows.append(
            {k: where.get(k) for k in ("plan_index", "trial_number", "layout_index")}
            | {c: getattr(p, c) for c in ("participant_id", "trial_id", "condition", "steps_ahead", "error")}
            | {"prediction_id": p.id, "created_at": p.created_at}
            | _one(p.state_shown, STATE, "shown_")
            | _one(p.user_command, AXES, "user_command_")
            | _one(p.clicked, AXES, "clicked_")
            | _one(p.true_outcome, AXES, "true_")
        )
    return _rows("predictions", rows)


def _answers(session: Session, study_id: int) -> pd.DataFrame:
    query = select(Answer).join(Participant).where(Participant.study_id == study_id).order_by(Answer.id)
    rows = []
    for a in session.scalars(query):
        name, _, block = a.questionnaire.partition(":")  # "after_block:1" or "final"
        rows.append(
            {c: getattr(a, c) for c in _SCHEMA["answers"] if hasattr(Answer, c)}
            | {"answer_id": a.id, "questionnaire": name, "block": int(block) if block.isdigit() else None}
        )
    return _rows("answers", rows)


def _events(session: Session, study_id: int) -> pd.DataFrame:
    mine = select(Participant.id).where(Participant.study_id == study_id)
    nobody = Event.participant_id.is_(None)
    query = select(Event).where(Event.participant_id.in_(mine) | nobody).order_by(Event.at, Event.id)
    rows = []
    for e in session.scalars(query):
        # withdrawals are anonymous (the participant is gone) and name the study in their detail
        if e.participant_id is None and (e.detail or {}).get("study_id") != study_id:
            continue  # a server event, or another study's withdrawal
        rows.append(
            {c: getattr(e, c) for c in ("participant_id", "kind", "client_id", "at")}
            | {"event_id": e.id, "detail": json.dumps(e.detail, sort_keys=True) if e.detail else None}
        )
    return _rows("events", rows)


def _tables(session: Session, study: Study, chunk_size: int) -> dict[str, pd.DataFrame | Iterator[pd.DataFrame]]:
    participants, plans = _participants(session, study, Plans(study.definition_yaml))
    trials, placement = _trials(session, study.id, plans)
    return {
        "participants": participants,
        "trials": trials,
        "predictions": _predictions(session, study.id, placement),
        "answers": _answers(session, study.id),
        "events": _events(session, study.id),
        "steps": step_chunks(session, study.id, placement, chunk_size),  # last: it streams while being written
    }


def tables(session: Session, study_id: int) -> dict[str, pd.DataFrame]:
    """Every tidy table of the study, in memory, keyed by the names in :data:`TABLES`.

    Raises:
        LookupError: there is no study ``study_id``.
    """
    study = session.get(Study, study_id)
    if study is None:
        raise LookupError(f"no study with id {study_id}")
    out: dict[str, pd.DataFrame] = {}
    for name, table in _tables(session, study, 50_000).items():
        chunks = [table] if isinstance(table, pd.DataFrame) else list(table)
        out[name] = pd.concat(chunks, ignore_index=True) if chunks else _empty(name)
    return {name: out[name] for name in TABLES}


def write_zip(
    tables: Mapping[str, pd.DataFrame | Iterable[pd.DataFrame]],
    fileobj: IO[bytes],
    extra_files: Mapping[str, str | bytes] | None = None,
    *,
    manifest: Mapping[str, Any] | None = None,
) -> dict[str, int]:
    """Write each table as ``<name>.csv`` and ``<name>.parquet`` into a zip, plus ``extra_files``.

    A table may be one DataFrame or an iterable of chunks with the same columns. With ``manifest``, a
    ``manifest.json`` is written last, with the row counts and columns added to it.

    Returns:
        Table name -> rows written.
    """
    counts: dict[str, int] = {}
    columns: dict[str, list[str]] = {}
    with zipfile.ZipFile(fileobj, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, table in tables.items():
            chunks = iter([table] if isinstance(table, pd.DataFrame) else table)
            first = next(chunks, None)
            if first is None:
                first = _empty(name)
            schema = pa.Schema.from_pandas(first, preserve_index=False)
            counts[name], columns[name] = 0, list(first.columns)
            # Parquet needs a seekable file, a zip entry is a stream: spool it, then copy it in.
            with tempfile.SpooledTemporaryFile(max_size=64 << 20) as spool:
                with zf.open(f"{name}.csv", "w", force_zip64=True) as raw, pq.ParquetWriter(spool, schema) as parquet:
                    raw.write((",".join(first.columns) + "\n").encode())  # arrow's own header quotes every name
                    with pacsv.CSVWriter(raw, schema, write_options=_CSV) as csv:
                        for chunk in itertools.chain([first], chunks):
                            arrow = pa.Table.from_pandas(chunk, schema=schema, preserve_index=False)
                            csv.write_table(arrow)
                            parquet.write_table(arrow)
                            counts[name] += len(chunk)
                spool.seek(0)
                with zf.open(f"{name}.parquet", "w", force_zip64=True) as out:
                    shutil.copyfileobj(spool, out, 1 << 20)
        for path, content in (extra_files or {}).items():
            zf.writestr(path, content)
        if manifest is not None:
            body = {**manifest, "row_counts": counts, "columns": columns}
            zf.writestr("manifest.json", json.dumps(body, indent=2, default=str))
    return counts


def versions() -> dict[str, str]:
    """Versions of the software that produced an export."""
    out = {"python": pyplatform.python_version()}
    for dist in ("ioda-study", "numpy", "pandas", "pyarrow", "sqlalchemy", "pydantic", "fastapi"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


def export_study(session: Session, study_id: int, fileobj: IO[bytes], *, chunk_size: int = 20_000) -> dict[str, int]:
    """Write the study's export zip (tables, ``study.yaml``, ``manifest.json``) to ``fileobj``.

    Call :func:`snapshot` on a fresh session first, so the tables agree with one another.

    Returns:
        Table name -> rows written.
    """
    study = session.get(Study, study_id)
    if study is None:
        raise LookupError(f"no study with id {study_id}")
    manifest = {
        "exported_at": dt.datetime.now(dt.UTC).isoformat(),
        "study": {"slug": study.slug, "title": study.title, "sha256": study.definition_sha256},
        "database": session.get_bind().dialect.name,
        "software": versions(),
        "units": "metres on the task plane; times in UTC; sim_time in seconds from the trial's start",
        "state_components": list(STATE),
        "action_axes": list(AXES),
    }
    frames = _tables(session, study, chunk_size)
    ordered = {name: frames[name] for name in TABLES}
    return write_zip(ordered, fileobj, {"study.yaml": study.definition_yaml}, manifest=manifest)
