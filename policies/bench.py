"""``ioda bench``: the IODA decision against the reference brute-force scan, and batched simulation.

Both sides of every ratio are measured in the same run, on the same states, interleaved, because
the machines are shared and noisy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from policies.bundle import Bundle
from policies.controllers import IODAController
from policies.history import History, record
from policies.projection import Projector, brute_force_nearest
from policies.simulate import Expectation, simulate


@dataclass(frozen=True)
class BenchConfig:
    min_history_states: int | None = 100_000
    """|D| for the decision benchmark: autonomous rollouts are recorded until D holds this many states
    (the shipped goal-navigation D of 1000 rollouts holds about 16k); None: the shipped D itself."""
    decisions: int = 2000
    batched_episodes: int = 1000
    seed: int = 0


def bench_decision(bundle: Bundle, history: History, config: BenchConfig) -> dict[str, float]:
    projector = Projector(history.states, bundle.projection)
    ioda = IODAController(bundle.actor, bundle.svdd, projector)
    actor, svdd, scaled_d = bundle.actor, bundle.svdd, projector.embed(history.states)
    queries = bundle.task.ood_queries(np.random.default_rng(config.seed), config.decisions)

    def reference(s: np.ndarray) -> np.ndarray:
        # The authors' reference: detector, then a full numpy scan of D in the same scaled L1.
        if svdd.score(s[None])[0] > svdd.threshold:
            s = history.states[brute_force_nearest(scaled_d, projector.embed(s), "l1")]
        return actor(s[None])[0]

    # Alternate blocks of each, so slow drifts of a shared machine hit both sides alike; blocks rather
    # than single calls, because a 100k-row scan right before a decision would evict its caches.
    fast_us: list[float] = []
    slow_us: list[float] = []
    block = max(1, config.decisions // 20)
    for start in range(0, len(queries), block):
        for s in queries[start : start + block]:
            t0 = time.perf_counter()
            ioda.decide(s[None])
            fast_us.append((time.perf_counter() - t0) * 1e6)
        for s in queries[start : start + block : 10]:  # the scan is ~50x slower: a tenth of the states
            t0 = time.perf_counter()
            reference(s)
            slow_us.append((time.perf_counter() - t0) * 1e6)
    fast, slow = np.array(fast_us), np.array(slow_us)
    return {
        "ioda_step_us_p50": float(np.median(fast)),
        "ioda_step_us_p99": float(np.percentile(fast, 99)),
        "bruteforce_step_us_p50": float(np.median(slow)),
        "speedup": float(np.median(slow) / np.median(fast)),
        "history_states": len(history.states),
    }


def bench_batched(bundle: Bundle, config: BenchConfig) -> dict[str, float]:
    task = bundle.task
    layouts = task.novel_layouts(config.batched_episodes, seed=config.seed)
    controller = bundle.controller("ioda")
    expectation = Expectation(bundle.history, bundle.projector, task)
    t0 = time.perf_counter()
    result = simulate(controller, bundle.variant, layouts, task.scripted_user(), task.partition(), expectation)
    seconds = time.perf_counter() - t0
    return {
        "batched_episodes": config.batched_episodes,
        "batched_env_steps": result.total_steps,
        "batched_seconds": seconds,
        "batched_steps_per_s": result.total_steps / seconds,
    }


def run_bench(bundle: Bundle, config: BenchConfig = BenchConfig()) -> dict[str, float | str]:
    if config.min_history_states is None:
        history = bundle.history
    else:
        history = record(bundle.actor, bundle.variant, 1000, seed=config.seed + 7)
        episodes = int(np.ceil(config.min_history_states / len(history.states) * 1000 * 1.02))
        history = record(bundle.actor, bundle.variant, episodes, seed=config.seed + 7)
    return {"task": bundle.task.name, **bench_decision(bundle, history, config), **bench_batched(bundle, config)}
