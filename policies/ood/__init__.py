"""OOD detectors behind one interface: Deep SVDD (the paper's) and kNN distance."""

from __future__ import annotations

from policies.ood.base import DEFAULT_QUANTILE, OODDetector, calibrate, is_ood
from policies.ood.deep_svdd import DeepSVDD, SVDDConfig, fit_deep_svdd
from policies.ood.knn import KNNDetector

__all__ = [
    "DEFAULT_QUANTILE",
    "DeepSVDD",
    "KNNDetector",
    "OODDetector",
    "SVDDConfig",
    "calibrate",
    "fit_deep_svdd",
    "is_ood",
]
