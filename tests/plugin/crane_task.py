"""A third, tiny task that lives in the tests: a gantry crane drives its trolley to a goal while the participant
lowers and raises its hook. Nothing of it is in ``policies/``, ``study/``, ``server/`` or ``analysis/``: it reaches
the platform only as a task module (``IODA_TASKS=tests.plugin.crane_task``), which is the point of it.

State ``[x, y, hook, goal_x, goal_y]`` (metres; hook 0 = up, 1 = down); actions ``[vx, vy, hook rate]``; subgoals are
drop points, each reached when the trolley is over it with the hook down.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policies.envs.lockstep import SPEC_LIMIT, LockStep, StepResult
from policies.layouts import Layouts
from policies.projection import ProjectionConfig
from policies.tasks import Component, Measure, Plane, Task
from policies.users import UserConfig

ENV_ID = "tests/Crane-v0"


@dataclass(frozen=True)
class CraneSpec:
    half: float = 1.0
    max_step: float = 0.05
    hook_step: float = 0.2
    tolerance: float = 0.15
    max_episode_steps: int = 60


SPEC = CraneSpec()


class CraneVec(LockStep):
    ROWS: ClassVar[tuple[str, ...]] = ("pos", "hook", "goal", "t", "done", "at_goal", "success", "path_length")
    PADDED: ClassVar[dict[str, Any]] = {"subgoals": np.nan, "has_subgoal": False, "reached": True}

    def __init__(self, variant: str, spec: CraneSpec = SPEC, *, max_steps: int | None = SPEC_LIMIT) -> None:
        self.variant, self.spec = variant, spec
        self.max_steps = spec.max_episode_steps if max_steps == SPEC_LIMIT else max_steps

    def reset(self, starts: np.ndarray, goals: np.ndarray, subgoals: np.ndarray | None = None, *,
              novel: bool | None = None) -> np.ndarray:
        starts = np.asarray(starts, float)
        n = len(starts)
        self.pos, self.goal = starts[:, :2].copy(), np.asarray(goals, float).copy()
        self.hook = starts[:, 2].copy() if starts.shape[1] > 2 else np.zeros(n)
        self.subgoals = np.zeros((n, 0, 2)) if subgoals is None else np.asarray(subgoals, float)
        self.has_subgoal = ~np.isnan(self.subgoals[..., 0])
        self.reached = ~self.has_subgoal
        self.novel = self.subgoals.shape[1] > 0 if novel is None else novel
        self.t = np.zeros(n, dtype=np.int64)
        self.done, self.at_goal, self.success = (np.zeros(n, dtype=bool) for _ in range(3))
        self.path_length = np.zeros(n)
        return self.obs()

    def state(self) -> np.ndarray:
        return np.column_stack([self.pos, self.hook, self.goal])

    def obs(self) -> np.ndarray:
        return self.state().astype(np.float32)

    def step(self, actions: np.ndarray) -> StepResult:
        active = ~self.done
        act = np.where(active[:, None], np.clip(np.asarray(actions, float), -1, 1), 0.0)
        new = np.clip(self.pos + act[:, :2] * self.spec.max_step, -self.spec.half, self.spec.half)
        self.path_length += np.linalg.norm(new - self.pos, axis=1)
        self.pos, self.hook = new, np.clip(self.hook + act[:, 2] * self.spec.hook_step, 0.0, 1.0)
        if self.subgoals.shape[1]:
            over = np.linalg.norm(self.pos[:, None] - self.subgoals, axis=2) <= self.spec.tolerance
            self.reached |= over & (self.hook[:, None] > 0.5) & self.has_subgoal & active[:, None]
        at_goal = (np.linalg.norm(self.pos - self.goal, axis=1) <= self.spec.tolerance) & active
        self.t += active
        limit = np.inf if self.max_steps is None else self.max_steps
        truncated = active & ~at_goal & (self.t >= limit)
        self.at_goal |= at_goal
        self.success |= at_goal & self.reached.all(axis=1)
        self.done |= at_goal | truncated
        reward = -np.linalg.norm(self.pos - self.goal, axis=1)
        return StepResult(self.obs(), np.where(active, reward, 0.0), at_goal, truncated, active)

    def resume(self, states: np.ndarray) -> None:
        states = np.asarray(states, float).reshape(-1, 5)
        for s in states:  # replaying the hook and the trolley is enough to know which drops were made
            over = np.linalg.norm(s[:2] - self.subgoals[0], axis=1) <= self.spec.tolerance
            self.reached[0] |= over & (s[2] > 0.5) & self.has_subgoal[0]
        self.pos[0], self.hook[0], self.t[0] = states[-1, :2], states[-1, 2], len(states)
        self.at_goal[0] = bool(np.linalg.norm(self.pos[0] - self.goal[0]) <= self.spec.tolerance)
        self.success[0] = self.at_goal[0] and bool(self.reached[0].all())


class CraneEnv(gym.Env[np.ndarray, np.ndarray]):
    """The crane as a gymnasium env (a batch of one of :class:`CraneVec`), for SAC.

    ## Action Space
    ``Box(-1, 1, (3,))``: trolley velocity (x, y) and hook rate.
    ## Observation Space
    ``Box(-1, 1, (5,))``: ``[x, y, hook, goal x, goal y]``.
    ## Rewards
    ``-||p - g||`` every step.
    ## Version History
    - v0: the tests' own.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, variant: str = "crane-plain") -> None:
        self._vec = CraneVec(variant, max_steps=None)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(5,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        start = np.concatenate([self.np_random.uniform(-0.8, 0.8, 2), [0.0]])
        return self._vec.reset(start[None], self.np_random.uniform(-0.8, 0.8, (1, 2)))[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._vec.done[:] = False
        res = self._vec.step(np.asarray(action, float)[None])
        return res.obs[0], float(res.reward[0]), bool(res.terminated[0]), False, {}


class HookUser:
    """Lowers the hook over the next drop point it has not made, raises it elsewhere."""

    def __init__(self, config: UserConfig = UserConfig(), spec: CraneSpec = SPEC) -> None:
        self.spec = spec

    def reset(self) -> None:
        pass

    def act(self, env: CraneVec) -> np.ndarray:
        out = np.zeros((env.n, 3))
        pending = ~env.reached
        nxt = np.where(pending.any(axis=1), np.argmax(pending, axis=1), -1)
        for i in range(env.n):
            over = nxt[i] >= 0 and np.linalg.norm(env.pos[i] - env.subgoals[i, nxt[i]]) <= self.spec.tolerance
            out[i, 2] = 1.0 if over else -1.0
        return out


class Crane(Task):
    name: ClassVar[str] = "crane"
    env_id: ClassVar[str] = ENV_ID
    variants: ClassVar[tuple[str, ...]] = ("crane-plain",)
    state: ClassVar[tuple[Component, ...]] = (
        Component("x", "m", "trolley x"),
        Component("y", "m", "trolley y"),
        Component("hook", "1", "hook height, 0 up, 1 down"),
        Component("goal_x", "m", "goal x"),
        Component("goal_y", "m", "goal y"),
    )
    position: ClassVar[tuple[int, int]] = (0, 1)
    goal: ClassVar[tuple[int, int]] = (3, 4)
    start: ClassVar[tuple[int, ...]] = (0, 1, 2)
    axes: ClassVar[tuple[Component, ...]] = (
        Component("x", "1", "trolley velocity x"),
        Component("y", "1", "trolley velocity y"),
        Component("hook", "1", "hook rate"),
    )
    participant_axes: ClassVar[tuple[str, ...]] = ("hook",)
    default_user_axes: ClassVar[tuple[str, ...]] = ("hook",)
    plane: ClassVar[Plane] = Plane(((-1, -1), (1, 1)), ((-1, -1), (1, 1)), 0.15, 0.15, ("x", "y"), "drop point")
    projections: ClassVar[dict[str, ProjectionConfig]] = {
        "raw-l1": ProjectionConfig(standardise=False),
        "standardised": ProjectionConfig(),
    }
    default_projection: ClassVar[str] = "raw-l1"
    measures: ClassVar[dict[str, Measure]] = {
        "hook_down_share": Measure("hook down", "share of steps", "lower", "steps with the hook lowered, per trial")
    }
    trained_step: ClassVar[float] = SPEC.max_step
    step_bounds: ClassVar[tuple[float, float]] = (0.005, 0.1)
    spec: ClassVar[CraneSpec] = SPEC

    def spec_at(self, step_length: float) -> CraneSpec:
        return replace(SPEC, max_step=step_length)

    def vector_env(self, variant: str, spec: Any = None, *, max_steps: int | None = SPEC_LIMIT) -> CraneVec:
        return CraneVec(variant, spec or SPEC, max_steps=max_steps)

    def autonomous_tasks(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        return np.column_stack([rng.uniform(-0.8, 0.8, (n, 2)), np.zeros(n)]), rng.uniform(-0.8, 0.8, (n, 2))

    def novel_layouts(self, n: int, seed: int, **options: Any) -> Layouts:
        starts, goals = self.autonomous_tasks(np.random.default_rng(seed), n)
        return Layouts(starts, ((starts[:, :2] + goals) / 2)[:, None, :], goals)

    def scripted_user(self, config: UserConfig = UserConfig(), spec: Any = None) -> HookUser:
        return HookUser(config, spec or SPEC)

    def move(self, positions: np.ndarray, actions: np.ndarray, spec: Any = None) -> np.ndarray:
        s = spec or SPEC
        return np.clip(positions + np.clip(actions[..., :2], -1, 1) * s.max_step, -s.half, s.half)

    def layout_problems(self, start: Sequence[float], goal: Sequence[float], subgoals: Sequence[Sequence[float]],
                        *, practice: bool) -> list[tuple[tuple[str | int, ...], str]]:
        out: list[tuple[tuple[str | int, ...], str]] = []
        if len(start) not in (2, 3):
            out.append((("start",), "must be [x, y] or [x, y, hook]"))
        for loc, point in ((("goal",), goal), *((("subgoals", i), p) for i, p in enumerate(subgoals))):
            if len(point) != 2 or max(abs(v) for v in point) > SPEC.half:
                out.append((loc, f"must be a point [x, y] on the crane's rails (±{SPEC.half:g} m)"))
        return out

    def layout_arrays(self, start: Sequence[float], goal: Sequence[float],
                      subgoals: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.asarray(start, float)
        first = s if len(s) == 3 else np.append(s, 0.0)
        return first, np.asarray(goal, float), np.asarray(subgoals, float).reshape(-1, 2)

    def at_goal(self, states: np.ndarray, spec: Any = None) -> np.ndarray:
        s = np.asarray(states)
        return np.linalg.norm(s[..., :2] - s[..., 3:5], axis=-1) <= (spec or SPEC).tolerance

    def success_step(self, states: np.ndarray, start: np.ndarray, goal: np.ndarray, subgoals: np.ndarray,
                     spec: Any = None) -> int | None:
        env = self.vector_env(self.variants[0], spec, max_steps=None)
        drops = np.asarray(subgoals, float).reshape(1, -1, 2)
        env.reset(np.append(start, 0.0)[None], np.asarray(goal, float)[None], drops)
        for t in range(len(states)):
            env.resume(states[: t + 1])
            if env.success[0]:
                return t
        return None

    def trial_measures(self, states: np.ndarray, subgoals: np.ndarray, spec: Any = None) -> dict[str, float]:
        return {"hook_down_share": float((np.asarray(states)[:, 2] > 0.5).mean())}

    def episode_measures(self, env: Any) -> dict[str, Any]:
        return {}

    def ood_queries(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.column_stack([rng.uniform(-0.8, 0.8, (n, 2)), np.ones(n), rng.uniform(-0.8, 0.8, (n, 2))])


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="tests.plugin.crane_task:CraneEnv", max_episode_steps=SPEC.max_episode_steps)
TASK = Crane()
