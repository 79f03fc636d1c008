"""A task bundle: the policy, its history D, the detectors and the projection, loaded and checked."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from policies.actor import NumpyActor
from policies.artefacts import ARTEFACTS_DIR, ArtefactError, Manifest, check_variant
from policies.controllers import Controller, make_controller
from policies.envs import Variant
from policies.history import History
from policies.ood import DeepSVDD, KNNDetector, OODDetector
from policies.projection import ProjectionConfig, Projector

DetectorKind = Literal["deep-svdd", "knn"]
DETECTORS: tuple[DetectorKind, ...] = ("deep-svdd", "knn")

GOAL_RELATIVE = ((1.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, -1.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
"""[x, y, gx, gy] -> [x - gx, y - gy, gx, gy]: d compares where the robot is *relative to its goal*."""
GOAL_WEIGHT = 0.5
"""Weight of the absolute goal in d, after standardising: it only breaks ties between similar offsets."""
DEFAULT_PROJECTION = ProjectionConfig(
    metric="l1", weights=(1.0, 1.0, GOAL_WEIGHT, GOAL_WEIGHT), transform=GOAL_RELATIVE
)


@dataclass
class Bundle:
    variant: Variant
    actor: NumpyActor
    history: History
    svdd: DeepSVDD
    knn_threshold: float
    projection: ProjectionConfig = DEFAULT_PROJECTION
    projector: Projector = field(init=False)

    def __post_init__(self) -> None:
        for name, dim in (("history", self.history.state_dim), ("detector", self.svdd.state_dim)):
            if dim != self.actor.state_dim:
                raise ArtefactError(
                    f"{name} of variant {self.variant!r} has state dimension {dim}, the policy {self.actor.state_dim}"
                )
        self.projector = Projector(self.history.states, self.projection)

    def detector(self, kind: DetectorKind = "deep-svdd") -> OODDetector:
        if kind == "deep-svdd":
            return self.svdd
        if kind == "knn":
            # Calibrated at fit time on held-out episodes: D's own states would all score 0 here.
            if np.isnan(self.knn_threshold):
                raise ArtefactError(
                    f"the kNN threshold of {self.variant!r} was calibrated for another projection; "
                    f"run `ioda fit-ood --variant {self.variant}`"
                )
            return KNNDetector(self.projector, threshold=self.knn_threshold, quantile=self.svdd.quantile)
        raise ArtefactError(f"unknown detector {kind!r}; expected one of {', '.join(DETECTORS)}")

    def controller(self, condition: str, detector: DetectorKind = "deep-svdd") -> Controller:
        try:
            return make_controller(condition, self.actor, self.detector(detector), self.projector)
        except ValueError as exc:
            raise ArtefactError(str(exc)) from exc


def load_actor(path: Path) -> NumpyActor:
    from stable_baselines3 import SAC

    try:
        return NumpyActor.from_sb3(SAC.load(path, device="cpu"))
    except Exception as exc:  # a zip that hashes right but does not unpickle is still corrupt
        raise ArtefactError(f"cannot load policy checkpoint {path}: {exc}") from exc


def load_bundle(variant: str, root: Path = ARTEFACTS_DIR, projection: ProjectionConfig = DEFAULT_PROJECTION) -> Bundle:
    """Load every artefact of a variant, each verified against the manifest."""
    v = check_variant(variant)
    manifest = Manifest(root)
    actor = load_actor(manifest.verified(v, "policy"))
    history = History.load(manifest.verified(v, "history"))
    svdd = DeepSVDD.load(manifest.verified(v, "detector"))
    detector = manifest.entry(v, "detector")
    knn_threshold = float(detector["knn_threshold"])
    if _jsonable(dataclasses.asdict(projection)) != detector.get("projection"):
        # The kNN threshold is a distance in the projection's metric: another metric makes it meaningless.
        knn_threshold = float("nan")
    return Bundle(v, actor, history, svdd, knn_threshold, projection)


def _jsonable(value: object) -> object:
    return json.loads(json.dumps(value))
