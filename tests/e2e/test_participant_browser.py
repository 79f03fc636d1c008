"""A participant in headless Chromium, from the join link to the completion code, and what it leaves in the database.

The walk: join link → consent (keyboard only) → instructions → familiarisation → two prediction clicks in
the 3-D canvas → teleop with J/L held, the viser slider and a hold button, plus camera drags and camera
keys → questionnaire (keyboard) → a second teleop trial during which key-to-screen latency is measured →
questionnaire (mouse) → final questionnaire → completion code. A second test reloads in the middle of a
teleop trial and then opens a second tab.

Screen geometry: the scene camera looks straight down from ``CAMERA_HEIGHT`` with vertical field of
view ``CAMERA_FOV``, so a world point (x, y) on the plane maps linearly onto the canvas.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from playwright.sync_api import Error as PlaywrightError
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from server.db.models import Answer, Event, Participant, Prediction, Step, Trial
from server.scene.render import CAMERA_FOV, CAMERA_HEIGHT
from server.scene.server import TAKEN_OVER
from tests.e2e.conftest import E2E_STUDY, OUT, Shots
from tests.server.live_server import LiveServer

SLUG = "browser-e2e"
CODE = "E2E-DONE-42"
TELEOP_TEXT = "Steer left and right"
NAMED_ROLES = ("radio", "textbox", "button", "checkbox", "slider", "spinbutton", "combobox", "link")
LATENCY_PRESSES = 20
MOVE_PX = 2.0
"""The robot counts as moved on screen when its x on the canvas changed by this many pixels (a tick moves ~6)."""

# Pixel helpers, installed in the scene frame. The robot is the only near-black thing on the plane;
# labels ("goal", "target 1") are near-black too, so the scan is limited to a region that holds none.
SCENE_JS = """
(() => {
  if (window.__e2e) return;
  const off = document.createElement("canvas");
  const g = off.getContext("2d", { willReadFrequently: true });
  window.__e2e = {
    canvas() {
      return [...document.querySelectorAll("canvas")].sort((a, b) => b.width * b.height - a.width * a.height)[0];
    },
    geometry() {
      const c = this.canvas();
      return { w: c.clientWidth, h: c.clientHeight };
    },
    read(x0, y0, w, h) {
      const c = this.canvas();
      const s = c.width / c.clientWidth;
      off.width = w; off.height = h;
      g.drawImage(c, x0 * s, y0 * s, w * s, h * s, 0, 0, w, h);
      return g.getImageData(0, 0, w, h).data;
    },
    robot(region) {
      const [x0, y0, w, h] = region;
      const d = this.read(x0, y0, w, h);
      let sx = 0, sy = 0, n = 0;
      for (let i = 0; i < w * h; i++) {
        if (d[4 * i] < 90 && d[4 * i + 1] < 90 && d[4 * i + 2] < 90) { sx += i % w; sy += Math.floor(i / w); n++; }
      }
      return n ? { x: x0 + sx / n, y: y0 + sy / n, n } : null;
    },
    box() {
      // Bounding box of everything that differs from the background (the arena and what is on it).
      const { w, h } = this.geometry();
      const d = this.read(0, 0, w, h);
      const bg = [d[4 * (w * 2 + w - 3)], d[4 * (w * 2 + w - 3) + 1], d[4 * (w * 2 + w - 3) + 2]];
      let x0 = w, y0 = h, x1 = -1, y1 = -1;
      for (let y = 0; y < h; y += 3) for (let x = 0; x < w; x += 3) {
        const i = 4 * (y * w + x);
        if (Math.abs(d[i] - bg[0]) + Math.abs(d[i + 1] - bg[1]) + Math.abs(d[i + 2] - bg[2]) > 12) {
          if (x < x0) x0 = x; if (x > x1) x1 = x; if (y < y0) y0 = y; if (y > y1) y1 = y;
        }
      }
      return [x0, y0, x1, y1];
    },
    watch(region, threshold, timeoutMs) {
      // From now on, every animation frame: has the robot's x moved by `threshold` pixels?
      const whole = this.robot(region);
      this.result = null;
      if (!whole) return null;
      // Then only a small window around the robot: reading pixels is slow on a software renderer.
      region = [Math.round(whole.x - 60), Math.round(whole.y - 50), 120, 100];
      const base = this.robot(region);
      const until = performance.now() + timeoutMs;
      // The check runs after every animation frame's callbacks (a task queued from the frame): the
      // scene's own render of that frame has run by then, whichever callback was registered first.
      const check = (ts) => {
        const p = this.robot(region);
        if (p && base && Math.abs(p.x - base.x) >= threshold) {
          this.result = { frameAt: performance.timeOrigin + ts, seenAt: performance.timeOrigin + performance.now(),
                          dx: p.x - base.x };
          return;
        }
        if (performance.now() > until) { this.result = { timeout: true }; return; }
        requestAnimationFrame(step);
      };
      const step = (ts) => setTimeout(() => check(ts), 0);
      requestAnimationFrame(step);
      return base;
    },
  };
})();
"""


SOFTWARE_GL = re.compile("swiftshader|llvmpipe|softpipe|software", re.IGNORECASE)
RENDERER_JS = """() => {
  const gl = document.createElement("canvas").getContext("webgl2");
  const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
  return gl ? String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER)) : "none";
}"""


# -- helpers --------------------------------------------------------------------------------------
def scene_frame(page):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        for frame in page.frames:
            if "/scene/" in frame.url:
                return frame
        time.sleep(0.1)
    raise AssertionError("the scene iframe never loaded")


def panel(page):  # type: ignore[no-untyped-def]
    return page.frame_locator("iframe#scene")


def wait_panel(page, text: str | re.Pattern[str], timeout_s: float = 30) -> None:  # type: ignore[no-untyped-def]
    panel(page).get_by_text(text).first.wait_for(timeout=timeout_s * 1000)


def seen_in_panel(page, text: str | re.Pattern[str], timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    try:
        wait_panel(page, text, timeout_s)
    except PlaywrightError:
        return False
    return True


@dataclass
class Canvas:
    """The scene canvas on the page, and the world → page mapping of the top-down camera."""

    left: float
    top: float
    width: float
    height: float

    @property
    def scale(self) -> float:  # pixels per metre
        return (self.height / 2) / (CAMERA_HEIGHT * math.tan(CAMERA_FOV / 2))

    def to_page(self, x: float, y: float) -> tuple[float, float]:
        return self.left + self.width / 2 + x * self.scale, self.top + self.height / 2 - y * self.scale

    def to_world(self, px: float, py: float) -> tuple[float, float]:
        return (px - self.left - self.width / 2) / self.scale, -(py - self.top - self.height / 2) / self.scale

    def region(self, x0: float, x1: float, y0: float, y1: float) -> list[int]:
        """A world rectangle as [x, y, w, h] in canvas pixels."""
        (ax, ay), (bx, by) = self.to_page(x0, y1), self.to_page(x1, y0)
        return [round(ax - self.left), round(ay - self.top), round(bx - ax), round(by - ay)]


def canvas(page) -> Canvas:  # type: ignore[no-untyped-def]
    frame = scene_frame(page)
    frame.evaluate(SCENE_JS)
    box = page.locator("iframe#scene").bounding_box()
    assert box is not None
    border = page.locator("iframe#scene").evaluate("f => [f.clientLeft, f.clientTop]")
    geo = frame.evaluate("() => __e2e.geometry()")
    return Canvas(box["x"] + border[0], box["y"] + border[1], geo["w"], geo["h"])


def check_html_page(page, what: str) -> None:  # type: ignore[no-untyped-def]
    """1280×720 without horizontal scrolling; every control has an accessible name."""
    widths = page.evaluate("() => [document.documentElement.scrollWidth, document.documentElement.clientWidth]")
    assert widths[0] <= widths[1], f"{what}: horizontal scroll at 1280×720 ({widths[0]} > {widths[1]} px)"
    unnamed = page.evaluate(
        """() => [...document.querySelectorAll("main input, main textarea, main select, main button")]
        .filter((el) => !(el.labels && el.labels.length) && !el.getAttribute("aria-label")
                        && !el.getAttribute("aria-labelledby") && !el.textContent.trim())
        .map((el) => el.outerHTML.slice(0, 120))"""
    )
    assert not unnamed, f"{what}: controls without a label: {unnamed}"
    snapshot = page.locator("main").aria_snapshot()
    nameless = [
        line for line in snapshot.splitlines() if re.match(rf"^\s*- ({'|'.join(NAMED_ROLES)})\s*(\[|:|$)", line)
    ]
    assert not nameless, f"{what}: the accessibility tree has unnamed controls: {nameless}"


def tab_to(page, selector: str, max_tabs: int = 6) -> int:  # type: ignore[no-untyped-def]
    for n in range(1, max_tabs + 1):
        page.keyboard.press("Tab")
        if page.evaluate("(s) => document.activeElement && document.activeElement.matches(s)", selector):
            return n
    raise AssertionError(f"{selector} not reached with {max_tabs} Tab presses")


def utc(ms: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(ms / 1000, dt.UTC)


@pytest.fixture
def db(server: LiveServer) -> Iterator[Session]:
    engine = create_engine(server.settings.database_url)
    with Session(engine) as s:
        yield s
    engine.dispose()


def rows(server: LiveServer, db: Session, stmt):  # type: ignore[no-untyped-def]
    server.platform.writer.flush()
    db.expire_all()
    return list(db.scalars(stmt))


def steps_of(server: LiveServer, db: Session, trial_id: int) -> list[Step]:
    return rows(server, db, select(Step).where(Step.trial_id == trial_id).order_by(Step.t))


def teleop_trials(server: LiveServer, db: Session, pid: int) -> list[Trial]:
    stmt = select(Trial).where(Trial.participant_id == pid, Trial.kind == "teleop").order_by(Trial.plan_index)
    return rows(server, db, stmt)


def x_in(steps: list[Step], start: float, end: float) -> set[float]:
    """The participant's x commands logged between two wall-clock times (seconds since the epoch)."""
    a, b = utc(start * 1000), utc(end * 1000)
    return {round(s.user_action[0], 2) for s in steps if a <= s.at <= b and s.user_action}


def hold_key(page, key: str, seconds: float) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    page.keyboard.down(key)
    start = time.time()
    time.sleep(seconds)
    page.keyboard.up(key)
    return start, time.time()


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
    watching = seen_in_panel(page, re.compile("Practice rollout [12] of 2"), 20)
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
    # The last prediction's "Thanks! Press Next" lasts only until the page's next poll (< 1 s), which
    # moves on to the instructions because the session has already advanced: no Next to press here.
    thanks_seen = seen_in_panel(page, "Thanks! Press", 3)
    shots(page, "prediction-2-thanks" if thanks_seen else "prediction-2-thanks-missed")
    print(f"\nlast prediction's 'Thanks! Press Next' seen: {thanks_seen}")

    page.get_by_role("button", name="Continue").wait_for()
    check_html_page(page, "instructions before teleop")
    shots(page, "instructions-teleop")
    tab_to(page, '[data-action="continue"]')
    page.keyboard.press("Enter")

    # Teleop, Robot A: keys, the slider, a hold button, then attempts to move the camera.
    wait_panel(page, re.compile(r"^\s*1\s*$"), 15)
    shots(page, "teleop-countdown")
    wait_panel(page, TELEOP_TEXT)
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
    windows["L"] = hold_key(page, "KeyL", 0.6)
    windows["J"] = hold_key(page, "KeyJ", 0.6)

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

    # "Time is up" stays only until the page's next poll (< 1 s): the session has already moved on.
    time_up_seen = seen_in_panel(page, "Time is up", 25)
    shots(page, "teleop-time-up" if time_up_seen else "teleop-time-up-missed")
    print(f"\n'Time is up' seen: {time_up_seen}")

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
    assert all(s.user_action[0] == 0.0 for s in steps_a if s.at < utc(windows["L"][0] * 1000 - 50))

    answers = rows(server, db, select(Answer).where(Answer.participant_id == pid))
    got = {(a.questionnaire, a.item_id): (a.value_number if a.value_text is None else a.value_text) for a in answers}
    want_answers = {("after_block:0", k): v for k, v in keyboard_answers.items()}
    want_answers |= {("after_block:1", k): v for k, v in mouse_answers.items()}
    want_answers[("final", "comments")] = "The robot followed my keys."
    assert got == want_answers, f"answers differ: {sorted(set(got.items()) ^ set(want_answers.items()))}"

    kinds = [e.kind for e in rows(server, db, select(Event).where(Event.participant_id == pid).order_by(Event.id))]
    assert "connect" in kinds

    assert camera["settled_shift_px"] <= 3, f"the camera moved: {camera}"
    assert latency["moved"] > 0, "the robot never moved on screen after a key press"
    assert latency["presses"] >= 5, f"only {latency['presses']} presses fitted into the trial"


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
    for key_wall, sign in presses:
        first = next((s for s in steps if s.at >= utc(key_wall) and s.user_action[0] == sign), None)
        if first is not None:
            server_ms.append((first.at - utc(key_wall)).total_seconds() * 1000)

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
    page.get_by_role("button", name="I agree").wait_for()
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
