"""The real demo study, whole and at full length, in headless Chromium, steered as a person steers.

Not a shortened copy: every familiarisation rollout at its speed, all 18 predictions (each outcome waits for
Next), the practice try, all nine teleop trials on the real 20 Hz clock, every questionnaire and the code. The
participant is a bot with a person's habits: it looks at the robot about ten times a second, acts on what it
saw 0.3 s ago, and presses J or L (never a perfect command). The first teleop trial is held to its time limit
with a key always down, and the robot must move on every one of its 600 steps.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.db.models import Participant, Prediction, Trial
from study.definition import load_study
from tests.e2e.browser import (
    answer_questionnaire,
    canvas,
    panel,
    rows,
    seen_in_panel,
    steer_with_keys,
    steps_of,
    wait_panel,
)
from tests.e2e.conftest import ROOT, Shots
from tests.server.conftest import ADMIN_TOKEN
from tests.server.live_server import LiveServer, live_server

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]
DEMO_FILE = ROOT / "frontend_assets" / "studies" / "demo.yaml"
DEMO = load_study(DEMO_FILE)
LIMIT = round(DEMO.teleop.time_limit_s * DEMO.control_rate_hz)
REACTION_S = 0.3
LOOK_EVERY_S = 0.1
DEAD_BAND = 0.06
WORDS = re.compile(r"\btargets?\b", re.IGNORECASE)
"""The study's vocabulary is "checkpoint" and "goal": no page or panel may call them anything else."""


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    with live_server(f"sqlite:///{tmp_path}/demo.sqlite3", [DEMO_FILE.read_text()], ADMIN_TOKEN) as s:
        yield s


class KeyboardParticipant:
    """Steers the running trial with J and L from what it saw REACTION_S ago (in the test's thread: Playwright's
    page is not thread-safe). It reads the robot's position from the server, as a person reads it off the screen."""

    def __init__(self, page, server: LiveServer) -> None:  # type: ignore[no-untyped-def]
        self.page, self.server = page, server

    def _scene_trial(self):  # type: ignore[no-untyped-def]
        scenes = self.server.app.state.scene.scenes  # type: ignore[attr-defined]
        return scenes[0].trial if scenes else None

    @staticmethod
    def _view(trial) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
        env = trial.env
        unreached = np.flatnonzero(~env.reached[0] & env.has_subgoal[0])
        target = env.subgoals[0, unreached[0]] if len(unreached) else env.goal[0]
        return env.pos[0].copy(), target.copy()

    def steer(self, alternate: bool = False) -> None:
        """Until the running trial ends (the page moves on); ``alternate`` holds a key down to the end."""

        def decide(seen: tuple[np.ndarray, np.ndarray] | None, t: float) -> str | None:
            if alternate:  # a key always down from the countdown on, L then J each second: the robot never stops
                return "KeyL" if int(t) % 2 == 0 else "KeyJ"
            if seen is None:
                return None
            pos, target = seen
            error = target[0] - pos[0]
            return None if abs(error) < DEAD_BAND else ("KeyL" if error > 0 else "KeyJ")

        seconds = DEMO.teleop.time_limit_s + DEMO.teleop.countdown_s + 20
        steer_with_keys(self.page, self._scene_trial, self._view, decide, seconds, REACTION_S, LOOK_EVERY_S)


def _answer_questionnaire(page) -> None:  # type: ignore[no-untyped-def]
    answer_questionnaire(page, "The robots differed when I steered far out.")


def test_the_demo_study_walked_whole_at_full_length(server: LiveServer, context, shots: Shots, db: Session) -> None:  # type: ignore[no-untyped-def]
    page = context.new_page()
    texts: list[str] = []

    def read_texts() -> None:
        texts.append(page.locator("main").inner_text())
        if page.locator("iframe#scene").count():
            texts.append(panel(page).locator("body").inner_text(timeout=5000))

    page.goto(f"{server.url}/join/{DEMO.slug}")
    page.get_by_role("button", name="I agree").click()
    read_texts()
    page.get_by_role("button", name="Continue").click()

    # Familiarisation: every rollout, at the study's pace, watched to the end.
    n_rollouts = DEMO.familiarisation.rollouts
    page.locator("#step-title", has_text=f"Rollout 1 of {n_rollouts}").wait_for(timeout=15_000)
    started = time.monotonic()
    seen = set()
    while not page.get_by_role("button", name="Continue").is_visible():
        heading = page.locator("#step-title").inner_text()
        if m := re.match(rf"Rollout (\d+) of {n_rollouts}", heading):
            seen.add(int(m[1]))
        assert time.monotonic() - started < 240, f"familiarisation did not end; rollouts seen {sorted(seen)}"
        time.sleep(0.25)
    familiarisation_s = time.monotonic() - started
    assert len(seen) >= n_rollouts - 2, f"rollouts seen on screen: {sorted(seen)}"
    read_texts()
    page.get_by_role("button", name="Continue").click()

    # Predictions: a click each; the outcome stays until Next.
    n_predictions = len(DEMO.predictions) * len(DEMO.conditions)
    for i in range(1, n_predictions + 1):
        wait_panel(page, f"Prediction {i} of {n_predictions}", 30)
        geo = canvas(page)
        time.sleep(0.3)
        page.mouse.click(*geo.to_page(0.1 * (i % 5) - 0.2, 0.3))
        wait_panel(page, re.compile("Here is where the robot actually went|Thanks! Press"), 15)
        if i == 1:
            read_texts()
            time.sleep(3.0)  # nothing moves on by itself: the outcome is still there
            assert seen_in_panel(page, f"Prediction 1 of {n_predictions}", 1)
        panel(page).get_by_role("button", name="Next").click()
    page.get_by_role("button", name="Continue").wait_for()
    read_texts()
    page.get_by_role("button", name="Continue").click()

    bot = KeyboardParticipant(page, server)
    # The practice try, then nine teleop trials (the first held to its limit), a questionnaire after each block.
    wait_panel(page, "Practice", 20)
    read_texts()
    bot.steer()
    for block in range(len(DEMO.conditions)):
        for j in range(len(DEMO.teleop.trials)):
            wait_panel(page, re.compile(rf"Robot [A-C] — trial {j + 1} of {len(DEMO.teleop.trials)}"), 30)
            wait_panel(page, re.compile(r"Time left: \d+ s"), 15)
            if block == 0 and j == 0:
                read_texts()
                shots(page, "demo-teleop-first")
            bot.steer(alternate=(block == 0 and j == 0))
        _answer_questionnaire(page)
    _answer_questionnaire(page)  # the final one
    page.locator("#completion-code").wait_for(timeout=30_000)
    assert page.locator("#completion-code").inner_text().strip() == DEMO.completion.code
    shots(page, "demo-done")

    # -- what it left in the database ----------------------------------------------------------
    participant = rows(server, db, select(Participant))[0]
    assert participant.status == "completed"
    trials = rows(server, db, select(Trial).where(Trial.participant_id == participant.id).order_by(Trial.plan_index))
    kinds = [t.kind for t in trials]
    assert kinds.count("familiarisation") == DEMO.familiarisation.rollouts
    assert kinds.count("prediction") == n_predictions and kinds.count("practice") == 1
    assert len(rows(server, db, select(Prediction).where(Prediction.participant_id == participant.id))) == n_predictions
    teleop = [t for t in trials if t.kind == "teleop"]
    assert len(teleop) == len(DEMO.conditions) * len(DEMO.teleop.trials)
    for t in [*teleop, next(t for t in trials if t.kind == "practice")]:
        steps = steps_of(server, db, t.id)
        assert [s.t for s in steps] == list(range(1, len(steps) + 1)), f"trial {t.id}: a gap or a repeat"
        assert t.steering_s == pytest.approx(len(steps) / DEMO.control_rate_hz)
    held = steps_of(server, db, teleop[0].id)
    assert len(held) == LIMIT and teleop[0].outcome == "timeout"
    x = np.array([held[0].state[0], *(s.next_state[0] for s in held)])
    still = np.flatnonzero(np.abs(np.diff(x)) < 1e-6) + 1
    assert not len(still), f"the robot stood still at steps {still[:10]} of a trial with a key held"
    by_condition: dict[str, list[bool]] = {}
    for t in teleop[1:] if teleop[0].condition else teleop:
        by_condition.setdefault(t.condition or "", []).append(t.outcome == "success")
    print(f"\nfamiliarisation {familiarisation_s:.0f} s; keyboard participant's successes: {by_condition}")
    assert sum(by_condition["ioda"]) >= len(by_condition["ioda"]) - 1, by_condition
    assert not any(by_condition["naive"]), by_condition

    # One vocabulary on every page and in the panel.
    joined = "\n".join(texts)
    assert not WORDS.search(joined), WORDS.findall(joined)
    assert "checkpoint" in joined and "goal" in joined
