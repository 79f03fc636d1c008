"""Fixtures of the browser end-to-end tests: headless Chromium, the live platform, screenshots.

Chromium is Debian's (``/usr/bin/chromium``; ``playwright install`` cannot download a browser on these
machines). One browser at a time: the machine is small and shared.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine
from sqlalchemy.orm import Session

from tests.server.conftest import ADMIN_TOKEN
from tests.server.live_server import LiveServer, live_server

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
E2E_STUDY = ROOT / "frontend_assets" / "studies" / "browser-e2e.yaml"
OUT = ROOT / "out"
SHOTS = OUT / "screenshots"
VIEWPORT = {"width": 1280, "height": 720}
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

# Runs in every frame before its own scripts. In the scene frame, the WebGL canvas keeps its drawing
# buffer so the test can read the rendered pixels at any time (the latency and camera checks); in
# every frame, the last J/L key-down time is recorded on the top window, on one clock for all frames.
INIT_SCRIPT = """
(() => {
  const now = () => performance.timeOrigin + performance.now();
  window.__e2eNow = now;
  window.addEventListener("keydown", (e) => {
    const k = (e.key || "").toLowerCase();
    if ((k === "j" || k === "l") && !e.repeat) {
      try { window.top.__e2eKeyAt = now(); window.top.__e2eKeyWall = Date.now(); } catch (_) {}
    }
  }, true);
  if (!location.pathname.startsWith("/scene/")) return;
  const original = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, options) {
    if (kind === "webgl" || kind === "webgl2") options = Object.assign({}, options, { preserveDrawingBuffer: true });
    return original.call(this, kind, options);
  };
})();
"""


class Shots:
    """Numbered screenshots in ``out/screenshots/<nn>-<phase>.png``, in the order they were taken."""

    counter = itertools.count(1)

    def __init__(self) -> None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        self.pages: list[object] = []
        self.taken: list[Path] = []

    def __call__(self, page: object, phase: str) -> Path:
        name = re.sub(r"[^a-z0-9]+", "-", phase.lower()).strip("-")
        path = SHOTS / f"{next(self.counter):02d}-{name}.png"
        page.screenshot(path=str(path))  # type: ignore[attr-defined]
        self.taken.append(path)
        return path


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    report = yield
    setattr(item, f"rep_{report.when}", report)
    return report


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing (Debian package 'chromium'; scripts/test.sh installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture
def context(browser: object) -> Iterator[object]:
    ctx = browser.new_context(viewport=VIEWPORT)  # type: ignore[attr-defined]
    ctx.add_init_script(INIT_SCRIPT)
    ctx.set_default_timeout(30_000)
    yield ctx
    ctx.close()


@pytest.fixture
def shots(request: pytest.FixtureRequest, context: object) -> Iterator[Shots]:
    taker = Shots()
    yield taker
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        for i, page in enumerate(context.pages):  # type: ignore[attr-defined]
            try:
                taker(page, f"failure-{request.node.name}-tab{i + 1}")
            except Exception as exc:  # a crashed page cannot be photographed; say so and go on
                print(f"no failure screenshot of tab {i + 1}: {exc}")


@pytest.fixture
def db(server: LiveServer) -> Iterator[Session]:
    engine = create_engine(server.settings.database_url)
    with Session(engine) as s:
        yield s
    engine.dispose()


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    """The whole platform (app, scene, SQLite) serving the browser-e2e study."""
    with live_server(f"sqlite:///{tmp_path}/e2e.sqlite3", [E2E_STUDY.read_text()], ADMIN_TOKEN) as s:
        yield s
