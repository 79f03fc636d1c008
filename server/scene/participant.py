"""One participant's scene, driven by its own thread through the scene phases of their plan.

The thread reads the session (under the participant's lock), renders with ``client.scene`` and
``client.gui`` only, and feeds the participant's input into the same study code the headless
runner uses. A disconnect or a newer tab stops it; the session itself lives on in the platform,
so the next connection resumes at the same step (a teleop trial at its last logged step).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from functools import cached_property

import numpy as np
import viser

from server.platform import LiveSession, Platform
from server.scene.clock import Clocks, Job
from server.scene.render import PREDICTION, REACHED, TaskScene, camera_moved, plane_point, top_down
from study.definition import Layout
from study.plan import Rollout
from study.records import StepRecord
from study.session import SessionError
from study.teleop import TrialView

log = logging.getLogger("ioda.scene")
SCENE_PHASES = ("familiarisation", "prediction", "teleop")
HOLD_RELEASE_S = 0.15
"""A hold button counts as released this long after its last repeat (viser sends no release)."""


def describe_command(value: float) -> str:
    if abs(value) < 1e-6:
        return "You hold your control **still** (no left or right input)."
    side = "right" if value > 0 else "left"
    strength = "full" if abs(value) >= 0.99 else f"{abs(value):.0%}"
    return f"You push your control to the **{side}** at **{strength}** strength."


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
        if message is not None:
            with contextlib.suppress(Exception):  # the client may already be gone; nothing left to tell
                self.status.content = message
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    # -- GUI ----------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.client.gui
        # Participants need none of viser's share and logo chrome.
        gui.configure_theme(show_logo=False, show_share_button=False, control_width="medium")
        self.status = gui.add_markdown("Loading…")
        self.slider = gui.add_slider("Your control (left / right)", min=-1.0, max=1.0, step=0.05, initial_value=0.0)
        self.left = gui.add_button("◀ Hold to steer left")
        self.right = gui.add_button("Hold to steer right ▶")
        self.next_button = gui.add_button("Next", visible=False)
        self._controls(False)

        @self.slider.on_update
        def _(_: object) -> None:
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
            # No public camera lock: put the top-down view back whenever a drag or a key moved it.
            if camera_moved(self.client):
                top_down(self.client)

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

    @cached_property  # read every frame of a teleop trial; a study's axes never change
    def platform_axis(self) -> int:
        return ("x", "y").index(self.live.session.task.partition.user_axes[0])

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
                elif step.phase == "teleop":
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
        self._controls(False)
        self.status.content = f"**{progress}**\n\nWatch the robot drive to its goal on its own."
        scene = TaskScene(self.client, states[0, :2], states[0, 2:], trail=rollout.show_trails)
        hz = self.live.session.definition.control_rate_hz * rollout.playback_speed
        for state in states[1:]:
            if not self._sleep(1.0 / hz):
                return  # watched only in part: not logged, shown again on return
            scene.move(state[:2])
        if self._sleep(0.6):
            with self.live.lock:
                self.live.session.finish_rollout()

    def _prediction(self, progress: str) -> None:
        with self.live.lock:
            prompt = self.live.session.prediction()
        trial = prompt.trial
        self._controls(False)
        scene = TaskScene(self.client, trial.start, trial.goal, trial.subgoals, trail=False)
        value = float(prompt.command[self.platform_axis])
        scene.move(trial.start, command=value)
        seconds = trial.steps_ahead / self.live.session.definition.control_rate_hz
        self.status.content = (
            f"**{progress}** — {prompt.label}\n\n{describe_command(value)}\n\n"
            f"**Click where you think the robot will be after {seconds:.1f} s** ({trial.steps_ahead} steps)."
        )
        self.clicked = None
        self._click_event.clear()
        while self.clicked is None:
            if not self._click_event.wait(0.5) and self.stopped.is_set():
                return
            if self.stopped.is_set():
                return
        click = self.clicked
        with self.live.lock:
            result = self.live.session.submit_prediction(click, advance=False)
        # The guess's label above its mark, the outcome's below: a good guess lands on the outcome.
        scene.mark("clicked", click, PREDICTION, "your guess", label_dy=0.12)
        if result.show:
            scene.path_line("outcome", result.path, REACHED)
            scene.mark("actual", result.path[-1], REACHED, "where it went", label_dy=-0.12)
            self.status.content = f"**{progress}**\n\nHere is where the robot actually went. Press **Next**."
        else:
            self.status.content = f"**{progress}**\n\nThanks! Press **Next**."
        self._wait_next()
        if self.stopped.is_set():
            return  # left before Next: the click is kept, and the next connection shows its outcome again
        with self.live.lock:  # only now: the page would otherwise replace the scene before the outcome is seen
            self.live.session.advance()

    def _wait_next(self, auto_s: float = 6.0) -> None:
        self._click_event.clear()
        self.next_button.visible = True
        self._click_event.wait(auto_s)
        self.next_button.visible = False

    def _teleop(self, progress: str) -> None:
        with self.live.lock:
            trial = self.live.session.start_teleop()
            definition = self.live.session.definition
            layout = self.live.session.step.payload
        assert isinstance(layout, Layout)
        scene = TaskScene(self.client, layout.start, layout.goal, layout.subgoals)
        scene.path = [(float(trial.env.pos[0, 0]), float(trial.env.pos[0, 1]))]  # a resumed trail restarts here
        resumed = trial.t > 0
        count = int(np.ceil(definition.teleop.countdown_s))
        for n in range(count, 0, -1):
            self.status.content = f"**{progress}**\n\nVisit the blue target(s), then the orange goal.\n\n# {n}"
            if not self._sleep(1.0):
                return
        self.live.command[:] = 0.0
        self.slider.value = 0.0
        self._controls(True)
        self.status.content = (
            f"**{progress}**{' (resumed)' if resumed else ''}\n\nSteer left and right with the slider, the hold "
            "buttons, or the **J** / **L** keys. The robot moves up and down by itself."
        )
        sink = self.platform.store.steps
        finished = threading.Event()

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
                scene.move(view.position, command=value, reached=view.subgoals_reached)
                if view.newly_reached:
                    self.client.add_notification("Target reached!", "Now head for the goal.", auto_close_seconds=2.0)
            except RuntimeError:
                # viser sets an asyncio.Event from this thread, which now and then races its event loop
                # ("deque mutated during iteration"). The step is logged; the next frame redraws.
                log.debug("scene %s: a frame was not drawn", self.client.client_id, exc_info=True)

        clock = self.clocks.at(definition.control_rate_hz)
        clock.add(self.client.client_id, Job(trial, command, show, hold=self.client.atomic, dropped=finished.set))
        while not finished.wait(0.5):
            if self.stopped.is_set():
                clock.remove(self.client.client_id)
                return
        if not trial.done:
            return  # stopped mid-trial: the logged steps stay, the next connection resumes from them
        self._controls(False)
        message = "**Goal reached — well done!**" if trial.outcome == "success" else "**Time is up** for this trial."
        self.status.content = f"**{progress}**\n\n{message}"
        self._sleep(1.5)  # the outcome is seen before the session moves on (and the page changes view)
        with self.live.lock:
            self.live.session.finish_teleop(trial)
