"""The replay of one logged trial in the 3-D scene: play and pause, speed, scrubbing, and a timeline.

Everything interactive is in the viewer's own panel (viser's GUI, over the viewer's one websocket), so a replay
needs nothing else from the instance that serves it. A step missing from the log is shown as a gap (a line across
it, labelled with the missing steps, and a break in the timeline); a trial without steps shows its layout.
"""

from __future__ import annotations

import numpy as np
import viser

from policies.tasks.base import FULL
from server.console import drawing
from server.console.logs import TrialLog
from server.console.viewer import ViewerThread
from server.scene.participant import mark_ready
from server.scene.render import GOAL, SUBGOAL, TRAIL

HZ = 20.0
SPEEDS = {"0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0}
PLAY, PAUSE = "Play", "Pause"


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def timeline(log: TrialLog, threshold: float | None) -> tuple[tuple[np.ndarray, ...], tuple[dict[str, object], ...]]:
    """The timeline's data and series: command, policy action, OOD score and threshold, subgoals reached.

    A gap in the log becomes a row of NaN (uPlot breaks its lines there).
    """
    user, other = log.user_axis, log.policy_axis
    rows: list[list[float]] = []
    reached = {i for i in log.reached() if i is not None}
    previous = 0
    for i, t in enumerate(log.t.tolist()):
        if t - previous > 1:
            rows.append([previous + 1.0, *[np.nan] * 5])
        line = np.nan if threshold is None else threshold
        mark = 1.0 if i in reached else np.nan
        rows.append([float(t), log.user[i, user], log.policy[i, other], log.score[i], line, mark])
        previous = t
    data = np.array(rows, float).reshape(-1, 6)
    columns = tuple(np.ascontiguousarray(data[:, j]) for j in range(6))
    series: tuple[dict[str, object], ...] = (
        {"label": "step"},
        {"label": "command", "stroke": _hex((230, 159, 0)), "scale": "action", "width": 2, "spanGaps": False},
        {"label": "policy action", "stroke": _hex(TRAIL), "scale": "action", "width": 2, "spanGaps": False},
        {"label": "OOD score", "stroke": _hex(GOAL), "scale": "score", "width": 1.5, "spanGaps": False},
        {"label": "threshold", "stroke": "#555555", "scale": "score", "width": 1, "dash": (6.0, 4.0)},
        {
            "label": "subgoal reached",
            "stroke": _hex(SUBGOAL),
            "scale": "action",
            "width": 0,
            "points": {"show": True, "size": 9, "fill": _hex(SUBGOAL)},
        },
    )
    return columns, series


class Replay(ViewerThread):
    def __init__(self, client: viser.ClientHandle, log: TrialLog | None, threshold: float | None) -> None:
        super().__init__(client)
        self.log = log
        self.threshold = threshold
        gui = client.gui
        gui.configure_theme(show_logo=False, show_share_button=False, control_width="large")
        gui.main_panel.dock_right()
        mark_ready(gui)
        self.status = gui.add_markdown("Loading…")
        self.at = 0.0
        self.drawn = -1
        self.runs: dict[int, int] = {}
        """The trail's runs (between gaps) as drawn: run -> points."""
        self.playing = False
        if log is None:
            self.status.content = "**This trial is not in the log** (withdrawn, or the file was removed)."
            return
        if drawing.renderer(log.task) is None:
            drawing.view(client, log.task, log.start, log.goal, log.subgoals, log.words, trail=False)  # says why
            self.status.content = f"**Trial {log.trial_id}** of participant {log.participant_id}: not drawn here."
            self.log = None
            return
        n = len(log.t)
        self.play = gui.add_button(PLAY, disabled=n == 0)
        self.restart = gui.add_button("Back to the start", disabled=n == 0)
        self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1×")
        self.slider = gui.add_slider("Step", min=0, max=max(n - 1, 1), step=1, initial_value=0, disabled=n < 2)
        self.values = gui.add_markdown(" ")
        if n:
            data, series = timeline(log, threshold)
            gui.add_uplot(
                data,
                series,  # type: ignore[arg-type]
                title="Timeline",
                scales={
                    "x": {"time": False},
                    "action": {"auto": False, "range": (-1.05, 1.1)},
                    "score": {"auto": True},
                },  # type: ignore[dict-item]
                axes=({}, {"scale": "action", "label": "action"}, {"scale": "score", "side": 1, "label": "OOD score"}),  # type: ignore[arg-type]
                aspect=1.6,
            )

        @self.play.on_click
        def _(_: object) -> None:
            self._playing(not self.playing)

        @self.restart.on_click
        def _(_: object) -> None:
            self.at = 0.0
            self._playing(False)
            self._draw(0)

        @self.slider.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is None:
                return  # the replay itself moving the slider
            self._playing(False)
            self.at = float(self.slider.value)
            self._draw(int(self.slider.value))

    def _playing(self, on: bool) -> None:
        if on and self.log is not None and int(self.at) >= len(self.log.t) - 1:
            self.at = 0.0  # Play at the end starts again
        self.playing = on
        self.play.label = PAUSE if on else PLAY

    # -- drawing ------------------------------------------------------------------------------------
    def _build(self) -> None:
        log = self.log
        assert log is not None
        trail = log.kind != "prediction"
        view = drawing.view(self.client, log.task, log.start, log.goal, log.subgoals, log.words, trail=False)
        assert view is not None  # a task without a renderer is refused in __init__
        self.view = view
        kind = {"familiarisation": "familiarisation rollout", "teleop": "teleop trial", "practice": "practice try"}
        head = f"**Trial {log.trial_id}** of participant {log.participant_id}: {kind.get(log.kind, log.kind)}"
        if log.condition:
            head += f", condition **{log.condition}**" + (f", block {log.block + 1}" if log.block is not None else "")
        head += f" · outcome: {log.outcome or 'not ended'} · {len(log.t)} steps logged"
        gaps = log.gaps()
        if gaps:
            missing = ", ".join(f"{a}" if a == b else f"{a}–{b}" for a, b in gaps)
            plural = "s" if len(gaps) > 1 or gaps[0][0] != gaps[0][1] else ""
            head += f"\n\n**Missing from the log: step{plural} {missing}.**"
            starts = np.vstack([[log.start[:2]], log.position])
            for g, (a, b) in enumerate(gaps):
                i = int(np.searchsorted(log.t, b + 1))  # the first logged step after the gap
                self.view.gap(g, starts[i], log.position[i], f"missing {a}–{b}" if a != b else f"missing {a}")
        if not len(log.t) and trail:
            head += "\n\n**No step of this trial is in the log**: only its layout is shown."
        self.status.content = head
        if log.kind == "prediction":
            self._prediction()

    def _prediction(self) -> None:
        log = self.log
        assert log is not None
        p = log.prediction or {}
        command = p.get("command")
        value = float(command[log.user_axis]) if command else None
        self.view.show(p.get("shown") or log.start_state, command=value, reached=(), imagined=None)
        self.view.prediction(p.get("clicked"), p.get("true"))
        if not p:
            self.status.content += "\n\n**The prediction's row is not in the log**: the state shown is drawn."
            return
        error = p.get("error")
        self.status.content += (
            f"\n\nShown: the robot at {p.get('shown')}, command {value:+.2f}, {p.get('steps_ahead')} steps ahead. "
            f"Clicked {p.get('clicked')}; true outcome {p.get('true')}"
            + (f"; error {error:.3f} m." if error is not None else ".")
        )

    def _draw(self, i: int) -> None:
        log = self.log
        if log is None or not len(log.t) or log.kind == "prediction":
            return
        i = int(np.clip(i, 0, len(log.t) - 1))
        if i == self.drawn:
            return
        self.drawn = i
        path = np.vstack([[log.start[:2]], log.position[: i + 1]])
        # The trail in runs between gaps: a line never crosses missing steps (the gap's own line does).
        cuts = [int(np.searchsorted(log.t, b + 1)) + 1 for _, b in log.gaps()]
        for r, (a, b) in enumerate(zip([0, *cuts], [*cuts, len(path)], strict=True)):
            run = path[a : min(b, len(path))]
            if len(run) >= 2 and self.runs.get(r) != len(run):  # only a run that changed is sent again
                self.view.trail(run, f"replay_trail_{r}")
                self.runs[r] = len(run)
            elif len(run) < 2 and r in self.runs:
                self.client.scene.remove_by_name(f"/task/replay_trail_{r}")
                del self.runs[r]
        imagined = log.imagined[i] if log.ood[i] else None
        fill = [float(f) for f in log.progress[i]] if log.subgoals else []
        reached = [f >= FULL for f in fill]
        self.view.show(
            log.states[i],
            command=float(log.user[i, log.user_axis]) if np.isfinite(log.user[i, log.user_axis]) else None,
            reached=reached,
            fill=fill,
            imagined=imagined,
        )
        other = log.policy_axis
        over = ""
        if self.threshold is not None and np.isfinite(log.score[i]):
            over = f" {'>' if log.score[i] > self.threshold else '≤'} threshold {self.threshold:.3g}"
        self.values.content = (
            f"**Step {log.t[i]}** of {log.t[-1]} · t = {log.t[i] / HZ:.2f} s\n\n"
            f"command {log.user[i, log.user_axis]:+.2f} · policy action {log.policy[i, other]:+.2f}\n\n"
            + (
                f"**OOD**: score {log.score[i]:.3g}{over}; the purple ghost is the imagined state"
                if log.ood[i]
                else f"in distribution: score {log.score[i]:.3g}{over}"
            )
            + ("\n\n**End of the trial.**" if i == len(log.t) - 1 else "")
        )
        if int(self.slider.value) != i:
            self.slider.value = i

    def run(self) -> None:
        if self.log is None:
            return
        self._build()
        self._draw(0)
        while not self.stopped.wait(1.0 / HZ):
            if not self.playing or not len(self.log.t):
                continue
            self.at += SPEEDS.get(self.speed.value, 1.0)
            last = len(self.log.t) - 1
            if self.at >= last:
                self.at = float(last)
                self._playing(False)
            self._draw(int(self.at))
