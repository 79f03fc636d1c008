"""The task interface: everything the study platform needs to know about a task, declared by one module per task.

A task module (``policies/tasks/<task>.py``, or any importable module named in ``IODA_TASKS``) defines ``TASK``, an
instance of a :class:`Task` subclass. The subclass declares the data (gymnasium id, state layout with units, action
axes and which a participant may own, the plane a top-down view draws, the projections, the task's measures) and
implements the methods (its vectorised env, the layouts of novel tasks and of studies, the scripted user, the
success test, the measures). ``study/``, ``server/`` and ``analysis/`` reach a task only through this interface; the
registry (:mod:`policies.tasks`) maps a study's ``task:`` to it. A subclass that leaves out a member fails when it
is defined, with one line naming what is missing (:class:`TaskInterfaceError`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from policies.layouts import Layouts
from policies.partition import Partition
from policies.projection import ProjectionConfig
from policies.users import UserConfig

Loc = tuple[str | int, ...]
"""A field path inside a layout, e.g. ``("subgoals", 0, 1)``."""
FULL = 1.0 - 1e-9
"""A subgoal whose progress (:meth:`Task.subgoal_progress`) reaches this is reached (sums of a flow round)."""


class TaskInterfaceError(ValueError):
    """A task module that does not satisfy the interface (or clashes with another): one line naming what."""


@dataclass(frozen=True)
class Component:
    """One component of the state or one action axis: its column name in the tables, unit and meaning."""

    name: str
    unit: str
    label: str


@dataclass(frozen=True)
class Measure:
    """What a column of the measures table means."""

    label: str
    unit: str
    better: str
    """``higher`` or ``lower``: which direction is the better outcome."""
    definition: str = ""


@dataclass(frozen=True)
class Plane:
    """The task's plane as a top-down view draws it (metres)."""

    workspace: tuple[tuple[float, float], tuple[float, float]]
    """Low and high corners of the area the policy was trained in, drawn gray."""
    arena: tuple[tuple[float, float], tuple[float, float]]
    """Low and high corners of where the robot can be (it is clipped to this)."""
    goal_radius: float
    subgoal_radius: float
    axis_labels: tuple[str, str]
    """A study figure's x and y labels (who steers which)."""
    subgoal_label: str
    """What a legend calls a subgoal (``subgoal (outside the workspace)``, ``flower pot``)."""
    workspace_label: str = "workspace"
    click_bound: float = 4.0
    """A prediction is a point on the plane within ±this of the origin, on both axes."""


class TaskUser(Protocol):
    """A scripted user of the task, batched over episodes."""

    def reset(self) -> None: ...

    def act(self, env: Any) -> np.ndarray:
        """A full (n, axes) command for the episodes of a vector env; the partition keeps the user's axes."""
        ...


def required(fn: Any) -> Any:
    """Marks a method every implementation of an interface must have (checked when a subclass is defined)."""
    fn.__required__ = True
    return fn


def check_interface(cls: type, base: type, what: str) -> None:
    """Raise one line naming every class attribute ``base`` declares and every ``@required`` method it has that
    ``cls`` lacks: an interface is satisfied when the subclass is defined, or the import fails there."""
    missing = [n for n in base.__annotations__ if not hasattr(cls, n)]
    missing += [n for n in vars(base) if getattr(getattr(cls, n, None), "__required__", False)]
    if missing:
        raise TaskInterfaceError(
            f"{what} {cls.__module__}.{cls.__name__} does not satisfy the {what} interface: "
            f"missing {', '.join(missing)}"
        )


class Task:
    """A task of the platform. Subclasses set every class attribute below and implement every ``@required`` method.

    Units are the task's own (the state's components say which); one step is one control tick.
    """

    name: ClassVar[str]
    """The study YAML's ``task:`` value (``goal-nav-2d``)."""
    env_id: ClassVar[str]
    """The gymnasium id its policies are trained on."""
    variants: ClassVar[tuple[str, ...]]
    """The training variants; a variant's name is unique across tasks (the artefacts are filed under it)."""
    state: ClassVar[tuple[Component, ...]]
    """The observation, component by component (names become the tidy tables' columns)."""
    position: ClassVar[tuple[int, int]]
    """The state's components that are the robot's position on the plane (paths, clicks, expectation errors)."""
    goal: ClassVar[tuple[int, int]]
    """The state's components that are the goal."""
    start: ClassVar[tuple[int, ...]]
    """The state's components a layout's ``start`` sets, in order."""
    axes: ClassVar[tuple[Component, ...]]
    """The action axes, each in [-1, 1]."""
    participant_axes: ClassVar[tuple[str, ...]]
    """The axes a participant may own; the policy always keeps at least one axis."""
    default_user_axes: ClassVar[tuple[str, ...]]
    plane: ClassVar[Plane]
    projections: ClassVar[Mapping[str, ProjectionConfig]]
    """The named distances of IODA's projection (the features and weights), ``default_projection`` first."""
    default_projection: ClassVar[str]
    measures: ClassVar[Mapping[str, Measure]]
    """The task's own per-trial measures, beyond success, times, path length and OOD steps (may be empty)."""
    trained_step: ClassVar[float]
    """Metres per tick at full command that the policies were trained with."""
    step_bounds: ClassVar[tuple[float, float]]
    """Metres per tick a study's pace may give."""
    trained_hz: ClassVar[float] = 20.0
    spec: Any
    """The task's fixed numbers (a frozen dataclass), at the trained pace."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        check_interface(cls, Task, "task")

    # -- derived from the declarations ------------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.state)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def robot_speed(self) -> float:
        """The trained pace in metres per second at full command (a study's default pace)."""
        return self.trained_step * self.trained_hz

    def partition(self, user_axes: Sequence[str] | None = None) -> Partition:
        return Partition(tuple(user_axes or self.default_user_axes), self.axis_names)

    def positions(self, states: np.ndarray) -> np.ndarray:
        """The robot's position on the plane of each state (..., d) -> (..., 2)."""
        return np.asarray(states, float)[..., list(self.position)]

    def goals(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states, float)[..., list(self.goal)]

    def state_of(self, start: Sequence[float], goal: Sequence[float]) -> np.ndarray:
        """The state a layout's start and goal make (its defaults filled in)."""
        full, g, _ = self.layout_arrays(start, goal, [])
        out = np.zeros(len(self.state))
        out[list(self.start)] = full
        out[list(self.goal)] = g
        return out

    def user_axis_problems(self, axes: Sequence[str]) -> list[tuple[Loc, str]]:
        """What is wrong with a study's ``user_axes`` for this task (paths relative to the field)."""
        problems: list[tuple[Loc, str]] = []
        known = ", ".join(self.axis_names)
        for i, axis in enumerate(axes):
            if axis not in self.axis_names:
                problems.append(((i,), f"unknown axis {axis!r}; the axes of {self.name} are {known}"))
            elif axis not in self.participant_axes:
                allowed = ", ".join(self.participant_axes)
                problems.append(((i,), f"a participant may not own {axis!r} in {self.name}; they may own {allowed}"))
        if not problems and len(set(axes)) >= len(self.axes):
            problems.append(((), f"the policy must keep at least one axis; the participant cannot control all of "
                             f"{self.axis_names}"))
        return problems

    def subgoal_progress(self, states: np.ndarray, subgoals: np.ndarray, spec: Any = None) -> np.ndarray:
        """How far along each subgoal is after each step of a logged trial, (T, K) in [0, 1], from its states after
        each step (T, d): here, reached (1) from the first step within ``plane.subgoal_radius`` on. A task whose
        subgoals fill up (a pot's water) says how full."""
        pos = self.positions(np.asarray(states, float).reshape(-1, len(self.state)))
        sg = np.asarray(subgoals, float).reshape(-1, np.asarray(subgoals).shape[-1] if len(subgoals) else 2)
        if not len(sg) or not len(pos):
            return np.zeros((len(pos), len(sg)))
        near = np.linalg.norm(pos[:, None, :] - sg[None, :, :2], axis=2) <= self.plane.subgoal_radius
        return np.maximum.accumulate(near, axis=0).astype(float)

    # -- what every task implements ---------------------------------------------------------------------------
    @required
    def spec_at(self, step_length: float) -> Any:
        """The spec at a study's pace: ``step_length`` metres per tick at full command, every rate scaled alike."""
        raise NotImplementedError

    @required
    def vector_env(self, variant: str, spec: Any = None, *, max_steps: int | None = -1) -> Any:
        """A lock-step vector env (:class:`policies.envs.lockstep.LockStep`) of the variant; ``max_steps`` -1 is
        the training episode's limit, None never truncates (a study trial)."""
        raise NotImplementedError

    @required
    def autonomous_tasks(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(starts, goals) of autonomous episodes in the familiar area: D's rollouts and held-out evaluation."""
        raise NotImplementedError

    @required
    def novel_layouts(self, n: int, seed: int, **options: Any) -> Layouts:
        """``n`` novel tasks the scripted user can do, for simulation, benchmarks and figures."""
        raise NotImplementedError

    @required
    def scripted_user(self, config: UserConfig = UserConfig(), spec: Any = None) -> TaskUser:
        raise NotImplementedError

    @required
    def move(self, positions: np.ndarray, actions: np.ndarray, spec: Any = None) -> np.ndarray:
        """T(s, a) on the robot's position (..., 2): W's model of where the robot goes (the expectation error's)."""
        raise NotImplementedError

    @required
    def layout_problems(
        self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]], *, practice: bool
    ) -> list[tuple[Loc, str]]:
        """What is wrong with a study layout (paths relative to the layout); ``practice``: the practice try's."""
        raise NotImplementedError

    @required
    def layout_arrays(
        self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A valid layout as a vector env's reset takes it: start (S,), goal (2,), subgoals (K, E), defaults filled."""
        raise NotImplementedError

    @required
    def at_goal(self, states: np.ndarray, spec: Any = None) -> np.ndarray:
        """Per state (..., d): is the robot within the goal tolerance of the state's own goal? (D's misses.)"""
        raise NotImplementedError

    @required
    def success_step(self, states: np.ndarray, start: np.ndarray, goal: np.ndarray, subgoals: np.ndarray,
                     spec: Any = None) -> int | None:
        """From a logged trial's states after each step (T, d): the first step of success, else None."""
        raise NotImplementedError

    @required
    def trial_measures(self, states: np.ndarray, subgoals: np.ndarray, spec: Any = None) -> dict[str, float]:
        """The task's own measures (:attr:`measures`) of one logged trial, from its states after each step."""
        raise NotImplementedError

    @required
    def episode_measures(self, env: Any) -> dict[str, Any]:
        """The task's own measures of a simulated batch (its vector env once every episode is done)."""
        raise NotImplementedError

    @required
    def ood_queries(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """States the policy never saw, so that every IODA decision projects (the benchmark's worst case)."""
        raise NotImplementedError

    def trace(self, positions: np.ndarray) -> np.ndarray:
        """Where a top-down figure draws the robot at these positions (..., 2): the plane's coordinates."""
        return np.asarray(positions, float)

    def failures(self, env: Any, tails: Any, partition: Partition) -> dict[str, int]:
        """What a simulated batch's failed episodes were doing (optional; goal navigation's stuck state)."""
        return {}
