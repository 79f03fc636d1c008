"""One clock thread per control rate steps every running teleop trial, all in one round.

A thread per participant, each sleeping 50 ms, wakes late under load: each wake-up waits for the
GIL behind the event loops. One clock keeps every trial on the same 20 Hz grid, and a round steps
them together (``study.teleop.tick_all``: one policy, detector and env pass for everyone), so its
cost grows slowly with the number of participants.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from study.records import StepRecord, utcnow
from study.teleop import TeleopTrial, TrialView, tick_all

log = logging.getLogger("ioda.scene")


@dataclass(frozen=True)
class Job:
    """One participant's running trial, as the clock drives it."""

    trial: TeleopTrial
    command: Callable[[], np.ndarray | None]
    """The participant's command now; None once they have gone (the job is dropped)."""
    show: Callable[[StepRecord, TrialView], None]
    """After each step: log it and render it."""
    hold: Callable[[], AbstractContextManager[object]] | None = None
    """Held around the whole round: a participant's ``client.atomic``."""
    dropped: Callable[[], None] | None = None
    """Called when the clock lets the job go (finished, departed or failed), so its owner stops waiting."""


class Clock:
    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self._jobs: dict[int, Job] = {}
        self._lock = threading.Lock()
        self._running = threading.RLock()  # held while a round runs, so remove() can wait it out
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"clock-{hz:g}Hz", daemon=True)
        self._thread.start()

    def add(self, key: int, job: Job) -> None:
        with self._lock:
            self._jobs[key] = job

    def remove(self, key: int) -> None:
        """Drop a job; when this returns, none of its ticks is running or will run."""
        with self._running, self._lock:
            self._jobs.pop(key, None)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            # A late tick is not followed by catch-up ticks: the participant would see a jump, then a burst.
            next_tick = max(next_tick + self.period, time.perf_counter())
            if self._stop.wait(max(0.0, next_tick - time.perf_counter())):
                return
            with self._running:
                with self._lock:
                    jobs = list(self._jobs.items())
                # Every participant's scene messages of this round go out together, after the round: a
                # wake-up of viser's event loop per participant in mid-round would hand it the GIL each
                # time, and the remaining ticks would queue behind it.
                with contextlib.ExitStack() as held:
                    for _, job in jobs:
                        if job.hold is not None:
                            with contextlib.suppress(Exception):  # a client gone mid-round has nothing to hold
                                held.enter_context(job.hold())
                    self._round(jobs)

    def _round(self, jobs: list[tuple[int, Job]]) -> None:
        due: list[tuple[int, Job, np.ndarray]] = []
        at = utcnow()  # the round's time: every participant's command is read now, and their step taken
        for key, job in jobs:
            command = None if job.trial.done else _call(key, job.command)
            if command is None or command is _FAILED:
                self._drop(key, job)
            else:
                due.append((key, job, command))
        if not due:
            return
        try:
            steps = tick_all([job.trial for _, job, _ in due], [command for _, _, command in due], at)
        except Exception:  # a bug in one trial's state: find it, and keep everyone else's going
            log.exception("a round of %d trials failed; ticking them one by one", len(due))
            steps = [_call(key, partial(job.trial.tick, command)) for key, job, command in due]
        for (key, job, _), step in zip(due, steps, strict=True):
            if step is _FAILED or _call(key, partial(job.show, *step)) is _FAILED or job.trial.done:
                self._drop(key, job)

    def _drop(self, key: int, job: Job) -> None:
        with self._lock:
            self._jobs.pop(key, None)
        if job.dropped is not None:
            _call(key, job.dropped)


_FAILED = object()


def _call(key: int, fn: Callable[[], Any]) -> Any:
    """``fn()``, or ``_FAILED`` (logged) if it raised: one participant's failure must not stop everyone's clock."""
    try:
        return fn()
    except Exception:
        log.exception("tick of scene %s failed", key)
        return _FAILED


class Clocks:
    """The clocks of a scene server, one per control rate in use."""

    def __init__(self) -> None:
        self._clocks: dict[float, Clock] = {}
        self._lock = threading.Lock()

    def at(self, hz: float) -> Clock:
        with self._lock:
            if hz not in self._clocks:
                self._clocks[hz] = Clock(hz)
            return self._clocks[hz]

    def stop(self) -> None:
        with self._lock:
            clocks = list(self._clocks.values())
        for clock in clocks:
            clock.stop()
