"""The OOD detector interface: a score (higher = less familiar) and a calibrated threshold."""

from __future__ import annotations

from typing import Protocol

import numpy as np

DEFAULT_QUANTILE = 0.99
"""Threshold = this quantile of held-out in-distribution scores: ~1% of familiar states flag OOD."""


class OODDetector(Protocol):
    threshold: float
    quantile: float

    @property
    def state_dim(self) -> int: ...

    def score(self, states: np.ndarray) -> np.ndarray:
        """Scores for states of shape (n, d) (or a scalar array for one state of shape (d,))."""
        ...


def calibrate(scores: np.ndarray, quantile: float) -> float:
    """The threshold above which a state is OOD: the given quantile of held-out in-distribution scores."""
    if not 0.0 < quantile < 1.0:
        raise ValueError(f"threshold quantile must lie in (0, 1), got {quantile}")
    return float(np.quantile(np.asarray(scores, dtype=np.float64), quantile))


def is_ood(detector: OODDetector, states: np.ndarray) -> np.ndarray:
    """Strictly above the threshold is OOD, so exactly (1 - quantile) of the calibration set flags."""
    return np.asarray(detector.score(states)) > detector.threshold
