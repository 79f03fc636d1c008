"""The scene clock (one round steps every running trial; a failing or departed participant is dropped alone), the
trail chunks it redraws, and the robot's fast position update."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import viser

from policies.bundle import load_bundle
from policies.partition import Partition
from server.scene.clock import Clock, Job
from server.scene.render import TRAIL_CHUNK, TRAIL_EVERY, place, trail_chunk
from server.stack import free_port
from study.teleop import TeleopTrial


def _trial(i: int, seconds: float = 30.0) -> TeleopTrial:
    bundle = load_bundle("return-first")
    return TeleopTrial(
        trial_id=i,
        condition="ioda",
        controller=bundle.controller("ioda"),
        partition=Partition(("x",)),
        variant="return-first",
        start=(0.0, -0.8),
        goal=(0.6, 0.8),
        subgoals=[],
        control_hz=50,
        time_limit_s=seconds,
    )


def _until(predicate, timeout: float = 15.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_a_round_steps_everyone_and_drops_only_the_failing_or_departed() -> None:
    clock = Clock(50)
    shown: dict[int, list[int]] = {i: [] for i in range(4)}
    gone = threading.Event()
    trials = [_trial(i) for i in range(4)]

    def command(i: int):  # type: ignore[no-untyped-def]
        if i == 1:
            raise RuntimeError("this participant's input handler is broken")
        if i == 2 and gone.is_set():
            return None  # the participant left
        return np.zeros(2)

    try:
        for i, trial in enumerate(trials):
            clock.add(i, Job(trial, lambda i=i: command(i), lambda record, view, i=i: shown[i].append(record.t)))
        # Conditions, not sleeps: a busy machine ticks late, never wrongly.
        assert _until(lambda: len(shown[2]) >= 5), "the clock never ticked"
        gone.set()
        departed = len(shown[2])
        assert _until(lambda: min(len(shown[0]), len(shown[3])) >= departed + 20), "the others stopped"
    finally:
        clock.stop()
    assert shown[1] == [], "a job whose command raises is dropped"
    assert shown[0] == list(range(1, len(shown[0]) + 1)), "no step skipped or repeated"
    assert departed <= len(shown[2]) <= departed + 1, "a departed participant is dropped, the rest go on"


def test_a_finished_trial_leaves_the_clock_and_remove_waits_out_a_round() -> None:
    clock = Clock(50)
    short, long = _trial(0, seconds=0.2), _trial(1)
    try:
        clock.add(0, Job(short, lambda: np.zeros(2), lambda record, view: None))
        clock.add(1, Job(long, lambda: np.zeros(2), lambda record, view: None))
        assert _until(lambda: short.done)  # 10 ticks at 50 Hz: 0.2 s on a quiet machine, longer on a busy one
        assert short.outcome == "timeout" and short.t == short.max_steps == 10
        clock.remove(1)
        t = long.t
        time.sleep(0.1)
        assert long.t == t, "no tick after remove() returned"
    finally:
        clock.stop()


@pytest.mark.parametrize("client_id", range(6))
def test_the_trail_chunks_leave_no_gap_whatever_the_stagger(client_id: int) -> None:
    """Replays TaskScene's trail updates: the last drawing of every chunk, together, covers every segment."""
    phase, offset = client_id % TRAIL_EVERY, (client_id * 7) % TRAIL_CHUNK
    last_drawn: dict[int, tuple[int, int]] = {}  # chunk -> (first point, last point) as last sent
    for n_points in range(2, 300):
        if (n_points + phase) % TRAIL_EVERY == 0:
            chunk, first = trail_chunk(n_points - 1, offset)
            last_drawn[chunk] = (first, n_points - 1)
    covered = set()
    for first, last in last_drawn.values():
        covered |= set(range(first + 1, last + 1))  # segment s joins point s - 1 to point s
    final = max(last for _, last in last_drawn.values())
    assert covered == set(range(1, final + 1))
    assert max(last - first for first, last in last_drawn.values()) <= TRAIL_CHUNK + TRAIL_EVERY - 1


def test_place_leaves_the_same_state_and_sends_the_same_message_as_viser_setter() -> None:
    """``place`` skips viser's setter (for speed) through viser internals: this fails if a viser upgrade moves them."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        a = server.scene.add_icosphere("/a", radius=0.1, position=(0.0, 0.0, 0.0))
        b = server.scene.add_icosphere("/b", radius=0.1, position=(0.0, 0.0, 0.0))
        sent: dict[str, list[object]] = {"/a": [], "/b": []}
        api = a._impl.api
        original = api._queue_scene_message
        api._queue_scene_message = lambda m: (sent[m.name].append(m), original(m))  # type: ignore[method-assign]
        for xyz in [(0.5, -0.25, 0.06), (0.5, -0.25, 0.06), (1.0, 2.0, 0.06)]:
            a.position = xyz
            place(b, xyz)
            assert np.array_equal(a.position, b.position)
        assert [(type(m), m.position) for m in sent["/a"]] == [(type(m), m.position) for m in sent["/b"]]
        assert len(sent["/b"]) == 2, "an unchanged position is not sent again"
        b.remove()
        with pytest.raises(RuntimeError, match="removed"):
            place(b, (0.0, 0.0, 0.0))
    finally:
        server.stop()
