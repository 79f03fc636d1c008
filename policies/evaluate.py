"""Scripted-user evaluation across training seeds: each seed's measures, then their mean and 95% interval.

One trained policy is one draw of SAC: what holds for a variant must hold across its seeds. Every seed
runs the same layouts and the same user; the interval is Student's t over the seeds' values (each
seed one observation), so with 5 seeds it is wide, and honest about it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policies.artefacts import ARTEFACTS_DIR, ArtefactError, Manifest, check_variant
from policies.bundle import (
    DEFAULT_PROJECTION_NAME,
    Bundle,
    DetectorKind,
    ProjectionName,
    independent_of,
    knn_threshold,
    load_bundle,
    projection_named,
)
from policies.layouts import Layouts
from policies.simulate import Expectation, SimResult, simulate
from policies.users import UserConfig

RATES = ("success_rate", "ood_fraction")
"""Measures in [0, 1]; every other one (times, lengths, errors) is at least 0. Intervals are clipped to the range."""


@dataclass(frozen=True)
class Run:
    """One condition of one variant, under one projection (IODA's d, and the W it is scored by)."""

    variant: str
    condition: str
    projection: ProjectionName = DEFAULT_PROJECTION_NAME
    detector: DetectorKind = "deep-svdd"


class Seeds:
    """The shipped training seeds of each variant, their bundles loaded once and shared by every run."""

    def __init__(self, root: Path = ARTEFACTS_DIR) -> None:
        self.root = root
        self.manifest = Manifest(root)
        self._loaded: dict[tuple[str, int], Bundle] = {}

    def shipped(self, variant: str) -> list[int]:
        seeds = self.manifest.seeds(variant)
        if not seeds:
            self.manifest.entry(variant, "policy")  # raises the line that says what to run
        return seeds

    def check(self, variant: str, seeds: Sequence[int] | None) -> list[int]:
        """``seeds`` if every one is shipped for the variant; None means all of them."""
        shipped = self.shipped(variant)
        if seeds is None:
            return shipped
        missing = sorted(set(seeds) - set(shipped))
        if missing:
            raise ArtefactError(
                f"variant {variant!r} has no policy seed {', '.join(map(str, missing))}; "
                f"shipped: {', '.join(map(str, shipped))}"
            )
        return sorted(set(seeds))

    def bundle(self, variant: str, seed: int, projection: ProjectionName = DEFAULT_PROJECTION_NAME) -> Bundle:
        key = (check_variant(variant), seed)
        if key not in self._loaded:
            self._loaded[key] = load_bundle(variant, self.root, seed=seed)
        base = self._loaded[key]
        config = projection_named(projection, base.task)
        if config == base.projection:
            return base
        threshold = knn_threshold(self.manifest.entry(variant, "detector", seed), config, base.task)
        return Bundle(base.variant, base.actor, base.history, base.svdd, threshold, config, seed)


def run_seed(
    seeds: Seeds, run: Run, seed: int, layouts: Layouts, user: UserConfig, *, keep_trajectories: bool = False
) -> SimResult:
    """One seed's episodes: W on the run's projection (circular for IODA) and W on the other distance."""
    bundle = seeds.bundle(run.variant, seed, run.projection)
    task = bundle.task
    other = Bundle.project_onto(bundle.history, projection_named(independent_of(run.projection, task), task))
    return simulate(
        bundle.controller(run.condition, detector=run.detector),
        bundle.variant,
        layouts,
        task.scripted_user(user),
        task.partition(),
        Expectation(bundle.history, bundle.projector, task),
        independent=Expectation(bundle.history, other, task),
        keep_trajectories=keep_trajectories,
    )


def interval(values: Iterable[float], *, rate: bool = False) -> tuple[float, float, float]:
    """(mean, low, high): Student's t 95% interval of the finite values, clipped to [0, 1] for a rate and
    to [0, ∞) otherwise; NaN bounds with fewer than 2 values."""
    from scipy import stats

    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if len(x) < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return mean, max(mean - half, 0.0), min(mean + half, 1.0) if rate else mean + half


def across(per_seed: Mapping[int, Mapping[str, Any]]) -> dict[str, Any]:
    """The seeds' mean of every measure, its 95% interval (``ci95``), and each seed's own (``per_seed``)."""
    out: dict[str, Any] = {}
    ci95: dict[str, list[float]] = {}
    first = next(iter(per_seed.values()))
    for key, value in first.items():
        if isinstance(value, dict):  # failure counts: summed over the seeds
            out[key] = {k: sum(int(s[key][k]) for s in per_seed.values()) for k in value}
        elif isinstance(value, list):  # a measure per subgoal (water per pot): the seeds' mean of each
            out[key] = np.nanmean(np.array([s[key] for s in per_seed.values()], dtype=float), axis=0).tolist()
        elif isinstance(value, int | float) and key != "episodes":
            mean, low, high = interval((float(s[key]) for s in per_seed.values()), rate=key in RATES)
            out[key], ci95[key] = mean, [low, high]
        else:
            out[key] = value
    out["seeds"] = sorted(per_seed)
    out["ci95"] = ci95
    out["per_seed"] = {str(seed): dict(summary) for seed, summary in sorted(per_seed.items())}
    return out


def representative(per_seed: Mapping[int, Mapping[str, Any]]) -> int:
    """The seed whose success rate is nearest the seeds' median (the lowest such seed)."""
    median = float(np.median([s["success_rate"] for s in per_seed.values()]))
    return min(per_seed, key=lambda seed: (abs(per_seed[seed]["success_rate"] - median), seed))


def evaluate(
    seeds: Seeds, run: Run, policy_seeds: Sequence[int] | None, layouts: Layouts, user: UserConfig
) -> dict[str, Any]:
    """``run`` on every given seed (None: every shipped one), summarised per seed and across them."""
    chosen = seeds.check(run.variant, policy_seeds)
    per_seed = {seed: run_seed(seeds, run, seed, layouts, user).summary() for seed in chosen}
    return {"condition": run.condition, "variant": run.variant, "projection": run.projection, **across(per_seed)}


def parse_seeds(text: str) -> list[int]:
    """``"0,2,4"`` as a list; one line naming the problem otherwise."""
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"policy seeds must be comma-separated integers, got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"policy seeds must be non-negative integers, got {text!r}")
    return seeds


def describe(result: Mapping[str, Any]) -> list[str]:
    """``evaluate``'s result as text lines: each measure across seeds, with its interval, then per seed."""
    seeds = [str(s) for s in result["seeds"]]
    head = f"{result['condition']} on {result['variant']}, projection {result['projection']}"
    lines = [f"{head}: {result['episodes']} tasks per policy seed, seeds {', '.join(seeds)}"]
    lines.append(f"{'measure':>30}  {'across seeds [95% CI]':<28}" + "".join(f"{'seed ' + s:>10}" for s in seeds))
    for key, (low, high) in result["ci95"].items():
        values = "".join(f"{_number(result['per_seed'][s][key]):>10}" for s in seeds)
        lines.append(f"{key:>30}  {_number(result[key]) + f' [{_number(low)}, {_number(high)}]':<28}{values}")
    if "failures" in result:
        counts = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in result["failures"].items())
        per = "".join(f"{result['per_seed'][s]['failures']['failed']:>10}" for s in seeds)
        lines.append(f"{'failed episodes, all seeds':>30}  {counts}")
        lines.append(f"{'failed episodes':>30}  {'':<28}{per}")
    return lines


def _number(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{value:.4g}"
