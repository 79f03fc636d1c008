"""What the browser tests share: the scene frame and its panel, the canvas's world mapping, pixel probes, rows.

Screen geometry: the scene camera looks straight down from ``CAMERA_HEIGHT`` with vertical field of
view ``CAMERA_FOV`` (the canvas is wider than tall at 1280x720), so a world point (x, y) on the plane maps
linearly onto the canvas.
"""

from __future__ import annotations

import datetime as dt
import math
import re
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from playwright.sync_api import Error as PlaywrightError
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.db.models import Step, Trial
from server.scene.render import CAMERA_FOV, CAMERA_HEIGHT
from tests.server.live_server import LiveServer

NAMED_ROLES = ("radio", "textbox", "button", "checkbox", "slider", "spinbutton", "combobox", "link")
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
      // Bounding box of the grey workspace (flat-lit, one colour): where the camera puts the task on screen.
      // The robot, its arrow and trail may leave the workspace; they do not count.
      const { w, h } = this.geometry();
      const d = this.read(0, 0, w, h);
      const bg = [185, 185, 185];
      let x0 = w, y0 = h, x1 = -1, y1 = -1;
      for (let y = 0; y < h; y += 3) for (let x = 0; x < w; x += 3) {
        const i = 4 * (y * w + x);
        if (Math.abs(d[i] - bg[0]) + Math.abs(d[i + 1] - bg[1]) + Math.abs(d[i + 2] - bg[2]) < 10) {
          if (x < x0) x0 = x; if (x > x1) x1 = x; if (y < y0) y0 = y; if (y > y1) y1 = y;
        }
      }
      return [x0, y0, x1, y1];
    },
    until(probe, changed, timeoutMs) {
      // Every animation frame from now on: has probe() changed from its first value (changed(now, first))?
      // The check runs after every animation frame's callbacks (a task queued from the frame): the scene's own
      // render of that frame has run by then, whichever callback was registered first.
      const base = probe();
      this.result = null;
      if (!base) return null;
      const deadline = performance.now() + timeoutMs;
      const check = (ts) => {
        const p = probe();
        if (p && changed(p, base)) {
          this.result = { frameAt: performance.timeOrigin + ts, seenAt: performance.timeOrigin + performance.now(),
                          dx: p.x - base.x, turned: (p.angle || 0) - (base.angle || 0) };
          return;
        }
        if (performance.now() > deadline) { this.result = { timeout: true }; return; }
        requestAnimationFrame(step);
      };
      const step = (ts) => setTimeout(() => check(ts), 0);
      requestAnimationFrame(step);
      return base;
    },
    watch(region, threshold, timeoutMs) {
      // Has the robot's x moved by `threshold` pixels?
      const whole = this.robot(region);
      if (!whole) { this.result = null; return null; }
      // Then only a small window around the robot: reading pixels is slow on a software renderer.
      const near = [Math.round(whole.x - 60), Math.round(whole.y - 50), 120, 100];
      return this.until(() => this.robot(near), (p, base) => Math.abs(p.x - base.x) >= threshold, timeoutMs);
    },
    can(region) {
      // The watering can is the scene's only Okabe-Ito yellow: its pixels' centroid and principal axis (degrees).
      const [x0, y0, w, h] = region;
      const d = this.read(x0, y0, w, h);
      let n = 0, sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
      for (let i = 0; i < w * h; i++) {
        const r = d[4 * i], g = d[4 * i + 1], b = d[4 * i + 2];
        if (r > 150 && g > 140 && b < 110 && r - b > 90) {
          const x = i % w, y = Math.floor(i / w);
          n++; sx += x; sy += y; sxx += x * x; syy += y * y; sxy += x * y;
        }
      }
      if (n < 30) return null;
      const mx = sx / n, my = sy / n;
      const a = sxx / n - mx * mx, c = syy / n - my * my, b2 = sxy / n - mx * my;
      return { x: x0 + mx, y: y0 + my, n, angle: (0.5 * Math.atan2(2 * b2, a - c) * 180) / Math.PI };
    },
    watchTilt(region, thresholdDeg, timeoutMs) {
      // Has the can turned by `thresholdDeg` on screen?
      return this.until(() => this.can(region), (p, base) => Math.abs(p.angle - base.angle) >= thresholdDeg, timeoutMs);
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


@dataclass
class Perspective:
    """The scene canvas on the page, and the world → page mapping of a perspective camera (a 3-D task's view)."""

    left: float
    top: float
    width: float
    height: float
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov: float
    """Vertical field of view, radians."""

    def to_page(self, x: float, y: float, z: float = 0.0) -> tuple[float, float]:
        eye = np.asarray(self.position, float)
        forward = np.asarray(self.look_at, float) - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        d = np.array([x, y, z]) - eye
        scale = (self.height / 2) / math.tan(self.fov / 2)
        depth = float(d @ forward)
        return (
            self.left + self.width / 2 + scale * float(d @ right) / depth,
            self.top + self.height / 2 - scale * float(d @ up) / depth,
        )

    def region(self, x: float, y: float, z: float, half_px: int) -> list[int]:
        """A square of ``half_px`` around a world point, as [x, y, w, h] in canvas pixels."""
        px, py = self.to_page(x, y, z)
        return [round(px - self.left - half_px), round(py - self.top - half_px), 2 * half_px, 2 * half_px]


def perspective(page, position, look_at, fov_of) -> Perspective:  # type: ignore[no-untyped-def]
    """The canvas of the page's scene as ``Perspective``; ``fov_of(aspect)`` is the camera's field of view."""
    box = canvas(page)
    return Perspective(box.left, box.top, box.width, box.height, position, look_at, fov_of(box.width / box.height))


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


def hold_key(page, key: str, seconds: float, until=None, longest_s: float = 10.0) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Hold ``key`` for ``seconds``, and on (up to ``longest_s``) until ``until()`` holds: a busy machine may take
    longer to log the key's steps, and a test that asserts them must not depend on how busy it is."""
    page.keyboard.down(key)
    start = time.time()
    time.sleep(seconds)
    while until is not None and not until() and time.time() - start < longest_s:
        time.sleep(0.1)
    page.keyboard.up(key)
    return start, time.time()


def steer_with_keys(  # type: ignore[no-untyped-def]
    page,
    trial_of: Callable[[], Any],
    view_of: Callable[[Any], Any],
    decide: Callable[[Any, float], str | None],
    seconds: float,
    reaction_s: float = 0.3,
    look_every_s: float = 0.1,
) -> Any:
    """Steer the running trial as a person on a keyboard does, until it ends: look at it every ``look_every_s``
    (``view_of`` reads what a person reads off the screen), act on what was seen ``reaction_s`` ago (``decide``:
    the key to hold, or None, given that view and the seconds since the start), and roll from one key to the next
    (the new one down before the old one is up). ``trial_of`` gives the running trial (None between trials).
    Returns the ended trial."""
    held: str | None = None
    seen: deque[tuple[float, Any]] = deque()
    started = time.monotonic()
    trial = None
    while time.monotonic() < started + seconds:
        trial = trial_of() or trial
        if trial is not None and trial.done:
            break
        now = time.monotonic()
        seen.append((now, None if trial is None else view_of(trial)))
        while len(seen) > 1 and seen[1][0] <= now - reaction_s:
            seen.popleft()
        key = decide(seen[0][1], now - started)
        if key != held:
            if key is not None:
                page.keyboard.down(key)
            if held is not None:
                page.keyboard.up(held)
            held = key
        time.sleep(look_every_s)
    if held is not None:
        page.keyboard.up(held)
    assert trial is not None and trial.done, "the trial never ended"
    return trial


def answer_questionnaire(page, comment: str) -> None:  # type: ignore[no-untyped-def]
    """Answer every item of the questionnaire on the page (the middle of each scale, ``comment`` in text boxes)."""
    form = page.locator("form#questionnaire")
    form.wait_for(timeout=60_000)
    for item in form.locator("[data-item]").all():
        radios = item.locator("input[type=radio]")
        if radios.count():
            radios.nth(radios.count() // 2).check()
        else:
            item.locator("textarea").fill(comment)
    answered = form.element_handle()
    form.locator("button[type=submit]").click()
    # The page renders the next step in place: wait until this form is gone, or the next call would answer it again.
    page.wait_for_function("form => !form.isConnected", arg=answered, timeout=60_000)
