"""kNN-distance detector: the distance from a state to its nearest state of D.

It reads the projection's KD-tree, so IODA with this detector answers "is it OOD?" and
"what is the imagined state?" with one query.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.ood.base import DEFAULT_QUANTILE, calibrate
from policies.projection import Projector


@dataclass
class KNNDetector:
    projector: Projector
    threshold: float = np.inf
    quantile: float = DEFAULT_QUANTILE

    @property
    def state_dim(self) -> int:
        return self.projector.state_dim

    def score(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(self.projector.nearest(states)[0])

    def fit_threshold(self, heldout_states: np.ndarray, quantile: float = DEFAULT_QUANTILE) -> KNNDetector:
        self.quantile = quantile
        self.threshold = calibrate(self.score(heldout_states), quantile)
        return self
