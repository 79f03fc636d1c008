"""Background writer of step records: the 20 Hz control loops submit, one thread writes batches.

`submit` only appends to an in-memory queue under a lock, so a control loop never waits on the database. The thread
writes one executemany INSERT per batch, in one transaction, as soon as `batch_size` steps wait or the oldest has
waited `flush_interval` seconds. While the database is down it keeps the rows and retries with backoff, reporting
each failure; a row the database refuses on its own (foreign key, duplicate `(trial_id, t)`) is isolated by
splitting the batch, then reported and kept in `rejected`. Nothing is dropped silently.

Example:
    >>> with RecordWriter(engine, flush_interval=0.25) as writer:
    ...     writer.submit({"trial_id": 1, "t": 0, "sim_time": 0.0, "state": [0, 0], "executed_action": [1, 0]})
    ...     writer.flush()  # durable from here on
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any, cast

from sqlalchemy import JSON, Engine, Table, bindparam, insert, or_, update
from sqlalchemy.exc import DataError, DBAPIError, DisconnectionError, IntegrityError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from server.db.engine import SQLITE_BEGIN_OPTION
from server.db.models import Step, Trial, utcnow

__all__ = [
    "STEP_FIELDS",
    "RecordWriter",
    "StepRecord",
    "WriterClosedError",
    "WriterError",
    "WriterOverflowError",
    "WriterStats",
]

log = logging.getLogger(__name__)

_STEP = cast(Table, Step.__table__)
_TRIAL = cast(Table, Trial.__table__)
STEP_FIELDS: tuple[str, ...] = tuple(c.name for c in _STEP.columns if c.name != "id")
"""Keys a step record may carry (the `step` columns without `id`)."""
_FIELD_SET = frozenset(STEP_FIELDS)
_REQUIRED = ("trial_id", "t", "sim_time", "state", "executed_action")
_JSON_FIELDS = tuple(c.name for c in _STEP.columns if isinstance(c.type, JSON))
_INSERT = insert(_STEP)
_LAST_STEP = (
    update(_TRIAL)
    .where(
        _TRIAL.c.id == bindparam("b_trial"), or_(_TRIAL.c.last_step.is_(None), _TRIAL.c.last_step < bindparam("b_t"))
    )
    .values(last_step=bindparam("b_t"))
)


@dataclasses.dataclass(slots=True)
class StepRecord:
    """One step as the trial loop produces it; any dataclass or mapping with these field names works too."""

    trial_id: int
    t: int
    sim_time: float
    state: Any
    executed_action: Any
    user_action: Any = None
    policy_action: Any = None
    condition: str | None = None
    ood: bool = False
    ood_score: float | None = None
    imagined_state: Any = None
    next_state: Any = None
    at: dt.datetime | None = None
    """Wall-clock time of the step; None stamps the time of `submit`."""


@dataclasses.dataclass(slots=True)
class WriterStats:
    """The writer's counters; `RecordWriter.stats()` returns a copy taken under its lock."""

    submitted: int = 0
    written: int = 0
    rejected: int = 0
    pending: int = 0
    """Submitted but not yet written or rejected."""
    batches: int = 0
    """Committed batch transactions."""
    retries: int = 0
    """Failed attempts while the database was unavailable."""
    overflows: int = 0
    """Submits refused because the queue was full."""
    max_batch_rows: int = 0
    max_batch_seconds: float = 0.0
    """Longest batch transaction."""
    max_latency_seconds: float = 0.0
    """Longest time from submit to commit, over all rows written."""
    healthy: bool = True
    """False from a failed write until the next successful one."""
    last_error: str | None = None


class WriterError(RuntimeError):
    """The writer cannot accept or persist records."""


class WriterClosedError(WriterError):
    """`submit` after `close`."""


class WriterOverflowError(WriterError):
    """The in-memory queue is full (the database has been unavailable for a while); the record was not taken."""


_Item = tuple[float, dt.datetime, dict[str, Any]]  # (monotonic submit time, wall-clock submit time, record)


class RecordWriter:
    """Buffers step records and writes them in batches on a background thread.

    Args:
        engine: Engine of the study database (from `server.db.engine.make_engine`).
        flush_interval: Longest time in seconds a submitted record waits before its batch is written.
        batch_size: Write as soon as this many records wait; also the largest batch.
        max_pending: Records held in memory at most; beyond that `submit` raises `WriterOverflowError`.
        on_error: Called from the writer thread with each failure (transient or rejected row) and the stats.
        track_last_step: Also raise `trial.last_step` to the highest `t` written, in the same transaction.
        max_backoff: Cap in seconds on the wait between retries while the database is down.
    """

    def __init__(
        self,
        engine: Engine,
        *,
        flush_interval: float = 0.25,
        batch_size: int = 500,
        max_pending: int = 200_000,
        on_error: Callable[[BaseException, WriterStats], None] | None = None,
        track_last_step: bool = True,
        max_backoff: float = 5.0,
    ) -> None:
        if flush_interval <= 0 or batch_size < 1 or max_pending < 1:
            raise ValueError("flush_interval must be > 0, batch_size and max_pending >= 1")
        self._engine = engine
        self._interval = flush_interval
        self._batch_size = batch_size
        self._max_pending = max_pending
        self._on_error = on_error
        self._track_last_step = track_last_step
        self._max_backoff = max_backoff
        self._cond = threading.Condition(threading.Lock())
        self._pending: deque[_Item] = deque()
        self._rejected: deque[tuple[dict[str, Any], str]] = deque(maxlen=10_000)
        self._c = WriterStats()
        self._done = self._in_flight = self._flush_target = 0
        self._closing = False
        self._fatal: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="ioda-record-writer", daemon=True)
        self._thread.start()

    # -- producer side -------------------------------------------------------------------------------------------

    def submit(self, record: Mapping[str, Any] | Any) -> None:
        """Queue one step record (a mapping or dataclass with `STEP_FIELDS` names); never waits on the database.

        The record is copied, so the caller may reuse its dict; values must not be mutated in place afterwards.

        Raises:
            ValueError: unknown fields, or a required field (`trial_id`, `t`, `sim_time`, `state`,
                `executed_action`) missing.
            WriterOverflowError: `max_pending` records are already waiting.
            WriterClosedError: the writer was closed.
        """
        if isinstance(record, Mapping):
            data = dict(record)
        elif dataclasses.is_dataclass(record) and not isinstance(record, type):
            data = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}
        else:
            raise TypeError(f"a step record must be a mapping or a dataclass, not {type(record).__name__}")
        if not data.keys() <= _FIELD_SET:
            raise ValueError(f"unknown step fields: {sorted(data.keys() - _FIELD_SET)}")
        missing = [name for name in _REQUIRED if data.get(name) is None]
        if missing:
            raise ValueError(f"step record lacks required fields: {missing}")
        item = (time.monotonic(), utcnow(), data)
        with self._cond:
            if self._closing:
                raise WriterClosedError("the record writer is closed")
            if self._fatal is not None:
                raise WriterError(f"the record writer thread died: {self._fatal!r}")
            if len(self._pending) + self._in_flight >= self._max_pending:
                self._c.overflows += 1
                raise WriterOverflowError(
                    f"{self._max_pending} step records are waiting for the database (last error: {self._c.last_error})"
                )
            self._pending.append(item)
            self._c.submitted += 1
            if len(self._pending) == self._batch_size or len(self._pending) == 1:
                self._cond.notify_all()

    def flush(self, timeout: float | None = None) -> None:
        """Block until every record submitted before this call is committed (or rejected and reported).

        Raises:
            TimeoutError: not all of them were written within `timeout` seconds (they stay queued).
            WriterError: the writer thread died.
        """
        if threading.current_thread() is self._thread:
            raise RuntimeError("flush() called from the writer thread (e.g. in on_error) would deadlock")
        with self._cond:
            target = self._c.submitted
            self._flush_target = max(self._flush_target, target)
            self._cond.notify_all()
            done = self._cond.wait_for(lambda: self._done >= target or self._fatal is not None, timeout)
            if self._fatal is not None:
                raise WriterError(f"the record writer thread died: {self._fatal!r}")
            if not done:
                raise TimeoutError(
                    f"{target - self._done} step records not yet written after {timeout} s "
                    f"(last error: {self._c.last_error})"
                )

    def close(self, timeout: float | None = None) -> None:
        """Write everything still queued, then stop the thread. Idempotent.

        Raises:
            TimeoutError: the queue did not drain within `timeout` seconds (the thread keeps trying).
        """
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise TimeoutError(
                f"{self.stats().pending} step records still unwritten (last error: {self._c.last_error})"
            )
        if self._fatal is not None and self.stats().pending:
            raise WriterError(f"the record writer thread died with {self.stats().pending} records unwritten")

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def stats(self) -> WriterStats:
        """Return a consistent snapshot of the counters."""
        with self._cond:
            return dataclasses.replace(self._c, pending=self._c.submitted - self._done)

    @property
    def rejected(self) -> list[tuple[dict[str, Any], str]]:
        """The rows the database refused (up to the last 10 000), each with the reason."""
        with self._cond:
            return list(self._rejected)

    # -- writer thread -------------------------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while (batch := self._next_batch()) is not None:
                self._process(batch)
        except BaseException as exc:  # a bug here must not leave flush() waiting forever
            log.exception("record writer thread died")
            with self._cond:
                self._fatal = exc
                self._cond.notify_all()

    def _next_batch(self) -> list[_Item] | None:
        with self._cond:
            while True:
                n = len(self._pending)
                if n == 0:
                    if self._closing:
                        return None
                    self._cond.wait()
                    continue
                if n >= self._batch_size or self._closing or self._flush_target > self._done:
                    break
                wait = self._pending[0][0] + self._interval - time.monotonic()
                if wait <= 0:
                    break
                self._cond.wait(wait)
            batch = [self._pending.popleft() for _ in range(min(n, self._batch_size))]
            self._in_flight = len(batch)
            return batch

    def _process(self, batch: list[_Item]) -> None:
        rows: list[dict[str, Any]] = []
        for _, wall, record in batch:
            try:
                rows.append(_to_row(record, wall))
            except (TypeError, ValueError) as exc:
                self._reject(record, exc)
        written = self._write_resilient(rows) if rows else 0
        latency = time.monotonic() - batch[0][0]
        with self._cond:
            self._done += len(batch)
            self._in_flight = 0
            self._c.written += written
            if written:
                self._c.max_latency_seconds = max(self._c.max_latency_seconds, latency)
            self._cond.notify_all()

    def _write_resilient(self, rows: list[dict[str, Any]]) -> int:
        attempt = 0
        while True:
            try:
                started = time.perf_counter()
                self._write(rows)
            except (IntegrityError, DataError) as exc:
                return self._split(rows, exc)
            except (DBAPIError, DisconnectionError, PoolTimeoutError) as exc:
                # Connection lost, locked, or schema missing: the rows are fine, wait for the database.
                attempt += 1
                self._report(exc, f"database write failed (attempt {attempt}, retrying)", transient=True)
                time.sleep(min(self._max_backoff, 0.05 * 2 ** min(attempt - 1, 10)))
            except Exception as exc:  # bind-time errors (e.g. a naive datetime) belong to single rows
                return self._split(rows, exc)
            else:
                elapsed = time.perf_counter() - started
                with self._cond:
                    self._c.batches += 1
                    self._c.healthy = True
                    self._c.max_batch_rows = max(self._c.max_batch_rows, len(rows))
                    self._c.max_batch_seconds = max(self._c.max_batch_seconds, elapsed)
                return len(rows)

    def _split(self, rows: list[dict[str, Any]], exc: Exception) -> int:
        if len(rows) == 1:
            self._reject(rows[0], exc)
            return 0
        middle = len(rows) // 2
        return self._write_resilient(rows[:middle]) + self._write_resilient(rows[middle:])

    def _write(self, rows: list[dict[str, Any]]) -> None:
        with self._engine.connect() as conn:
            conn.execution_options(**{SQLITE_BEGIN_OPTION: "IMMEDIATE"})
            with conn.begin():
                conn.execute(_INSERT, rows)
                if self._track_last_step:
                    latest: dict[int, int] = {}
                    for row in rows:
                        latest[row["trial_id"]] = max(latest.get(row["trial_id"], row["t"]), row["t"])
                    conn.execute(_LAST_STEP, [{"b_trial": trial, "b_t": t} for trial, t in latest.items()])

    def _reject(self, row: dict[str, Any], exc: BaseException) -> None:
        reason = _one_line(exc)
        with self._cond:
            self._c.rejected += 1
            self._rejected.append((row, reason))
        self._report(exc, f"step trial_id={row.get('trial_id')} t={row.get('t')} rejected: {reason}", transient=False)

    def _report(self, exc: BaseException, message: str, *, transient: bool) -> None:
        with self._cond:
            self._c.last_error = _one_line(exc)
            if transient:
                self._c.retries += 1
                self._c.healthy = False
            pending = self._c.submitted - self._done
        (log.warning if transient else log.error)("%s (%d pending)", message, pending)
        if self._on_error is not None:
            try:
                self._on_error(exc, self.stats())
            except Exception:
                log.exception("on_error callback failed")


def _one_line(exc: BaseException) -> str:
    text = str(getattr(exc, "orig", None) or exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


def _to_row(record: dict[str, Any], wall: dt.datetime) -> dict[str, Any]:
    """Complete a record to every column, with plain JSON values (numpy arrays become lists)."""
    row: dict[str, Any] = {name: record.get(name) for name in STEP_FIELDS}
    row["trial_id"] = int(row["trial_id"])
    row["t"] = int(row["t"])
    row["sim_time"] = float(row["sim_time"])
    row["ood"] = bool(row["ood"]) if row["ood"] is not None else False
    if row["ood_score"] is not None:
        row["ood_score"] = float(row["ood_score"])
    if row["at"] is None:
        row["at"] = wall
    for name in _JSON_FIELDS:
        row[name] = _plain(row[name])
    return row


def _plain(value: Any) -> Any:
    """Make a value JSON-safe on both backends: lists for arrays, None for NaN/inf (PostgreSQL's json refuses NaN)."""
    if value is None or isinstance(value, (str, bool, int)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars, without importing numpy
    if tolist is not None:
        return _plain(tolist())
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    raise TypeError(f"cannot store {type(value).__name__} as JSON")
