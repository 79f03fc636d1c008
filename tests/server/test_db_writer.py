"""RecordWriter: batched, durable on flush and close, retrying while the database is down, never dropping rows."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import Engine, event, func, select
from sqlalchemy.exc import OperationalError

from server.db.engine import make_engine
from server.db.models import Step, Trial
from server.db.writer import RecordWriter, StepRecord, WriterClosedError, WriterOverflowError, WriterStats


def _step(trial_id: int, t: int, **extra: Any) -> dict[str, Any]:
    return {
        "trial_id": trial_id,
        "t": t,
        "sim_time": t * 0.05,
        "state": [t, -t],
        "executed_action": [1.0, 0.5],
        **extra,
    }


def _count(engine: Engine) -> int:
    with engine.connect() as conn:
        return conn.scalar(select(func.count()).select_from(Step)) or 0


def _wait_for(predicate: Any, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def statements(engine: Engine) -> Iterator[dict[str, int]]:
    """Count INSERT INTO step executions (and how many were executemany) and commits on the engine."""
    seen = {"inserts": 0, "executemany": 0, "commits": 0}

    def on_execute(conn: Any, cursor: Any, statement: str, params: Any, context: Any, executemany: bool) -> None:
        if statement.lstrip().upper().startswith("INSERT INTO STEP"):
            seen["inserts"] += 1
            seen["executemany"] += int(executemany)

    def on_commit(conn: Any) -> None:
        seen["commits"] += 1

    event.listen(engine, "before_cursor_execute", on_execute)
    event.listen(engine, "commit", on_commit)
    yield seen
    event.remove(engine, "before_cursor_execute", on_execute)
    event.remove(engine, "commit", on_commit)


def test_many_submits_make_few_transactions(engine: Engine, trial_ids: list[int], statements: dict[str, int]) -> None:
    writer = RecordWriter(engine, flush_interval=30.0, batch_size=100)
    for t in range(1000):
        writer.submit(_step(trial_ids[t % 2], t // 2))
    writer.flush(timeout=30)
    stats = writer.stats()
    writer.close()
    assert _count(engine) == 1000
    assert stats.written == 1000 and stats.pending == 0 and stats.rejected == 0
    assert stats.batches == 10 and stats.max_batch_rows == 100
    assert statements["inserts"] == 10 and statements["executemany"] == 10  # one executemany per batch
    assert statements["commits"] == 10
    assert stats.max_batch_seconds > 0 and stats.max_latency_seconds >= stats.max_batch_seconds


def test_rows_are_written_within_the_flush_interval(engine: Engine, trial_ids: list[int]) -> None:
    with RecordWriter(engine, flush_interval=0.05, batch_size=10_000) as writer:
        for t in range(5):
            writer.submit(_step(trial_ids[0], t))
        assert _wait_for(lambda: _count(engine) == 5), "no time-based flush"
        assert _wait_for(lambda: writer.stats().written == 5)  # counted just after the commit another reader saw
        # Behaviour, not timing: every row written, in batches (how many depends on how busy the machine is)
        stats = writer.stats()
        assert stats.written == 5 and 1 <= stats.batches <= 5 and stats.pending == 0


def test_flush_makes_everything_durable(db_url: str, engine: Engine, trial_ids: list[int]) -> None:
    writer = RecordWriter(engine, flush_interval=60.0, batch_size=10_000)
    for t in range(37):
        writer.submit(_step(trial_ids[0], t))
    writer.flush(timeout=30)
    other = make_engine(db_url)  # another pool, as another process would see it
    try:
        assert _count(other) == 37
    finally:
        other.dispose()
    assert writer.stats().batches == 1
    writer.close()


def test_close_flushes_and_refuses_more(engine: Engine, trial_ids: list[int]) -> None:
    writer = RecordWriter(engine, flush_interval=60.0, batch_size=10_000)
    for t in range(25):
        writer.submit(_step(trial_ids[1], t))
    writer.close(timeout=30)
    assert _count(engine) == 25
    with pytest.raises(WriterClosedError):
        writer.submit(_step(trial_ids[1], 25))
    writer.close()  # idempotent


def test_concurrent_submitters(engine: Engine, trial_ids: list[int]) -> None:
    """Eight control loops submit at once; every row arrives exactly once."""
    with RecordWriter(engine, flush_interval=0.05, batch_size=200) as writer:

        def loop(k: int) -> None:
            for t in range(250):
                writer.submit(_step(trial_ids[k % 2], t * 4 + k // 2))

        threads = [threading.Thread(target=loop, args=(k,)) for k in range(8)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        writer.flush(timeout=60)
        assert writer.stats().batches < 2000 / 20
    assert _count(engine) == 2000


def test_database_outage_is_retried_and_reported(engine: Engine, trial_ids: list[int]) -> None:
    reports: list[tuple[BaseException, WriterStats]] = []
    writer = RecordWriter(engine, flush_interval=0.02, max_backoff=0.05, on_error=lambda e, s: reports.append((e, s)))
    real_write = writer._write
    failures = {"left": 3}

    def flaky(rows: list[dict[str, Any]]) -> None:
        if failures["left"]:
            failures["left"] -= 1
            raise OperationalError("INSERT", {}, ConnectionError("server closed the connection"))
        real_write(rows)

    writer._write = flaky  # type: ignore[method-assign]
    for t in range(20):
        writer.submit(_step(trial_ids[0], t))
    writer.flush(timeout=30)
    stats = writer.stats()
    writer.close()
    assert _count(engine) == 20
    assert stats.retries == 3 and stats.written == 20 and stats.healthy
    assert len(reports) == 3 and not reports[0][1].healthy
    assert "server closed the connection" in (stats.last_error or "")


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_sqlite_lock_is_waited_out(db_url: str, trial_ids: list[int]) -> None:
    """A real failure: another connection holds SQLite's write lock for longer than the busy timeout."""
    engine = make_engine(db_url, sqlite_busy_timeout_ms=20)
    blocker = sqlite3.connect(db_url.removeprefix("sqlite:///"), isolation_level=None)
    blocker.execute("BEGIN EXCLUSIVE")
    writer = RecordWriter(engine, flush_interval=0.02, max_backoff=0.05)
    for t in range(10):
        writer.submit(_step(trial_ids[0], t))
    assert _wait_for(lambda: writer.stats().retries >= 2)
    assert writer.stats().written == 0 and writer.stats().pending == 10
    blocker.execute("COMMIT")
    blocker.close()
    writer.flush(timeout=30)
    writer.close()
    assert _count(engine) == 10
    engine.dispose()


def test_refused_row_is_isolated_kept_and_reported(engine: Engine, trial_ids: list[int]) -> None:
    reports: list[BaseException] = []
    writer = RecordWriter(engine, flush_interval=60.0, on_error=lambda e, s: reports.append(e))
    for t in range(9):
        writer.submit(_step(trial_ids[0], t))
    writer.submit(_step(999_999, 0))  # no such trial: the foreign key refuses it
    writer.submit(_step(trial_ids[0], 3))  # duplicate (trial_id, t)
    writer.flush(timeout=30)
    stats = writer.stats()
    writer.close()
    assert _count(engine) == 9
    assert stats.written == 9 and stats.rejected == 2 and stats.pending == 0
    assert sorted((row["trial_id"], row["t"]) for row, _ in writer.rejected) == [(trial_ids[0], 3), (999_999, 0)]
    assert len(reports) == 2


def test_full_queue_raises_instead_of_blocking(engine: Engine, trial_ids: list[int]) -> None:
    gate = threading.Event()
    writer = RecordWriter(engine, flush_interval=0.01, max_pending=5)
    real_write = writer._write

    def gated(rows: list[dict[str, Any]]) -> None:
        gate.wait(30)
        real_write(rows)

    writer._write = gated  # type: ignore[method-assign]
    for t in range(5):
        writer.submit(_step(trial_ids[0], t))
    started = time.perf_counter()
    with pytest.raises(WriterOverflowError):
        writer.submit(_step(trial_ids[0], 5))
    assert time.perf_counter() - started < 0.5
    gate.set()
    writer.close(timeout=30)
    assert _count(engine) == 5
    assert writer.stats().overflows == 1


@pytest.mark.parametrize(
    ("record", "message"),
    [
        ({"trial_id": 1, "t": 0, "sim_time": 0.0, "state": [0]}, "executed_action"),
        ({"trial_id": 1, "t": 0, "sim_time": 0.0, "state": [0], "executed_action": [0], "speed": 1}, "speed"),
    ],
)
def test_submit_checks_fields(engine: Engine, record: dict[str, Any], message: str) -> None:
    with RecordWriter(engine) as writer, pytest.raises(ValueError, match=message):
        writer.submit(record)


def test_dataclass_records_numpy_values_and_last_step(engine: Engine, trial_ids: list[int]) -> None:
    np = pytest.importorskip("numpy")
    with RecordWriter(engine, flush_interval=0.05) as writer:
        for t in range(12):
            writer.submit(
                StepRecord(
                    trial_id=trial_ids[1],
                    t=t,
                    sim_time=np.float32(t / 20),
                    state=np.array([0.1 * t, np.nan]),
                    executed_action=np.array([1.0, -1.0], dtype=np.float32),
                    user_action=(1.0,),
                    condition="ioda",
                    ood=np.bool_(t > 5),
                    ood_score=np.float64(0.5),
                    imagined_state=np.zeros(2),
                )
            )
        writer.flush(timeout=30)
    with engine.connect() as conn:
        rows = conn.execute(select(Step).where(Step.trial_id == trial_ids[1]).order_by(Step.t)).all()
        last_step = conn.scalar(select(Trial.last_step).where(Trial.id == trial_ids[1]))
        untouched = conn.scalar(select(Trial.last_step).where(Trial.id == trial_ids[0]))
    assert len(rows) == 12 and last_step == 11 and untouched is None
    row = rows[7]
    assert row.state == [pytest.approx(0.7), None]  # JSON has no NaN
    assert row.executed_action == [1.0, -1.0] and row.user_action == [1.0] and row.imagined_state == [0.0, 0.0]
    assert row.ood is True and rows[0].ood is False and row.ood_score == 0.5
    assert row.at.tzinfo is not None
