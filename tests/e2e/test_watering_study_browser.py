"""The watering study, whole and at full length, in headless Chromium, tilted as a person tilts.

Every familiarisation rollout of the arm carrying the can, all 12 predictions clicked on the table (each outcome
waits for Next), the practice try, all nine teleop trials on the real 20 Hz clock, every questionnaire and the code.
The participant is a bot with a person's habits: it looks at the can about ten times a second, acts on what it saw
0.3 s ago, and presses L (tilt to pour) or J (tilt back), never a perfect command. The first teleop trial is held
to its time limit while key-down → visible tilt on the canvas is measured; a screenshot of every phase goes to
``out/screenshots``.
"""

from __future__ import annotations

import json
import re
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from policies.envs import watering as w
from policies.kinematics import EE_HEIGHT
from policies.watering_user import pending_pot
from server.db.models import Participant, Prediction, Trial
from server.scene.tasks.plant_watering import CAMERA_LOOK_AT, CAMERA_POSITION, RENDERER
from study.definition import load_study
from tests.e2e.browser import (
    RENDERER_JS,
    answer_questionnaire,
    panel,
    perspective,
    rows,
    scene_frame,
    seen_in_panel,
    steer_with_keys,
    steps_of,
    wait_panel,
)
from tests.e2e.conftest import OUT, ROOT, Shots
from tests.server.conftest import ADMIN_TOKEN
from tests.server.live_server import LiveServer, live_server

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]
STUDY_FILE = ROOT / "frontend_assets" / "studies" / "watering.yaml"
STUDY = load_study(STUDY_FILE)
LIMIT = round(STUDY.teleop.time_limit_s * STUDY.control_rate_hz)
REACTION_S = 0.3
LOOK_EVERY_S = 0.1
DEAD_BAND = 0.05
"""Radians: the bot holds no key while the tilt is this close to the one it wants."""
TURN_DEG = 1.5
"""The can counts as tilted on screen once its principal axis turned this much (one tick turns it about 2°)."""
LATENCY_PRESSES = 20
COMMENT = "Robot B kept carrying the can while I poured."
POUR = w.SPEC.pour_angle
WORDS = re.compile(r"\b(checkpoints?|targets?|goal)\b", re.IGNORECASE)
"""The study's vocabulary is "flower pot" and "resting spot": no page or panel may call them anything else."""


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    with live_server(f"sqlite:///{tmp_path}/watering.sqlite3", [STUDY_FILE.read_text()], ADMIN_TOKEN) as s:
        yield s


class KeyboardTilter:
    """Tilts the can of the running trial with L and J from what it saw REACTION_S ago (in the test's thread:
    Playwright's page is not thread-safe). It reads the can from the server, as a person reads it off the screen:
    over the next flower pot that still needs water it pours, everywhere else it sets the can upright."""

    def __init__(self, page, server: LiveServer) -> None:  # type: ignore[no-untyped-def]
        self.page, self.server = page, server

    def trial(self):  # type: ignore[no-untyped-def]
        scenes = self.server.app.state.scene.scenes  # type: ignore[attr-defined]
        return scenes[0].trial if scenes else None

    def steer(self) -> list[float]:
        """Until the running trial ends; returns the tilts it saw (to show it poured)."""
        tilts: list[float] = []

        def view(trial) -> tuple[float, float]:  # type: ignore[no-untyped-def]
            env = trial.env
            nxt = pending_pot(env.reached)[0]
            over = w.under_spout(env.pos, env.subgoals, env.has_subgoal, env.spec)[0]
            tilts.append(float(env.theta[0]))
            return float(env.theta[0]), env.spec.max_tilt if nxt >= 0 and over == nxt else 0.0

        def decide(seen: tuple[float, float] | None, _: float) -> str | None:
            if seen is None:
                return None
            theta, want = seen
            return None if abs(want - theta) <= DEAD_BAND else ("KeyL" if want > theta else "KeyJ")

        seconds = STUDY.teleop.time_limit_s + STUDY.teleop.countdown_s + 20
        steer_with_keys(self.page, self.trial, view, decide, seconds, REACTION_S, LOOK_EVERY_S)
        return tilts


def measure_tilt_latency(page, bot: KeyboardTilter, shots: Shots) -> dict[str, object]:  # type: ignore[no-untyped-def]
    """Key down → the can turned on the canvas, LATENCY_PRESSES times (L and J in turn), while the arm moves; then
    the trial runs on to its time limit."""
    frame = scene_frame(page)
    page.locator("#step-title").focus()  # keys go to the page, as after any click outside the scene
    screen_ms: list[float] = []
    frame_ms: list[float] = []
    misses = 0
    trial = None
    while trial is None or trial.t == 0:  # after the countdown: steering has started
        trial = bot.trial()
        time.sleep(0.05)
    for i in range(LATENCY_PRESSES):
        if trial.done or trial.t > LIMIT - 60:
            break  # a press must not outlast the trial
        view = perspective(page, CAMERA_POSITION, CAMERA_LOOK_AT, RENDERER._fov)
        x, y = (float(v) for v in trial.env.pos[0])
        region = view.region(x, y, EE_HEIGHT - 0.07, 70)
        key = "KeyL" if i % 2 == 0 else "KeyJ"
        base = frame.evaluate("([r, t]) => __e2e.watchTilt(r, t, 1200)", [region, TURN_DEG])
        if base is None:
            misses += 1
            time.sleep(0.3)
            continue
        page.keyboard.down(key)
        frame.wait_for_function("() => __e2e.result", polling=20, timeout=5000)
        result = frame.evaluate("() => __e2e.result")
        key_at = page.evaluate("() => window.__e2eKeyAt")
        time.sleep(0.08)
        page.keyboard.up(key)
        if result.get("timeout"):
            misses += 1
        else:
            screen_ms.append(result["seenAt"] - key_at)
            frame_ms.append(result["frameAt"] - key_at)
        time.sleep(0.35)  # the tilt settles; the next watch starts from a still can
    shots(page, "watering-teleop-latency-presses")
    deadline = time.monotonic() + STUDY.teleop.time_limit_s + 10
    while not trial.done and time.monotonic() < deadline:
        time.sleep(0.2)
    assert trial.done, "the held trial never ended"
    report = {
        "presses": len(screen_ms) + misses,
        "missed": misses,
        "n": len(screen_ms),
        "median_ms": round(statistics.median(screen_ms), 1) if screen_ms else None,
        "p95_ms": round(float(np.percentile(screen_ms, 95)), 1) if screen_ms else None,
        "frame_median_ms": round(statistics.median(frame_ms), 1) if frame_ms else None,
        "renderer": page.evaluate(RENDERER_JS),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "watering-latency.json").write_text(json.dumps(report, indent=2))
    print(f"\nwatering: key→visible tilt median {report['median_ms']} ms, p95 {report['p95_ms']} ms, key→frame "
          f"median {report['frame_median_ms']} ms (n={report['n']}, missed {misses}, {report['renderer']})")
    return report


def test_the_watering_study_walked_whole_at_full_length(
    server: LiveServer,
    context,  # type: ignore[no-untyped-def]
    shots: Shots,
    db: Session,
) -> None:
    page = context.new_page()
    texts: list[str] = []

    def read_texts() -> None:
        texts.append(page.locator("main").inner_text())
        if page.locator("iframe#scene").count():
            texts.append(panel(page).locator("body").inner_text(timeout=5000))

    page.goto(f"{server.url}/join/{STUDY.slug}")
    shots(page, "watering-consent")
    page.get_by_role("button", name="I agree").click()
    read_texts()
    shots(page, "watering-instructions")
    page.get_by_role("button", name="Continue").click()

    # Familiarisation: every rollout of the arm carrying the can, watched to the end.
    n_rollouts = STUDY.familiarisation.rollouts
    page.locator("#step-title", has_text=f"Rollout 1 of {n_rollouts}").wait_for(timeout=15_000)
    started, seen, shot = time.monotonic(), set(), False
    while not page.get_by_role("button", name="Continue").is_visible():
        if m := re.match(rf"Rollout (\d+) of {n_rollouts}", page.locator("#step-title").inner_text()):
            seen.add(int(m[1]))
            if int(m[1]) == 2 and not shot:
                time.sleep(1.5)
                read_texts()
                shots(page, "watering-familiarisation")
                shot = True
        assert time.monotonic() - started < 300, f"familiarisation did not end; rollouts seen {sorted(seen)}"
        time.sleep(0.25)
    familiarisation_s = time.monotonic() - started
    assert len(seen) >= n_rollouts - 2, f"rollouts seen on screen: {sorted(seen)}"
    read_texts()
    page.get_by_role("button", name="Continue").click()

    # Predictions: a click on the table each, a little ahead of the can; the outcome stays until Next.
    n_predictions = len(STUDY.predictions) * len(STUDY.conditions)
    prompts = [p for _ in STUDY.conditions for p in STUDY.predictions]
    for i in range(1, n_predictions + 1):
        wait_panel(page, f"Prediction {i} of {n_predictions}", 30)
        time.sleep(0.5)
        if i == 1:
            read_texts()
            shots(page, "watering-prediction")
        view = perspective(page, CAMERA_POSITION, CAMERA_LOOK_AT, RENDERER._fov)
        sx, sy = prompts[i - 1].start[:2]
        gx, gy = prompts[i - 1].goal
        page.mouse.click(*view.to_page(sx + 0.3 * (gx - sx), sy + 0.3 * (gy - sy), 0.0))
        wait_panel(page, re.compile("Here is where the can actually went|Thanks! Press"), 15)
        if i == 1:
            time.sleep(1.0)
            read_texts()
            shots(page, "watering-prediction-outcome")
            time.sleep(2.0)  # nothing moves on by itself
            assert seen_in_panel(page, f"Prediction 1 of {n_predictions}", 1)
        panel(page).get_by_role("button", name="Next").click()
    page.get_by_role("button", name="Continue").wait_for()
    read_texts()
    page.get_by_role("button", name="Continue").click()

    bot = KeyboardTilter(page, server)
    wait_panel(page, "Practice", 20)
    time.sleep(0.5)
    read_texts()
    shots(page, "watering-practice-countdown")
    fixed_camera(page, server)
    practice_tilts = bot.steer()
    assert max(practice_tilts) > POUR, "the bot never poured in the practice try"
    latency: dict[str, object] = {}
    for block in range(len(STUDY.conditions)):
        for j in range(len(STUDY.teleop.trials)):
            wait_panel(page, re.compile(rf"Robot [A-C] — trial {j + 1} of {len(STUDY.teleop.trials)}"), 30)
            wait_panel(page, re.compile(r"Time left: \d+ s"), 15)
            if block == 0 and j == 0:  # held to its time limit while the latency is measured
                latency = measure_tilt_latency(page, bot, shots)
                continue
            if block == 0 and j == 1:
                pour_shot(page, bot, shots)
            bot.steer()
            if block == 0 and j == 1:
                shots(page, "watering-teleop-outcome")
        if block == 0:
            page.locator("form#questionnaire").wait_for(timeout=60_000)
            shots(page, "watering-questionnaire")
        answer_questionnaire(page, COMMENT)
    answer_questionnaire(page, COMMENT)  # the final one
    page.locator("#completion-code").wait_for(timeout=30_000)
    assert page.locator("#completion-code").inner_text().strip() == STUDY.completion.code
    shots(page, "watering-done")

    # -- what it left in the database ----------------------------------------------------------
    participant = rows(server, db, select(Participant))[0]
    assert participant.status == "completed"
    trials = rows(server, db, select(Trial).where(Trial.participant_id == participant.id).order_by(Trial.plan_index))
    kinds = [t.kind for t in trials]
    assert kinds.count("familiarisation") == n_rollouts
    assert kinds.count("prediction") == n_predictions and kinds.count("practice") == 1
    assert len(rows(server, db, select(Prediction).where(Prediction.participant_id == participant.id))) == n_predictions
    teleop = [t for t in trials if t.kind == "teleop"]
    assert len(teleop) == len(STUDY.conditions) * len(STUDY.teleop.trials)
    for t in [*teleop, next(t for t in trials if t.kind == "practice")]:
        steps = steps_of(server, db, t.id)
        assert [s.t for s in steps] == list(range(1, len(steps) + 1)), f"trial {t.id}: a gap or a repeat"
    held = steps_of(server, db, teleop[0].id)
    assert len(held) == LIMIT and teleop[0].outcome == "timeout"
    # The arm carried the can on every step of the held trial until it came to rest at its resting spot.
    pos = np.array([[s.next_state[0], s.next_state[1]] for s in held])
    resting = np.linalg.norm(pos - np.asarray(teleop[0].layout["goal"]), axis=1) <= w.SPEC.goal_tolerance
    first_rest = int(np.argmax(resting)) if resting.any() else len(pos)
    assert first_rest > 20 and (np.linalg.norm(np.diff(pos[:first_rest], axis=0), axis=1) > 0).mean() > 0.8
    by_condition: dict[str, list[bool]] = {}
    for t in teleop[1:]:
        by_condition.setdefault(t.condition or "", []).append(t.outcome == "success")
    print(f"\nwatering: familiarisation {familiarisation_s:.0f} s; keyboard participant's successes {by_condition}")
    (OUT / "watering-walk.json").write_text(
        json.dumps({"familiarisation_s": round(familiarisation_s, 1), "success": by_condition, "latency": latency})
    )
    # The pace is one a 300 ms, keys-only participant can follow (ioda feasibility says 100% under naive and IODA).
    for condition in ("naive", "ioda"):
        assert sum(by_condition[condition]) >= len(by_condition[condition]) - 1, by_condition

    # Every key press turned the can on screen (a press or two may wait past the watch on a slow frame). The
    # milliseconds are reported, not asserted: they measure the machine as much as the platform (README, Performance).
    assert latency["presses"] >= 10 and latency["missed"] <= 2, latency  # type: ignore[operator]

    # One vocabulary on every page and in the panel; the controls say what they do.
    joined = "\n".join(texts)
    assert not WORDS.search(joined), WORDS.findall(joined)
    assert "flower pot" in joined and "resting spot" in joined and "tilt" in joined
    assert "robot drive" not in joined and "steer left" not in joined


def fixed_camera(page, server: LiveServer) -> None:  # type: ignore[no-untyped-def]
    """A drag, the wheel and viser's camera keys on the canvas: the 3/4 view comes back (no orbit, pan or zoom)."""
    view = perspective(page, CAMERA_POSITION, CAMERA_LOOK_AT, RENDERER._fov)
    start = view.to_page(0.1, -0.4, 0.0)  # the table's front corner, nothing on it
    page.mouse.move(*start)
    page.mouse.down()
    for i in range(1, 11):
        page.mouse.move(start[0] + 25 * i, start[1] - 12 * i)
        time.sleep(0.02)
    page.mouse.up()
    page.mouse.wheel(0, -400)
    for key in ("KeyW", "KeyA", "KeyS", "KeyD", "KeyQ", "KeyE"):
        page.keyboard.press(key)
    time.sleep(0.8)
    camera = server.app.state.scene.scenes[0].client.camera  # type: ignore[attr-defined]
    assert camera.position == pytest.approx(CAMERA_POSITION, abs=1e-2), camera.position
    assert camera.look_at == pytest.approx(CAMERA_LOOK_AT, abs=1e-2), camera.look_at
    page.locator("#step-title").focus()  # the keys go to the page again


def pour_shot(page, bot: KeyboardTilter, shots: Shots) -> None:  # type: ignore[no-untyped-def]
    """Pour over the pots of the running trial until the can pours into one that is a third full, and take the
    screenshot there (the bot steers the rest of the trial)."""
    held: str | None = None
    trial = None
    deadline = time.monotonic() + STUDY.teleop.countdown_s + STUDY.teleop.time_limit_s
    while time.monotonic() < deadline and not (trial is not None and trial.done):
        trial = bot.trial() or trial
        if trial is not None and trial.t > 0:
            env = trial.env
            over = int(w.under_spout(env.pos, env.subgoals, env.has_subgoal, env.spec)[0])
            share = env.delivered[0, over] / env.subgoals[0, over, 2] if over >= 0 else 0.0
            if env.theta[0] > POUR + 0.2 and 0.3 < share < 1.0:
                shots(page, "watering-teleop-pouring")
                break
            want = "KeyL" if over >= 0 and not env.reached[0, over] else "KeyJ"
            if want != held:
                page.keyboard.down(want)
                if held:
                    page.keyboard.up(held)
                held = want
        time.sleep(0.05)
    if held:
        page.keyboard.up(held)
