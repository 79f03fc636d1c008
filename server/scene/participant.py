"""One participant's scene, driven by its own thread through the scene phases of their plan.

The thread reads the session (under the participant's lock), renders with ``client.scene`` and
``client.gui`` only, and feeds the participant's input into the same study code the headless
runner uses. A disconnect or a newer tab stops it; the session itself lives on in the platform,
so the next connection resumes at the same step (a teleop trial at its last logged step, drawn
where it stopped, with its trail).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from functools import cached_property

import numpy as np
import viser

from server.platform import LiveSession, Platform
from server.scene.clock import Clocks, Job
from server.scene.render import PREDICTION, REACHED, label_sides, plane_point
from server.scene.tasks import TaskRenderer, renderer_for
from study.definition import Layout, PracticeTrial
from study.plan import Rollout
from study.records import StepRecord
from study.session import SessionError
from study.teleop import TeleopTrial, TrialView

log = logging.getLogger("ioda.scene")
SCENE_PHASES = ("familiarisation", "prediction", "practice", "teleop")
STEERING_PHASES = ("practice", "teleop")
HOLD_RELEASE_S = 0.15
"""A hold button counts as released this long after its last repeat (viser sends no release)."""
OUTCOME_PAUSE_S = 1.5
"""How long a trial's outcome stays on screen before the session moves on (and the page changes view)."""
READY_MARKER = "ioda-scene-ready"
SLIDER_OWNS_S = 0.3
"""After the participant moves the slider, the scene leaves it alone this long (their value wins over any echo)."""


def mark_ready(gui: viser.GuiApi) -> None:
    """The first thing every scene adds: the page shows viser's panel only once this marker is there, so viser's
    own default panel (server address, "Save Canvas", the scene tree) never flashes (see server/scene/proxy.py)."""
    gui.add_html(f'<span id="{READY_MARKER}" hidden></span>')


def time_left(steps_left: int, hz: float) -> str:
    """The panel's clock: whole seconds left, rounded up (it reads 0 only when the time is up)."""
    return f"Time left: **{math.ceil(max(steps_left, 0) / hz)} s**"


class ParticipantScene:
    def __init__(self, client: viser.ClientHandle, platform: Platform, live: LiveSession, clocks: Clocks) -> None:
        self.client = client
        self.clocks = clocks
        self.platform = platform
        self.live = live
        self.stopped = threading.Event()
        self.clicked: tuple[float, float] | None = None
        self._click_event = threading.Event()
        self._hold = (0.0, 0.0)  # (value, time of the last repeat)
        self._echoed: float | None = None  # the command last shown on the slider by the scene, not the participant
        self._slid_at = 0.0  # when the participant last moved the slider
        self.trial: TeleopTrial | None = None
        """The teleop or practice trial running now, if any (read-only for observers: tests, a live view)."""
        self.renderer: TaskRenderer = renderer_for(live.session.definition.task)
        """How the study's task is drawn (``server.scene.tasks``): the platform serves no task without one."""
        self._thread = threading.Thread(target=self._run, name=f"scene-{client.client_id}", daemon=True)
        self._build_gui()

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self, message: str | None = None, timeout: float = 5.0) -> None:
        self.stopped.set()
        self._click_event.set()
        with contextlib.suppress(Exception):  # a tab that lost the session keeps no live controls
            self._controls(False)
            self.timer.visible = False
        if message is not None:
            with contextlib.suppress(Exception):  # the client may already be gone; nothing left to tell
                self.status.content = message
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    # -- GUI ----------------------------------------------------------------------------------
    @cached_property
    def words(self) -> tuple[str, str]:
        """The study's words for a subgoal and the goal (its vocabulary)."""
        v = self.live.session.definition.vocabulary
        return v.subgoal, v.goal

    def _build_gui(self) -> None:
        gui = self.client.gui
        # Participants need none of viser's share and logo chrome. The panel docks at the right, beside
        # the canvas rather than over it, so the arena can fill the canvas.
        gui.configure_theme(show_logo=False, show_share_button=False, control_width="medium")
        gui.main_panel.dock_right()
        mark_ready(gui)
        self.status = gui.add_markdown("Loading…")
        self.timer = gui.add_markdown(" ", visible=False)
        slider_label, minus, plus = self.renderer.control_labels
        self.slider = gui.add_slider(slider_label, min=-1.0, max=1.0, step=0.05, initial_value=0.0)
        self.left = gui.add_button(minus)
        self.right = gui.add_button(plus)
        self.next_button = gui.add_button("Next", visible=False)
        self._controls(False)

        # async: viser runs it on its event loop right after storing the participant's value, where a plain
        # callback would wait in a thread pool while the scene might show the keys' command on the slider first.
        # (set_command only touches memory.)
        @self.slider.on_update
        async def _(event: viser.GuiEvent) -> None:
            if event.client is None:
                return  # the scene showing the keys' or a hold button's command on the slider, not the participant
            self._echoed = None
            self._slid_at = time.perf_counter()
            self.platform.set_command(self.live.token, float(self.slider.value))

        def holder(value: float) -> Callable[[object], None]:
            def hold(_: object) -> None:
                self._hold = (value, time.perf_counter())

            return hold

        self.left.on_hold(holder(-1.0), callback_hz=30.0)
        self.right.on_hold(holder(1.0), callback_hz=30.0)

        @self.next_button.on_click
        def _(_: object) -> None:
            self._click_event.set()

        @self.client.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            point = plane_point(event.ray_origin, event.ray_direction)
            if point is not None:
                self.clicked = point
                self._click_event.set()

        @self.client.camera.on_update
        def _(_: object) -> None:
            # No public camera lock: put the task's fixed view back whenever a drag, a key or a resized
            # canvas changed it.
            if not self.renderer.framed(self.client):
                self.renderer.frame(self.client)

    def _controls(self, visible: bool) -> None:
        for handle in (self.slider, self.left, self.right):
            handle.visible = visible

    def command(self) -> np.ndarray:
        """The participant's command now: a held button wins, else the slider or keyboard value."""
        value, at = self._hold
        if time.perf_counter() - at < HOLD_RELEASE_S:
            out = np.zeros(2)
            out[self.platform_axis] = value
            return out
        return self.live.command.copy()

    def _show_command(self, value: float) -> None:
        """One control state, shown in one place: the slider follows the keys and the hold buttons.

        While the slider itself is what the participant uses, it is left alone (echoing a command it has just
        changed would fight the drag); after a hold button it is put back to the command in force.
        """
        now = time.perf_counter()
        held = now - self._hold[1] < HOLD_RELEASE_S
        if not (held or self.live.from_keys or self._echoed is not None) or now - self._slid_at < SLIDER_OWNS_S:
            return
        if abs(self.slider.value - value) > 1e-9:
            self.slider.value = value
            self._echoed = value

    @cached_property  # read every frame of a teleop trial; a study's axes never change
    def platform_axis(self) -> int:
        partition = self.live.session.task.partition
        return partition.axes.index(partition.user_axes[0])

    # -- the loop -----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self.stopped.is_set():
                with self.live.lock:
                    step = self.live.session.step
                if step.phase == "familiarisation":
                    self._familiarisation(step.progress, step.payload)  # type: ignore[arg-type]
                elif step.phase == "prediction":
                    self._prediction(step.progress)
                elif step.phase in STEERING_PHASES:
                    self._teleop(step.progress)
                else:
                    self._elsewhere()
        except SessionError as exc:  # a stale step (another tab moved on): show, then re-read the session
            log.info("scene %s: %s", self.client.client_id, exc)
        except Exception:  # never let one participant's error kill the thread silently
            log.exception("scene of participant %s failed", self.live.session.participant.id)
            self.status.content = "Something went wrong. Please reload the page; your progress is saved."

    def _sleep(self, seconds: float) -> bool:
        """Sleep unless stopped; True if the scene should go on."""
        return not self.stopped.wait(seconds)

    def _elsewhere(self) -> None:
        self._controls(False)
        self.client.scene.reset()
        self.status.content = "Please continue on the page."
        while self._sleep(0.3):
            with self.live.lock:
                if self.live.session.step.phase in SCENE_PHASES:
                    return

    def _familiarisation(self, progress: str, rollout: Rollout) -> None:
        with self.live.lock:
            _, states = self.live.session.rollout()
            session = self.live.session
        self._controls(False)
        self.status.content = f"**{progress}**\n\n{self.renderer.watch_line(self.words)}"
        task = session.task.task
        scene = self.renderer.scene(
            self.client, states[0, list(task.start)], task.goals(states[0]), trail=rollout.show_trails, words=self.words
        )
        # D was recorded at the trained pace; at the study's pace one recorded step lasts `playback_ticks` ticks.
        # The robot is drawn at the control rate, between recorded states: as fast as it moves when steered.
        hz = session.definition.control_rate_hz
        per_frame = rollout.playback_speed / session.task.playback_ticks
        at = 0.0
        last = len(states) - 1
        while at < last:
            if not self._sleep(1.0 / hz):
                return  # watched only in part: not logged, shown again on return
            at = min(at + per_frame, last)
            i = min(int(at), last - 1)
            scene.move(states[i] + (at - i) * (states[i + 1] - states[i]))
        if self._sleep(0.6):
            with self.live.lock:
                self.live.session.finish_rollout()

    def _prediction(self, progress: str) -> None:
        with self.live.lock:
            prompt = self.live.session.prediction()
        trial = prompt.trial
        self._controls(False)
        scene = self.renderer.scene(self.client, trial.start, trial.goal, trial.subgoals, trail=False, words=self.words)
        value = float(prompt.command[self.platform_axis])
        scene.move(self.live.session.task.task.state_of(trial.start, trial.goal), command=value)
        seconds = trial.steps_ahead / self.live.session.definition.control_rate_hz
        thing, ground = self.renderer.robot_word, self.renderer.ground_word
        self.status.content = (
            f"**{progress}** — {prompt.label}\n\n{self.renderer.describe_command(value)}\n\n"
            f"**Click on the {ground} where you think the {thing} will be after {seconds:.1f} s** "
            f"({trial.steps_ahead} steps)."
        )
        with self.live.lock:
            result = self.live.session.answered_prediction()  # clicked before a reload: the outcome again
        while result is None:
            click = self._wait_click()
            if click is None:
                return
            try:
                with self.live.lock:
                    result = self.live.session.submit_prediction(click, advance=False)
            except SessionError as exc:  # a click off the plane's area: say so, and keep waiting for a good one
                if self.live.session.step.phase != "prediction":
                    raise
                log.info("scene %s: %s", self.client.client_id, exc)
                self.client.add_notification(
                    f"Please click on the {self.renderer.ground_word}",
                    f"That click was outside the area the {self.renderer.robot_word} can reach.",
                    auto_close_seconds=3.0,
                )
        click = tuple(result.clicked)
        if result.show:
            guess_dy, outcome_dy = label_sides(click, result.path[-1])
            scene.mark("clicked", click, PREDICTION, "your guess", guess_dy)
            scene.path_line("outcome", result.path, REACHED)
            scene.mark("actual", result.path[-1], REACHED, "where it went", outcome_dy)
            self.status.content = (
                f"**{progress}**\n\nHere is where the {self.renderer.robot_word} actually went. Press **Next**."
            )
        else:
            scene.mark("clicked", click, PREDICTION, "your guess", 0.14)
            self.status.content = f"**{progress}**\n\nThanks! Press **Next**."
        if not self._wait_next():
            return  # left before Next: the click is kept, and the next connection shows its outcome again
        with self.live.lock:  # only now: the page would otherwise replace the scene before the outcome is seen
            self.live.session.advance()

    def _wait_click(self) -> tuple[float, float] | None:
        """The participant's next click on the plane, or None once the scene stops."""
        self.clicked = None
        self._click_event.clear()
        while self.clicked is None:
            self._click_event.wait(0.5)
            if self.stopped.is_set():
                return None
        return self.clicked

    def _wait_next(self) -> bool:
        """Until the participant presses Next (True), or the scene stops (False). Nothing moves on by itself."""
        self._click_event.clear()
        self.next_button.visible = True
        while not self._click_event.wait(0.5):
            pass
        self.next_button.visible = False
        return not self.stopped.is_set()

    def _teleop(self, progress: str) -> None:
        """A teleop trial, or the practice try: countdown, steering on the study's clock, outcome, next step."""
        with self.live.lock:
            trial = self.live.session.start_teleop()
            definition = self.live.session.definition
            layout = self.live.session.step.payload
            # The trial starts from the keys the page holds (a key held through the countdown steers at "go"),
            # not from the slider or keys of the last trial.
            self.live.command[:] = self.live.keys
        assert isinstance(layout, Layout)
        practice = isinstance(layout, PracticeTrial)
        # A resumed trial is drawn where it stopped, with its trail and the subgoals reached so far.
        view = trial.view()
        scene = self.renderer.scene(
            self.client,
            layout.start,
            layout.goal,
            layout.subgoals,
            words=self.words,
            path=trial.path_so_far,
            reached=view.subgoals_reached,
            fill=view.fill,
            state=view.state,
        )
        if trial.done:  # ended before the process stopped, and not yet moved on
            self._outcome(progress, trial, practice)
            return
        resumed = trial.t > 0
        hz = float(definition.control_rate_hz)
        task_line = self.renderer.task_line(self.words, bool(layout.subgoals))
        if practice:
            task_line = f"**Practice — this try does not count.** {task_line}"
        self._echoed = 0.0  # a new trial shows its starting command on the slider, whatever set the last one
        self._show_command(float(self.live.command[self.platform_axis]))
        self.timer.content = time_left(trial.max_steps - trial.t, hz)
        self.timer.visible = True
        count = int(np.ceil(definition.teleop.countdown_s))
        for n in range(count, 0, -1):
            self.status.content = f"**{progress}**{' (resumed)' if resumed else ''}\n\n{task_line}\n\n# {n}"
            if not self._sleep(1.0):
                return
        self._controls(True)
        self.status.content = (
            f"**{progress}**{' (resumed)' if resumed else ''}\n\n{task_line}\n\n{self.renderer.steering_line()}"
        )
        sink = self.platform.store.steps
        finished = threading.Event()
        shown = {"seconds": self.timer.content}

        def command() -> np.ndarray | None:
            if self.stopped.is_set():
                finished.set()
                return None
            return self.command()

        def show(record: StepRecord, view: TrialView) -> None:
            sink.submit(record)  # first: the last step is queued before the scene thread hears the trial ended
            if view.done:
                finished.set()
            value = float(record.user_action[self.platform_axis])
            try:
                scene.move(view.state, command=value, reached=view.subgoals_reached, fill=view.fill)
                self._show_command(value)
                clock_text = time_left(trial.max_steps - view.t, hz)
                if clock_text != shown["seconds"]:  # once a second, not every frame
                    shown["seconds"] = self.timer.content = clock_text
                if view.newly_reached:
                    title, body = self.renderer.reached_note(self.words)
                    self.client.add_notification(title, body, auto_close_seconds=2.0)
            except RuntimeError:
                # viser sets an asyncio.Event from this thread, which now and then races its event loop
                # ("deque mutated during iteration"). The step is logged; the next frame redraws.
                log.debug("scene %s: a frame was not drawn", self.client.client_id, exc_info=True)

        self.trial = trial
        clock = self.clocks.at(definition.control_rate_hz)
        clock.add(self.client.client_id, Job(trial, command, show, hold=self.client.atomic, dropped=finished.set))
        while not finished.wait(0.5):
            if self.stopped.is_set():
                clock.remove(self.client.client_id)
                return
        if not trial.done:
            return  # stopped mid-trial: the logged steps stay, the next connection resumes from them
        self._outcome(progress, trial, practice)

    def _outcome(self, progress: str, trial: TeleopTrial, practice: bool) -> None:
        """The ended trial: its row closed at once, its outcome shown, then the next step."""
        self.trial = None
        with self.live.lock:
            self.live.session.end_teleop(trial)  # before the pause: a crash in it cannot reopen the trial
        self._controls(False)
        self.timer.visible = False
        if trial.outcome == "success":
            message = f"**{self.words[1].capitalize()} reached — well done!**"
        else:
            message = "**Time is up** for this trial."
        if practice:
            message += " That was the practice; the recorded tries come next."
        self.status.content = f"**{progress}**\n\n{message}"
        if not self._sleep(OUTCOME_PAUSE_S):  # the outcome is seen before the session moves on
            return
        with self.live.lock:
            self.live.session.finish_teleop(trial)
