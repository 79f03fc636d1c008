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
from dataclasses import dataclass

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
