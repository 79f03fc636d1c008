"""``ioda bench-frame``: what one participant's frame costs the server, per task, in the same run.

A served trial draws every participant's frame on the control loop's thread (``server.scene.participant``), so a
frame's cost is what limits how many participants one process holds at 20 Hz. Each task's renderer draws a trial of
``frames`` frames into a real viser client (a raw websocket client reads what is sent and drops it); the figures are
the mean microseconds and scene messages a frame. The 2-D robot is the baseline: the ratio is what the machine's noise
does not change.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from server.scene.raw_client import RawViserClient
from server.scene.tasks import renderer_for


def _trials(frames: int) -> dict[str, tuple[tuple[Any, ...], np.ndarray, list[tuple[float, ...]]]]:
    """Per task: its layout, a path of states through it (a pour on the watering one), and the subgoals' fill."""
    k = np.arange(frames)
    y = np.linspace(-0.8, 0.8, frames)
    nav = np.column_stack([0.3 * np.sin(k / 50), y, np.zeros(frames), np.full(frames, 0.8)])
    tilt = np.clip(0.5 + 0.6 * np.sin(k / 20), 0.0, 1.0)  # poured about half of the time
    watering = np.column_stack(
        [0.5 + 0.05 * np.sin(k / 50), np.linspace(-0.3, 0.3, frames), tilt, np.full(frames, 0.5), np.full(frames, 0.3)]
    )
    filled = np.minimum(np.cumsum(tilt > 0.35) / (0.4 * frames), 1.0)
    return {
        "goal-nav-2d": (([0.0, -0.8], [0.0, 0.8], [[0.5, 0.0]]), nav, [(0.0,)] * frames),
        "plant-watering": (
            ([0.5, -0.3], [0.5, 0.3], [[0.38, -0.08], [0.38, 0.14]]),
            watering,
            [(float(f), 0.0) for f in filled],
        ),
    }


def _counting(client: viser.ClientHandle) -> Callable[[], int]:
    """Count the scene messages queued for ``client`` from now on."""
    api: Any = client.scene
    queue = api._queue_scene_message
    count = [0]

    def counted(message: object) -> None:
        count[0] += 1
        queue(message)

    api._queue_scene_message = counted
    return lambda: count[0]


def bench_frame(frames: int = 2000, rounds: int = 3) -> dict[str, dict[str, float]]:
    """Mean µs and messages per frame of each task's participant scene (the best of ``rounds`` runs)."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):  # viser's banner
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    connected: list[viser.ClientHandle] = []
    ready = threading.Event()

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        connected.append(client)
        ready.set()

    raw = RawViserClient(f"ws://127.0.0.1:{server.get_port()}", None, record=False)
    try:
        if not ready.wait(10):
            raise RuntimeError("the benchmark's viser client did not connect")
        client = connected[0]
        messages = _counting(client)
        out: dict[str, dict[str, float]] = {}
        for task, (layout, states, fill) in _trials(frames).items():
            renderer = renderer_for(task)
            best = float("inf")
            sent = 0
            for _ in range(rounds):
                scene = renderer.scene(client, *layout)
                before = messages()
                started = time.perf_counter()
                for i in range(frames):
                    scene.move(states[i], command=0.5, reached=[f >= 1.0 for f in fill[i]], fill=fill[i])
                best = min(best, (time.perf_counter() - started) / frames)
                sent = messages() - before
            out[task] = {"us_per_frame": round(best * 1e6, 1), "messages_per_frame": round(sent / frames, 2)}
        base = out["goal-nav-2d"]["us_per_frame"]
        for figures in out.values():
            figures["ratio_to_goal_nav_2d"] = round(figures["us_per_frame"] / base, 2)
        return out
    finally:
        raw.close()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            server.stop()
