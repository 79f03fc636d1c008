"""``ioda bench-models``: the false-positive rate of the mixed models' condition test, by Monte Carlo.

Data with no condition effect (:mod:`analysis.simulation`, a participant × condition variance of its
own) are fitted with each model structure; the rate of ``p < alpha`` for the first condition contrast
is that structure's false-positive rate, with its binomial standard error. A structure whose rate
is near alpha can be trusted at that design; one above it finds effects that are not there.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from analysis.mixed import FULL, INTERCEPT_ONLY, Component, Dof, mixed_model
from analysis.simulation import Components, Design, simulate

__all__ = ["STRUCTURES", "Structure", "false_positive_rates"]


@dataclass(frozen=True)
class Structure:
    """A model structure to benchmark: its random intercepts and how its condition terms are tested."""

    name: str
    random: tuple[Component, ...]
    dof: Dof


STRUCTURES = (
    Structure("(1 | participant), Wald z (the analysis before)", INTERCEPT_ONLY, "normal"),
    Structure("+ (1 | participant:condition) + (1 | layout), Wald z", FULL, "normal"),
    Structure("+ (1 | participant:condition) + (1 | layout), t(cells − participants − terms)", FULL, "cells"),
    Structure("+ (1 | participant:condition) + (1 | layout), t(n − 1) (the report's)", FULL, "participants"),
)


def false_positive_rates(
    participants: int = 18,
    replicates: int = 400,
    components: Components | None = None,
    design: Design | None = None,
    alpha: float = 0.05,
    seed: int = 0,
    structures: Sequence[Structure] = STRUCTURES,
) -> dict[str, Any]:
    """Each structure's rate of ``p < alpha`` for the first contrast under the null, over ``replicates`` studies
    (default components and design: those of :mod:`analysis.simulation`)."""
    components, design = components or Components(), design or Design()
    rng = np.random.default_rng(seed)
    conditions = list(design.conditions)
    reference = conditions[1] if len(conditions) > 1 else conditions[0]
    term = f"{conditions[0]} vs {reference}"
    hits = np.zeros(len(structures))
    fitted = np.zeros(len(structures))
    started = time.perf_counter()
    for _ in range(replicates):
        data = simulate(design, components, participants, rng)
        for i, s in enumerate(structures):
            res = mixed_model(data, "y", conditions, reference, random=s.random, dof=s.dof)
            p = next((f.get("p") for f in res.get("fixed_effects", []) if f["term"] == term), None)
            if p is not None:
                fitted[i] += 1
                hits[i] += p < alpha
    rates = []
    for s, h, f in zip(structures, hits, fitted, strict=True):
        rate = h / f if f else float("nan")
        se = float(np.sqrt(rate * (1 - rate) / f)) if f else float("nan")
        rates.append({"structure": s.name, "false_positive_rate": rate, "se": se, "fitted": int(f)})
    return {
        "participants": participants,
        "replicates": replicates,
        "alpha": alpha,
        "seed": seed,
        "contrast": term,
        "components": components.__dict__,
        "design": {"conditions": conditions, "layouts": design.layouts, "per_layout": design.per_layout},
        "rates": rates,
        "seconds": round(time.perf_counter() - started, 1),
    }
