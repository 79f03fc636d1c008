"""The live view of one participant: their scene as they see it, from the step log, plus the imagined state.

It follows the participant's row (phase and step) and the steps of their running trial as the writer commits them
(every ``IODA_WRITER__FLUSH_INTERVAL_MS``, 100 ms by default), so it works whichever instance holds the participant
and costs their session nothing: no lock of theirs is taken, no message of their scene is read.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import viser
from sqlalchemy import select

from server.console import drawing
from server.console.viewer import ViewerThread
from server.db.models import Participant, Prediction, Step, Trial
from server.platform import Platform, PlatformError
from server.scene.participant import mark_ready
from server.scene.tasks import ConsoleView
from study.definition import Layout, PredictionTrial
from study.plan import PlanPosition, PlanStep, Rollout, build_plan

POLL_S = 0.1
"""How often the view reads the log: the writer's flush interval, so each read finds about two new steps."""
STEERING = ("practice", "teleop")


def _fmt(value: float | None, sign: bool = True) -> str:
    if value is None or not np.isfinite(value):
        return "–"
    return f"{value:+.2f}" if sign else f"{value:.3g}"


class LiveView(ViewerThread):
    def __init__(self, client: viser.ClientHandle, platform: Platform, participant_id: int) -> None:
        super().__init__(client)
        self.platform = platform
        self.pid = participant_id
        client.gui.configure_theme(show_logo=False, show_share_button=False, control_width="medium")
        client.gui.main_panel.dock_right()
        mark_ready(client.gui)
        self.status = client.gui.add_markdown("Loading…")
        self.detail = client.gui.add_markdown(" ")
        self._plan: tuple[tuple[str, ...], list[PlanStep]] | None = None

    # -- reading ------------------------------------------------------------------------------------
    def _row(self) -> dict[str, Any] | None:
        with self.platform.sessions() as s:
            p = s.get(Participant, self.pid)
            if p is None:
                return None
            return {
                "phase": p.phase,
                "index": p.step_index,
                "status": p.status,
                "slug": p.study.slug,
                "order": tuple(p.condition_order or ()),
                "preview": p.preview,
            }

    def _step(self, row: dict[str, Any]) -> tuple[int, PlanStep]:
        runtime = self.platform.study(row["slug"])
        if self._plan is None or self._plan[0] != row["order"]:
            self._plan = (row["order"], build_plan(runtime.definition, list(row["order"])))  # type: ignore[arg-type]
        plan = self._plan[1]
        offset = PlanPosition(row["phase"], row["index"]).locate(plan)
        return offset, plan[offset]

    def _trial(self, offset: int, kind: str) -> int | None:
        with self.platform.sessions() as s:
            return s.scalar(
                select(Trial.id).where(Trial.participant_id == self.pid, Trial.plan_index == offset, Trial.kind == kind)
            )

    def _steps(self, trial_id: int, after: int) -> list[Any]:
        with self.platform.sessions() as s:
            return list(
                s.execute(
                    select(
                        Step.t.label("n"),
                        Step.next_state,
                        Step.user_action,
                        Step.ood,
                        Step.ood_score,
                        Step.imagined_state,
                    )
                    .where(Step.trial_id == trial_id, Step.t > after)
                    .order_by(Step.t)
                )
            )

    # -- the loop -----------------------------------------------------------------------------------
    def run(self) -> None:
        shown: tuple[Any, ...] | None = None
        while not self.stopped.is_set():
            row = self._row()
            if row is None:
                self.status.content = "**This participant no longer exists** (withdrawn)."
                self.client.scene.reset()
                return
            try:
                offset, step = self._step(row)
            except (PlatformError, KeyError, ValueError):
                self.status.content = "This participant's study or step is not available on this server."
                self.stopped.wait(1.0)
                continue
            key = (row["phase"], row["index"])
            if key != shown:
                shown = key
                self._follow(row, offset, step)  # returns when the participant's step changes (or the view stops)

    def _head(self, row: dict[str, Any], step: PlanStep) -> str:
        who = f"**Participant {self.pid}**" + (" (preview)" if row["preview"] else "")
        where = f"{row['phase']} · {step.progress}"
        cond = f" · condition **{step.condition}**" + (f", block {step.block + 1}" if step.block is not None else "")
        state = "" if row["status"] == "active" else f" · {row['status']}"
        return f"{who}{state}\n\n{where}{cond if step.condition else ''}"

    def _moved_on(self, key: tuple[str, int]) -> bool:
        row = self._row()
        return row is None or (row["phase"], row["index"]) != key

    def _follow(self, row: dict[str, Any], offset: int, step: PlanStep) -> None:
        self.status.content = self._head(row, step)
        key = (row["phase"], row["index"])
        runtime = self.platform.study(row["slug"])
        words = (runtime.definition.vocabulary.subgoal, runtime.definition.vocabulary.goal)
        task = runtime.task.task
        payload = step.payload
        if isinstance(payload, Rollout):
            episode = runtime.task.episode_for(payload.seed, runtime.definition.familiarisation.min_steps)
            states = runtime.task.rollout(episode)
            first = states[0]
            drawn = drawing.view(
                self.client, task.name, first[list(task.start)], task.goals(first), (), words, trail=False
            )
            if drawn is not None:
                drawn.trail(task.positions(states), "rollout")
            self.detail.content = (
                f"Watching familiarisation rollout (episode {episode}, {len(states) - 1} steps) in their scene."
            )
        elif isinstance(payload, PredictionTrial):
            shown = drawing.view(
                self.client, task.name, payload.start, payload.goal, payload.subgoals, words, trail=False
            )
            name = runtime.definition.user_axes[0]
            command = float(dict(payload.user_command).get(name, 0.0))
            if shown is not None:
                shown.show(task.state_of(payload.start, payload.goal), command=command, reached=(), imagined=None)
            self.detail.content = (
                f"Asked where the robot is after {payload.steps_ahead} steps (command {command:+.2f} on {name})."
            )
            if shown is not None:
                self._prediction(shown, offset, key)
                return
        elif isinstance(payload, Layout) and step.phase in STEERING:
            self._steering(row, step, offset, view_args=(payload, words), key=key)
            return
        else:
            self.client.scene.reset()
            self.detail.content = "On a page (not in the scene): nothing to draw until their next scene step."
        while not self.stopped.wait(POLL_S * 5):
            if self._moved_on(key):
                return

    def _prediction(self, view: ConsoleView, offset: int, key: tuple[str, int]) -> None:
        drawn = False
        while not self.stopped.wait(POLL_S * 3):
            if not drawn:
                trial_id = self._trial(offset, "prediction")
                with self.platform.sessions() as s:
                    found = (
                        s.scalars(select(Prediction).where(Prediction.trial_id == trial_id)).first()
                        if trial_id
                        else None
                    )
                    if found is not None:
                        view.prediction(found.clicked, found.true_outcome)
                        self.detail.content += f"\n\nClicked {found.clicked}; error {_fmt(found.error, False)} m."
                        drawn = True
            if self._moved_on(key):
                return

    def _steering(
        self, row: dict[str, Any], step: PlanStep, offset: int, view_args: tuple[Any, Any], key: tuple[str, int]
    ) -> None:
        layout, words = view_args
        runtime = self.platform.study(row["slug"])
        threshold = float(runtime.task.bundle.svdd.threshold)
        axis = runtime.task.partition.axes.index(runtime.definition.user_axes[0])
        task = runtime.task.task
        view = drawing.view(self.client, task.name, layout.start, layout.goal, layout.subgoals, words, trail=True)
        if view is None:
            while not self.stopped.wait(POLL_S * 5):
                if self._moved_on(key):
                    return
            return
        self.detail.content = "Countdown: the trial has not logged a step yet."
        trial_id, last_t, path = None, 0, np.asarray([layout.start[:2]], float)
        states = np.zeros((0, len(task.state)))  # the state after each step drawn so far (a pot's water)
        checked = 0.0
        while not self.stopped.wait(POLL_S):
            if trial_id is None:
                trial_id = self._trial(offset, step.phase)
                if trial_id is None:
                    if self._moved_on(key):
                        return
                    continue
            new = self._steps(trial_id, last_t)
            if new and last_t == 0 and len(new) > 2:  # opened mid-trial: the trail so far in one node
                path = np.vstack([path, [task.positions(r.next_state) for r in new[:-1]]])
                states = np.asarray([r.next_state for r in new[:-1]], float)
                view = drawing.view(
                    self.client, task.name, layout.start, layout.goal, layout.subgoals, words, trail=True, path=path
                )
                assert view is not None
                new = new[-1:]
            for r in new:
                state = np.asarray(r.next_state, float)
                path = np.vstack([path, [task.positions(state)]])
                states = np.vstack([states, [state]])
                imagined = r.imagined_state if r.ood and r.imagined_state else None
                command = float(r.user_action[axis]) if r.user_action else None
                reached, fill = drawing.progress(task.name, states, layout.subgoals, runtime.task.spec)
                view.show(state, command=command, reached=reached, imagined=imagined, fill=fill)
                last_t = r.n
            if new:
                r = new[-1]
                flag = "**OOD**" if r.ood else "in distribution"
                self.detail.content = (
                    f"Step {r.n} · command {_fmt(r.user_action[axis] if r.user_action else None)} · "
                    f"{flag} (score {'–' if r.ood_score is None else f'{r.ood_score:.3g}'}, threshold {threshold:.3g})"
                    + (
                        " · the purple ghost is the imagined state the policy acts on"
                        if r.ood and r.imagined_state
                        else ""
                    )
                )
            now = time.monotonic()
            if now - checked > 0.5:  # the participant's step, twice a second: a trial's end is seen within it
                checked = now
                if self._moved_on(key):
                    return
