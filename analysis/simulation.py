"""Trial-level data of a within-subjects study from fixed effects and variance components (seeded).

The generative model is the report's mixed model: for participant i, condition c in block b and
layout l, ``y = mean[c] + slope·b + u_i + v_ic + w_l + e`` with normal u, v, w, e of the given
variances; a binary outcome draws Bernoulli trials with that sum as log-odds (e = 0). Orders come from
the study's balanced Latin square (Williams design), seat by seat. Used by ``ioda bench-models`` (a
null model, to measure false-positive rates) and by ``ioda power`` (a pilot's estimates).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from study.design import order_for_seat

__all__ = ["Components", "Design", "simulate"]


@dataclass(frozen=True)
class Components:
    """Variances of the random intercepts and of the residual (log-odds scale for a binary outcome)."""

    participant: float = 0.5
    participant_condition: float = 0.2
    layout: float = 0.1
    residual: float = 1.0


@dataclass(frozen=True)
class Design:
    """What each participant does: every layout ``per_layout`` times in every condition's block."""

    conditions: Sequence[str] = ("naive", "ioda", "always-project")
    layouts: int = 3
    per_layout: int = 1
    means: Mapping[str, float] = field(default_factory=dict)
    """Each condition's mean (log-odds for a binary outcome); absent conditions have 0."""
    slope: float = 0.0
    """Change per block later in the order."""
    outcome: Literal["gaussian", "binary"] = "gaussian"


def simulate(design: Design, components: Components, participants: int, rng: np.random.Generator) -> pd.DataFrame:
    """One simulated study: rows of ``participant_id, condition, block, layout_index, y``."""
    k, n_rows = len(design.conditions), design.layouts * design.per_layout
    sd = {name: np.sqrt(max(float(v), 0.0)) for name, v in components.__dict__.items()}
    layout = rng.normal(0.0, sd["layout"], design.layouts)
    person = rng.normal(0.0, sd["participant"], participants)
    cell = rng.normal(0.0, sd["participant_condition"], (participants, k))
    orders = [order_for_seat(list(design.conditions), seat) for seat in range(participants)]
    index = {c: j for j, c in enumerate(design.conditions)}
    pid = np.repeat(np.arange(participants), k * n_rows)
    block = np.tile(np.repeat(np.arange(k), n_rows), participants)
    conds = np.array([orders[p][b] for p, b in zip(pid, block, strict=True)])
    cidx = np.array([index[c] for c in conds])
    lay = np.tile(np.repeat(np.arange(design.layouts), design.per_layout), participants * k)
    mean = np.array([design.means.get(c, 0.0) for c in design.conditions])[cidx]
    eta = mean + design.slope * block + person[pid] + cell[pid, cidx] + layout[lay]
    if design.outcome == "binary":
        y = (rng.random(len(eta)) < 1 / (1 + np.exp(-eta))).astype(float)
    else:
        y = eta + rng.normal(0.0, sd["residual"], len(eta))
    return pd.DataFrame({"participant_id": pid + 1, "condition": conds, "block": block, "layout_index": lay, "y": y})
