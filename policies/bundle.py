"""A task bundle: the policy, its history D, the detectors and the projection, loaded and checked."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from policies.actor import NumpyActor
from policies.artefacts import ARTEFACTS_DIR, ArtefactError, Manifest, check_variant
from policies.controllers import Controller, make_controller
from policies.history import History
from policies.ood import DeepSVDD, KNNDetector, OODDetector
from policies.projection import ProjectionConfig, Projector
from policies.tasks import Task, default_task, task_of
from policies.tasks.goal_nav_2d import GOAL_RELATIVE as GOAL_RELATIVE  # the default task's, where they always were
from policies.tasks.goal_nav_2d import GOAL_WEIGHT as GOAL_WEIGHT
from policies.tasks.goal_nav_2d import PROJECTIONS as PROJECTIONS

DetectorKind = Literal["deep-svdd", "knn"]
DETECTORS: tuple[DetectorKind, ...] = ("deep-svdd", "knn")

ProjectionName = str
"""A task's named distance (``Task.projections``): ``raw-l1`` and ``goal-relative`` for both shipped tasks."""
DEFAULT_PROJECTION_NAME: ProjectionName = "raw-l1"
"""The paper's: goal-relative was not better across seeds and subgoal distances (README, Figure 1)."""
DEFAULT_PROJECTION = PROJECTIONS[DEFAULT_PROJECTION_NAME]


def projection_named(name: str, task: Task | None = None) -> ProjectionConfig:
    """The task's (default: goal navigation's) projection of that name."""
    named = (task or default_task()).projections
    if name not in named:
        raise ArtefactError(f"unknown projection {name!r}; expected one of {', '.join(named)}")
    return named[name]


def independent_of(name: ProjectionName, task: Task | None = None) -> ProjectionName:
    """The distance the other projection uses: what an expectation error that is not circular builds W on."""
    return next(other for other in (task or default_task()).projections if other != name)


@dataclass
class Bundle:
    variant: str
    actor: NumpyActor
    history: History
    svdd: DeepSVDD
    knn_threshold: float
    projection: ProjectionConfig = DEFAULT_PROJECTION
    seed: int = 0
    """The training seed of the policy (and of its D and detector)."""
    projector: Projector = field(init=False)

    def __post_init__(self) -> None:
        for name, dim in (("history", self.history.state_dim), ("detector", self.svdd.state_dim)):
            if dim != self.actor.state_dim:
                raise ArtefactError(
                    f"{name} of variant {self.variant!r} has state dimension {dim}, the policy {self.actor.state_dim}"
                )
        self.projector = self.project_onto(self.history, self.projection)

    @property
    def task(self) -> Task:
        return task_of(self.variant)

    @staticmethod
    def project_onto(history: History, projection: ProjectionConfig) -> Projector:
        """The projection onto ``history`` (all of D, or what one participant watched)."""
        return Projector(history.states, projection, episode=history.episode)

    def detector(self, kind: DetectorKind = "deep-svdd") -> OODDetector:
        if kind == "deep-svdd":
            return self.svdd
        if kind == "knn":
            # Calibrated at fit time on held-out episodes: D's own states would all score 0 here.
            if np.isnan(self.knn_threshold):
                raise ArtefactError(
                    f"the kNN threshold of {self.variant!r} seed {self.seed} was calibrated for another projection; "
                    f"run `ioda fit-ood --variant {self.variant} --policy-seeds {self.seed}`"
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


def load_bundle(
    variant: str, root: Path = ARTEFACTS_DIR, projection: ProjectionConfig | None = None, seed: int = 0
) -> Bundle:
    """Load every artefact of a variant's training seed (seed 0: the study's), each verified against the manifest.

    ``projection``: IODA's distance, by default its task's default one.
    """
    v = check_variant(variant)
    task = task_of(v)
    projection = projection or task.projections[task.default_projection]
    manifest = Manifest(root)
    actor = load_actor(manifest.verified(v, "policy", seed))
    history = History.load(manifest.verified(v, "history", seed))
    svdd = DeepSVDD.load(manifest.verified(v, "detector", seed))
    threshold = knn_threshold(manifest.entry(v, "detector", seed), projection, task)
    return Bundle(v, actor, history, svdd, threshold, projection, seed)


def knn_threshold(detector: dict[str, Any], projection: ProjectionConfig, task: Task | None = None) -> float:
    """The kNN threshold calibrated for ``projection``, NaN if none was: it is a distance in that metric."""
    wanted = _jsonable(dataclasses.asdict(projection))
    by_name: dict[str, float] = detector.get("knn_thresholds", {})
    for name, config in (task or default_task()).projections.items():
        if _jsonable(dataclasses.asdict(config)) == wanted and name in by_name:
            return float(by_name[name])
    return float(detector["knn_threshold"]) if wanted == detector.get("projection") else float("nan")


def _jsonable(value: object) -> object:
    return json.loads(json.dumps(value))
