"""One clock thread per control rate ticks every running teleop trial.

A thread per participant, each sleeping 50 ms, wakes late under load: each wake-up waits for the
GIL behind the event loops. One clock that ticks all trials back to back keeps every trial on the
same 20 Hz grid, and its cost is one wake-up per period, however many participants there are.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger("ioda.scene")
Job = Callable[[], bool]
"""A tick; returns False when its trial is over (it is then dropped)."""


class Clock:
    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self._jobs: dict[int, Job] = {}
        self._lock = threading.Lock()
        self._running = threading.RLock()  # held while a job runs, so remove() can wait it out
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
            with self._lock:
                jobs = list(self._jobs.items())
            for key, job in jobs:
                with self._running:
                    if key not in self._jobs:
                        continue  # removed since the snapshot
                    try:
                        keep = job()
                    except Exception:  # one participant's failure must not stop everyone's clock
                        log.exception("tick of scene %s failed", key)
                        keep = False
                if not keep:
                    self.remove(key)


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
