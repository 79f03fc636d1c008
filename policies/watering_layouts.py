"""Novel plant-watering tasks: an upright start and a goal across the table, flower pots on the way between them.

The policy owns the arm's path and the user only the tilt, so a pot the spout never passes cannot be watered in
any condition and measures nothing: pots lie on the spout's straight path from start to goal (the planar command is
clipped to the unit disc, so a trained policy drives straight), spaced so that the can can be righted between them.
"""

from __future__ import annotations

import numpy as np

from policies.envs.watering import SPEC, WateringSpec
from policies.layouts import Layouts

POT_FRACTIONS = (0.33, 0.72)
"""Where along the start-to-goal path the pots lie, before jitter."""


def watering_layouts(
    n: int,
    seed: int,
    pots: int = 2,
    jitter: float = 0.04,
    offset: float = 0.015,
    spec: WateringSpec = SPEC,
) -> Layouts:
    """``n`` layouts: starts low on the table (y), goals high, or the other way round; ``pots`` pots between them.

    Each pot lies at its fraction of the path (``jitter`` of the path length either way) and up to ``offset`` beside
    the spout's straight line; its target volume is the spec's.
    """
    if not 1 <= pots <= len(POT_FRACTIONS):
        raise ValueError(f"a watering layout has 1 to {len(POT_FRACTIONS)} pots, got {pots}")
    rng = np.random.default_rng(seed)
    lo, hi = spec.low + spec.sample_margin, spec.high - spec.sample_margin
    fractions = np.array(POT_FRACTIONS[:pots]) if pots > 1 else np.array([0.5])
    starts, goals, subs = [], [], []
    while len(starts) < n:
        side = rng.choice([-1.0, 1.0])
        start = np.array([rng.uniform(lo[0], hi[0]), side * rng.uniform(hi[1] - 0.12, hi[1])])
        goal = np.array([rng.uniform(lo[0], hi[0]), -side * rng.uniform(hi[1] - 0.12, hi[1])])
        way = goal - start
        dist = float(np.linalg.norm(way))
        normal = np.array([-way[1], way[0]]) / dist
        f = fractions + rng.uniform(-jitter, jitter, pots)
        centres = start + f[:, None] * way + rng.uniform(-offset, offset, (pots, 1)) * normal + spec.spout_offset
        gaps = np.diff(f) * dist
        if len(gaps) and gaps.min() < 2 * spec.pot_radius + 0.02:
            continue  # too close to right the can between them
        starts.append(np.array([*start, 0.0]))
        goals.append(goal)
        subs.append(np.column_stack([centres, np.full(pots, spec.target_volume)]))
    return Layouts(np.array(starts), np.array(subs), np.array(goals))
