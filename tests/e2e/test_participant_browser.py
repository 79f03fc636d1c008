"""A participant in headless Chromium, from the join link to the completion code, and what it leaves in the database.

The walk: join link → consent (keyboard only) → instructions → familiarisation → two prediction clicks in
the 3-D canvas → teleop with J/L held, the viser slider and a hold button, plus camera drags and camera
keys → questionnaire (keyboard) → a second teleop trial during which key-to-screen latency is measured →
questionnaire (mouse) → final questionnaire → completion code. A second test reloads in the middle of a
teleop trial and then opens a second tab.
"""

from __future__ import annotations

import json
import math
import re
import statistics
import time

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.db.models import Answer, Event, Participant, Prediction
from server.scene.render import CAMERA_HEIGHT
from server.scene.server import TAKEN_OVER
from tests.e2e.browser import (
    MOVE_PX,
    RENDERER_JS,
    SOFTWARE_GL,
    Canvas,
    canvas,
    check_html_page,
    hold_key,
    panel,
    rows,
    scene_frame,
    seen_in_panel,
    steps_of,
    tab_to,
    teleop_trials,
    utc,
    wait_panel,
    x_in,
)
from tests.e2e.conftest import E2E_STUDY, OUT, Shots
from tests.server.live_server import LiveServer

SLUG = "browser-e2e"
CODE = "E2E-DONE-42"
TELEOP_TEXT = "Steer left and right"
LATENCY_PRESSES = 20


# -- the walk -------------------------------------------------------------------------------------
def test_a_participant_walks_from_the_join_link_to_the_completion_code(
    server: LiveServer, context, shots: Shots, db: Session
) -> None:  # type: ignore[no-untyped-def]
    page = context.new_page()
    page.goto(f"{server.url}/join/{SLUG}")

    # Consent, keyboard only: Tab to "I agree", Enter.
    page.get_by_role("button", name="I agree").wait_for()
    check_html_page(page, "consent")
    shots(page, "consent")
    tab_to(page, '[data-action="consent"]')
    page.keyboard.press("Enter")

    page.get_by_role("button", name="Continue").wait_for()
    check_html_page(page, "instructions")
    shots(page, "instructions-familiarisation")
    tab_to(page, '[data-action="continue"]')
    page.keyboard.press("Enter")

    # Familiarisation: the scene plays the rollouts by itself.
    # At playback speed 4 a rollout lasts about a second: photograph whichever one is on screen.
    watching = seen_in_panel(page, re.compile("Rollout [12] of 2"), 20)
    shots(page, "familiarisation" if watching else "familiarisation-missed")
    assert watching or page.get_by_role("button", name="Continue").is_visible(), "no rollout shown"
    page.get_by_role("button", name="Continue").wait_for()  # both rollouts watched (they take ~1 s each)
    check_html_page(page, "instructions before the predictions")
    shots(page, "instructions-prediction")
    tab_to(page, '[data-action="continue"]')
    page.keyboard.press("Enter")

    # Predictions: a click in the canvas; the server intersects the ray with the plane.
    clicks = [(0.2, -0.1), (0.9, -0.4)]
    wait_panel(page, "Prediction 1 of 2")
    geo = canvas(page)
    time.sleep(0.5)
    shots(page, "prediction-1")
    page.mouse.click(*geo.to_page(*clicks[0]))
    wait_panel(page, "Here is where the robot actually went")
    shots(page, "prediction-1-outcome")
    panel(page).get_by_role("button", name="Next").click()
    wait_panel(page, "Prediction 2 of 2")
    time.sleep(0.5)
    page.mouse.click(*geo.to_page(*clicks[1]))
    # No outcome is shown for the last one: a thank-you that stays until Next, as the outcome does.
    wait_panel(page, "Thanks! Press", 10)
    time.sleep(1.5)  # nothing moves on by itself
    assert panel(page).get_by_text("Thanks! Press").first.is_visible()
    shots(page, "prediction-2-thanks")
    panel(page).get_by_role("button", name="Next").click()

    page.get_by_role("button", name="Continue").wait_for()
    check_html_page(page, "instructions before teleop")
    shots(page, "instructions-teleop")
    tab_to(page, '[data-action="continue"]')
    page.keyboard.press("Enter")

    # Teleop, Robot A: keys, the slider, a hold button, then attempts to move the camera.
    wait_panel(page, re.compile(r"^\s*1\s*$"), 15)
    wait_panel(page, "Time left: 20 s")  # the time limit is on screen before the start, and counts down
    shots(page, "teleop-countdown")
    wait_panel(page, TELEOP_TEXT)
    wait_panel(page, re.compile(r"Time left: 1[0-9] s"), 10)
    settings = panel(page).locator('[data-testid="floating-panel-handle"] button:has(.tabler-icon-adjustments)')
    assert settings.count() == 1 and settings.is_hidden(), "viser's settings button is there, hidden from participants"
    notice = panel(page).get_by_text("Software WebGL rendering detected")
    if SOFTWARE_GL.search(scene_frame(page).evaluate(RENDERER_JS)):  # viser shows the notice, the page hides it
        assert notice.count() == 1 and notice.is_hidden(), "viser's software-renderer notice is hidden"
    else:
        assert notice.count() == 0
    geo = canvas(page)
    pid = rows(server, db, select(Participant))[0].id
    windows: dict[str, tuple[float, float]] = {}
    trial_a = lambda: teleop_trials(server, db, pid)[0].id  # noqa: E731

    def logged(value: float, since: float):  # type: ignore[no-untyped-def]
        return lambda: value in x_in(steps_of(server, db, trial_a()), since, time.time())

    t0 = time.time()
    windows["L"] = hold_key(page, "KeyL", 0.6, until=logged(1.0, t0))
    t0 = time.time()
    windows["J"] = hold_key(page, "KeyJ", 0.6, until=logged(-1.0, t0))

    slider = panel(page).get_by_role("slider").first
    track = panel(page).locator(".mantine-Slider-root").first
    tb = track.bounding_box()
    assert tb is not None, "the viser slider is not on screen"
    t0 = time.time()
    page.mouse.click(tb["x"] + tb["width"] * 0.8, tb["y"] + tb["height"] / 2)  # about +0.6
    time.sleep(0.6)
    slider_value = float(slider.get_attribute("aria-valuenow") or "nan")
    page.mouse.click(tb["x"] + tb["width"] * 0.5, tb["y"] + tb["height"] / 2)  # back to 0
    windows["slider"] = (t0, time.time())
    time.sleep(0.3)

    hold = panel(page).get_by_role("button", name=re.compile("Hold to steer left"))
    hb = hold.bounding_box()
    assert hb is not None
    page.mouse.move(hb["x"] + hb["width"] / 2, hb["y"] + hb["height"] / 2)
    page.mouse.down()
    t0 = time.time()
    time.sleep(0.6)
    page.mouse.up()
    windows["hold"] = (t0, time.time())

    camera = camera_check(page, geo, server, shots)

    # The trial's outcome is on screen for a moment before the page moves on.
    wait_panel(page, "Time is up", 25)
    shots(page, "teleop-time-up")

    # Questionnaire after Robot A, keyboard only: Tab into each radio group, arrows to choose.
    page.locator("form#questionnaire").wait_for(timeout=15_000)
    check_html_page(page, "questionnaire A")
    shots(page, "questionnaire-robot-a")
    keyboard_answers = {"predictable": 4, "tlx.mental": 15, "tlx.physical": 5, "tlx.temporal": 10}
    keyboard_answers |= {"tlx.performance": 20, "tlx.effort": 10, "tlx.frustration": 5}
    for item, value in keyboard_answers.items():
        page.keyboard.press("Tab")
        name = page.evaluate("() => document.activeElement.name")
        assert name == item, f"Tab reached {name!r}, expected the first radio of {item!r}"
        presses = value - 2 if item == "predictable" else value // 5 - 1
        page.keyboard.press("ArrowRight")  # moves to the second choice and checks it
        for _ in range(presses):
            page.keyboard.press("ArrowRight")
    page.keyboard.press("Tab")
    assert page.evaluate("() => document.activeElement.type") == "submit"
    page.keyboard.press("Enter")

    # Teleop, Robot B: key press → robot moving on screen, measured in the browser.
    wait_panel(page, TELEOP_TEXT, 20)
    until = time.monotonic() + 17.5  # the trial runs 20 s; stop pressing before it ends
    shots(page, "teleop-robot-b")
    latency = measure_latency(page, server, db, pid, until)

    page.locator("form#questionnaire").wait_for(timeout=30_000)
    check_html_page(page, "questionnaire B")
    mouse_answers = {"predictable": 2} | {f"tlx.{k}": 50 for k in ("mental", "physical", "temporal")}
    mouse_answers |= {f"tlx.{k}": 30 for k in ("performance", "effort", "frustration")}
    for item, value in mouse_answers.items():
        page.locator(f'[data-item="{item}"]').get_by_label(str(value), exact=False).first.check()
    shots(page, "questionnaire-robot-b")
    page.get_by_role("button", name="Submit answers").click()

    # Final questionnaire: a free text, typed.
    box = page.get_by_label(re.compile("Anything else you would like to tell us"))
    box.wait_for()
    check_html_page(page, "final questionnaire")
    box.focus()
    page.keyboard.type("The robot followed my keys.")
    shots(page, "final-questionnaire")
    page.keyboard.press("Tab")
    page.keyboard.press("Enter")

    code = page.locator("#completion-code")
    code.wait_for()
    assert code.inner_text().strip() == CODE
    check_html_page(page, "done")
    shots(page, "done")

    # -- what the database holds ---------------------------------------------------------------
    participant = rows(server, db, select(Participant).where(Participant.id == pid))[0]
    assert participant.status == "completed" and participant.completed_at is not None

    predictions = rows(server, db, select(Prediction).where(Prediction.participant_id == pid).order_by(Prediction.id))
    assert len(predictions) == 2
    for pred, want in zip(predictions, clicks, strict=True):
        assert pred.clicked == pytest.approx(list(want), abs=0.03), "the clicked point is not where the mouse was"
        assert pred.true_outcome is not None and pred.error is not None

    trials = teleop_trials(server, db, pid)
    assert [t.outcome for t in trials] == ["timeout", "timeout"]
    steps_a = steps_of(server, db, trials[0].id)
    assert [s.t for s in steps_a] == list(range(1, len(steps_a) + 1))
    assert len(steps_a) == 20 * 20  # time_limit_s × control_rate_hz
    assert 1.0 in x_in(steps_a, *windows["L"]), "no step with x = +1 while L was held"
    assert -1.0 in x_in(steps_a, *windows["J"]), "no step with x = -1 while J was held"
    assert -1.0 in x_in(steps_a, *windows["hold"]), "no step with x = -1 while the hold button was pressed"
    slid = {v for v in x_in(steps_a, *windows["slider"]) if 0.2 < v < 0.95}
    assert slid, f"no step with the slider's value (the slider showed {slider_value})"
    # Nothing steered before L, the first control used: the first non-zero command is +1, stamped no earlier than
    # 0.5 s before the press (a step carries its clock round's time, and a loaded machine runs a round late).
    first = next(s for s in steps_a if s.user_action[0] != 0.0)
    assert first.user_action[0] == 1.0 and first.at >= utc(windows["L"][0] * 1000 - 500), first
    # Where a command was logged, the robot moved that way (the positions, not only the step count)
    for st in steps_a:
        dx = st.next_state[0] - st.state[0]
        if abs(st.user_action[0]) > 0.2 and abs(st.state[0]) < 1.95:  # away from the arena's wall
            assert dx * st.user_action[0] > 0, f"step {st.t}: command {st.user_action[0]} but x moved {dx:+.4f}"
    moved = np.abs(np.diff([st.next_state[0] for st in steps_a if st.t > 20]))
    assert (moved > 0).sum() >= 40, "the robot hardly moved in x during the trial"

    answers = rows(server, db, select(Answer).where(Answer.participant_id == pid))
    got = {(a.questionnaire, a.item_id): (a.value_number if a.value_text is None else a.value_text) for a in answers}
    want_answers = {("after_block:0", k): v for k, v in keyboard_answers.items()}
    want_answers |= {("after_block:1", k): v for k, v in mouse_answers.items()}
    want_answers[("final", "comments")] = "The robot followed my keys."
    assert got == want_answers, f"answers differ: {sorted(set(got.items()) ^ set(want_answers.items()))}"

    kinds = [e.kind for e in rows(server, db, select(Event).where(Event.participant_id == pid).order_by(Event.id))]
    assert "connect" in kinds

    assert camera["settled_shift_px"] <= 3, f"the camera moved: {camera}"
    # Every key press moves the robot on screen (a press or two may wait past the watch on a slow frame).
    assert latency["presses"] >= 10, f"only {latency['presses']} presses fitted into the trial"
    assert latency["missed"] <= 2, f"{latency['missed']} of {latency['presses']} presses never moved the robot"
    assert latency["unmoved_in_log"] == 0, f"{latency['unmoved_in_log']} presses left no move in the step log"


def camera_check(page, geo: Canvas, server: LiveServer, shots: Shots) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Drag, scroll and press W/A/S/D/Q/E/arrows on the canvas; the view must come back to top-down."""
    frame = scene_frame(page)
    before = frame.evaluate("() => __e2e.box()")
    empty = geo.to_page(-1.5, -1.5)  # a corner of the arena with nothing on it
    page.mouse.click(*empty)  # the scene frame gets the focus, as a participant's first click would give it
    page.mouse.move(*empty)
    page.mouse.down()
    for i in range(1, 11):
        page.mouse.move(empty[0] + 25 * i, empty[1] - 12 * i)
        time.sleep(0.02)
    during = frame.evaluate("() => __e2e.box()")
    page.mouse.up()
    page.mouse.wheel(0, -400)
    for key in ("KeyW", "KeyA", "KeyS", "KeyD", "KeyQ", "KeyE", "ArrowUp", "ArrowLeft", "ArrowDown", "ArrowRight"):
        page.keyboard.down(key)
        time.sleep(0.1)
        page.keyboard.up(key)
    time.sleep(0.8)
    after = frame.evaluate("() => __e2e.box()")
    shots(page, "teleop-robot-a-after-keys-slider-hold-drag")
    cams = [s.client.camera for s in server.app.state.scene.scenes]  # type: ignore[attr-defined]
    result = {
        "during_drag_shift_px": float(max(abs(a - b) for a, b in zip(before, during, strict=True))),
        "settled_shift_px": float(max(abs(a - b) for a, b in zip(before, after, strict=True))),
        "server_camera_position": [list(map(float, c.position)) for c in cams],
    }
    print(f"\ncamera: arena box before {before}, during the drag {during}, after {after}; {result}")
    for c in cams:
        assert c.position == pytest.approx((0.0, 0.0, CAMERA_HEIGHT), abs=1e-2)
    return result


def measure_latency(page, server: LiveServer, db: Session, pid: int, until: float) -> dict[str, object]:  # type: ignore[no-untyped-def]
    """Key down → the robot's x on the canvas changed, LATENCY_PRESSES times; also key down → logged step."""
    geo = canvas(page)
    frame = scene_frame(page)
    page.locator("#step-title").focus()  # keys go to the page, as after any click outside the scene
    region = geo.region(-0.3, 2.0, -2.0, 2.0)  # right of the labels of the goal and the target
    screen_ms: list[float] = []
    frame_ms: list[float] = []
    presses: list[tuple[float, float]] = []  # (key-down wall-clock ms, expected x)
    misses = 0
    for i in range(LATENCY_PRESSES):
        if time.monotonic() > until - 2.5:
            break  # a press must not outlast the trial
        key, sign = ("KeyL", 1.0) if i % 2 == 0 else ("KeyJ", -1.0)
        base = frame.evaluate("([r, t]) => __e2e.watch(r, t, 1200)", [region, MOVE_PX])
        if base is None:
            misses += 1
            time.sleep(0.2)
            continue
        page.keyboard.down(key)
        frame.wait_for_function("() => __e2e.result", polling=20, timeout=5000)
        result = frame.evaluate("() => __e2e.result")
        key_at, key_wall = page.evaluate("() => [window.__e2eKeyAt, window.__e2eKeyWall]")
        time.sleep(0.06)
        page.keyboard.up(key)
        presses.append((key_wall, sign))
        if result.get("timeout"):
            misses += 1
        else:
            screen_ms.append(result["seenAt"] - key_at)
            frame_ms.append(result["frameAt"] - key_at)
        time.sleep(0.2)  # the robot stops, the next watch starts from rest
    steps = steps_of(server, db, teleop_trials(server, db, pid)[1].id)
    server_ms = []
    unmoved = 0  # presses whose logged steps show no move of the robot in the key's direction
    for key_wall, sign in presses:
        first = next((s for s in steps if s.at >= utc(key_wall) and s.user_action[0] == sign), None)
        if first is not None:
            server_ms.append((first.at - utc(key_wall)).total_seconds() * 1000)
        if first is None or (first.next_state[0] - first.state[0]) * sign <= 0:
            unmoved += 1

    def summary(values: list[float]) -> dict[str, float | None]:
        if not values:
            return {"n": 0, "median_ms": None, "p95_ms": None}
        ordered = sorted(values)
        p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
        return {"n": len(values), "median_ms": round(statistics.median(values), 1), "p95_ms": round(p95, 1)}

    report = {
        "what": "key down (page) -> robot's x changed on the scene canvas (pixels read in the browser)",
        "study": E2E_STUDY.name,
        "renderer": frame.evaluate(RENDERER_JS),
        "scene_pixel_ratio": frame.evaluate("() => { const c = __e2e.canvas(); return c.width / c.clientWidth; }"),
        "presses": len(presses),
        "moved": len(screen_ms),
        "missed": misses,
        "unmoved_in_log": unmoved,
        "key_to_screen": summary(screen_ms),
        "key_to_frame_start": summary(frame_ms),
        "key_to_logged_step": summary(server_ms),
        "target_median_ms": 100,
        "samples_key_to_screen_ms": [round(v, 1) for v in screen_ms],
    }
    OUT.mkdir(exist_ok=True)
    (OUT / "latency.json").write_text(json.dumps(report, indent=2))
    s, f, d = report["key_to_screen"], report["key_to_frame_start"], report["key_to_logged_step"]
    print(
        f"\nlatency key→screen: median {s['median_ms']} ms, p95 {s['p95_ms']} ms (n={s['n']}, missed {misses}); "
        f"key→frame start: median {f['median_ms']} ms, p95 {f['p95_ms']} ms; "
        f"key→logged step: median {d['median_ms']} ms, p95 {d['p95_ms']} ms (n={d['n']}); "
        f"renderer {report['renderer']!r} at pixel ratio {report['scene_pixel_ratio']:.2f}"
    )
    return report


# -- resume and takeover --------------------------------------------------------------------------
def test_a_reload_resumes_the_teleop_trial_and_a_second_tab_takes_over(
    server: LiveServer, context, shots: Shots, db: Session
) -> None:  # type: ignore[no-untyped-def]
    page = context.new_page()
    page.goto(f"{server.url}/join/{SLUG}")
    page.get_by_role("button", name="I agree").click()  # the participant exists from consent on
    page.wait_for_function("() => localStorage.getItem('viser-user:ioda-token')")
    token = page.evaluate("() => localStorage.getItem('viser-user:ioda-token')")
    with server.platform.live(token) as live:  # straight to the first teleop trial
        session = live.session
        while session.step.phase != "teleop":
            if session.step.phase == "familiarisation":
                session.finish_rollout()
            elif session.step.phase == "prediction":
                session.submit_prediction([0.0, 0.0])
            else:
                session.accept()
        pid = session.participant.id
    page.reload()
    wait_panel(page, TELEOP_TEXT)
    hold_key(page, "KeyL", 0.5)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not (trials := teleop_trials(server, db, pid)):
        time.sleep(0.2)
    trial_id = trials[0].id
    while len(steps_of(server, db, trial_id)) < 30:
        time.sleep(0.2)
    shots(page, "resume-before-reload")

    page.reload()
    wait_panel(page, "(resumed)")
    shots(page, "resume-after-reload")
    reloaded_at = time.time()
    window = hold_key(page, "KeyJ", 0.6)
    time.sleep(0.3)
    trials = teleop_trials(server, db, pid)
    assert [t.id for t in trials] == [trial_id], "the reload started another trial"
    steps = steps_of(server, db, trial_id)
    assert [s.t for s in steps] == list(range(1, len(steps) + 1)), "step t has a gap or a duplicate"
    assert any(s.at > utc(reloaded_at * 1000) for s in steps), "the trial did not continue after the reload"
    assert -1.0 in x_in(steps, *window), "keys do not work after the reload"

    # A second tab of the same browser takes over; the first one says so.
    second = context.new_page()
    second.goto(f"{server.url}/session")
    wait_panel(second, "trial 1 of 1")
    wait_panel(page, re.compile("This session continues in another tab"), 15)
    assert TAKEN_OVER.startswith("**This session continues in another tab")
    shots(page, "takeover-old-tab")
    wait_panel(second, TELEOP_TEXT)
    shots(second, "takeover-new-tab")
    taken_at = time.time()
    deadline = time.monotonic() + 8
    while time.monotonic() < deadline:
        steps = steps_of(server, db, trial_id)
        if any(s.at > utc(taken_at * 1000) for s in steps):
            break
        time.sleep(0.25)
    trial = teleop_trials(server, db, pid)
    assert [t.id for t in trial] == [trial_id]
    assert [s.t for s in steps] == list(range(1, len(steps) + 1))
    detail = (
        f"{len(steps)} steps, last at {steps[-1].at}, taken over at {utc(taken_at * 1000)}, outcome {trial[0].outcome}"
    )
    assert any(s.at > utc(taken_at * 1000) for s in steps), f"the new tab does not run the trial: {detail}"
    kinds = [e.kind for e in rows(server, db, select(Event).where(Event.participant_id == pid).order_by(Event.id))]
    assert kinds.count("connect") >= 3 and "takeover" in kinds, kinds
