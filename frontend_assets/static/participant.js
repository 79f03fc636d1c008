// The participant shell: keeps the page on the participant's current step.
// Vanilla JS, no build step, no CDN. The server renders every step's HTML; this script swaps it in,
// sends the participant's actions to /api/session/*, hands the token to the 3-D scene and keeps the
// scene mounted across consecutive scene steps.
(() => {
  "use strict";

  const TOKEN_KEY = "viser-user:ioda-token"; // viser's localStorage namespace + the scene's key
  const SCENE = new Set(["familiarisation", "prediction", "practice", "teleop"]);
  const STEERING = new Set(["practice", "teleop"]);
  const FINAL = new Set(["done", "ended"]);
  // The scene advances its phases itself: the page long-polls, and the server answers as soon as the
  // session leaves the step shown. Elsewhere only another tab can move the session on.
  const LONG_POLL_S = 25;
  const POLL_PAGE_MS = 5000;
  const RETRY_MS = 1000;
  const PAUSED = "The study is paused for a moment while the server restarts. Keep this page open: you will continue where you left off.";
  const CAMERA_KEYS = new Set(["w", "a", "s", "d", "q", "e", "arrowup", "arrowdown", "arrowleft", "arrowright"]);

  const main = document.getElementById("main");
  const statusEl = document.getElementById("status");
  let shown = { offset: Number(document.body.dataset.offset), phase: document.body.dataset.phase };
  let busy = false;
  let pollTimer = 0;

  function say(text, problem) {
    statusEl.textContent = text;
    statusEl.classList.toggle("problem", Boolean(problem));
  }

  async function call(method, path, body) {
    const init = { method, credentials: "same-origin", cache: "no-store", headers: { Accept: "application/json" } };
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    const res = await fetch(path, init);
    let data = null;
    try { data = await res.json(); } catch (_) { data = null; }
    return { status: res.status, data };
  }

  function storeToken(state) {
    if (!state.token) return;
    try { localStorage.setItem(TOKEN_KEY, state.token); } catch (_) { /* storage blocked: the scene says so */ }
  }

  function showProgress(state) {
    const text = document.getElementById("progress-text");
    if (text.textContent !== state.progress.text) text.textContent = state.progress.text;
    const bar = document.getElementById("progress-bar");
    bar.max = Math.max(state.progress.steps, 1);
    bar.value = state.progress.step;
    document.title = state.progress.label + " · " + state.study.title;
  }

  function lost() {
    clearTimeout(pollTimer);
    main.innerHTML = '<section class="step"><h1 tabindex="-1">Please use your study link</h1>' +
      "<p>This browser has no active study session. Open the link you were given to join the study.</p></section>";
    main.querySelector("h1").focus();
  }

  // -- the scene ----------------------------------------------------------------------------------
  function mountScene(state) {
    const frame = main.querySelector("iframe[data-scene]");
    if (!frame || frame.getAttribute("src")) return;
    storeToken(state); // the scene reads it from localStorage when it connects
    frame.addEventListener("load", () => watchKeys(frame.contentWindow));
    const ws = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/scene/ws";
    frame.src = "/scene/?websocket=" + encodeURIComponent(ws) + (softwareRenderer() ? "&fixedDpr=0.5" : "");
  }

  // Without a GPU (software WebGL) a frame of the scene at full resolution takes ~60 ms, which a participant
  // feels as lag on every key press; at half resolution ~35 ms. With a GPU the scene keeps full resolution.
  // (fixedDpr is absolute: half a pixel per CSS pixel, so the same frame cost on any display.)
  function softwareRenderer() {
    try {
      const gl = document.createElement("canvas").getContext("webgl2") || document.createElement("canvas").getContext("webgl");
      if (!gl) return false;
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      const renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER) || "");
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
      return /swiftshader|llvmpipe|softpipe|software/i.test(renderer);
    } catch (_) { return false; }
  }

  // Teleop keys J / L go to /scene/control; viser's own camera keys are swallowed so the view stays put.
  // `wanted` is what the held keys say; it is sent whenever it changes and again whenever the socket
  // (re)opens, so a key pressed before the socket was ready, or held into a trial, still steers.
  let control = null;
  let wanted = 0;
  let sent = null;
  const held = new Set();

  function openControl() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/scene/control";
    const socket = new WebSocket(url);
    control = socket;
    socket.addEventListener("open", () => { sent = null; flush(); });
    socket.addEventListener("close", () => {
      if (control !== socket) return;
      control = null;
      sent = null;
      setTimeout(() => { if (!control && STEERING.has(shown.phase)) openControl(); }, 1000);
    });
  }

  function updateControl() {
    if (STEERING.has(shown.phase) && !control) openControl();
    if (!STEERING.has(shown.phase) && control) { const c = control; control = null; c.close(); }
  }

  function flush() {
    if (!control || control.readyState !== WebSocket.OPEN || wanted === sent) return;
    control.send(JSON.stringify({ value: wanted }));
    sent = wanted;
  }

  function send(value) {
    wanted = value;
    flush();
  }

  function onKey(event) {
    const key = (event.key || "").toLowerCase();
    const t = event.target;
    const typing = t && (t.closest && t.closest("input, textarea, select, [role=slider], [contenteditable]"));
    if (CAMERA_KEYS.has(key) && SCENE.has(shown.phase) && event.view !== window && !typing) {
      event.stopImmediatePropagation(); // inside the scene frame: keep viser's camera from moving
      event.preventDefault();
      return;
    }
    if ((key !== "j" && key !== "l") || !STEERING.has(shown.phase) || typing) return;
    event.preventDefault();
    // The key pressed last wins while it is held: rolling from J to L (L down before J is up) turns the robot
    // at once, rather than stopping it for a tick as "both held = nothing" would.
    if (event.type === "keydown") { if (event.repeat) return; held.delete(key); held.add(key); } else { held.delete(key); }
    const last = [...held].pop();
    send(last === "l" ? 1 : last === "j" ? -1 : 0);
  }

  function release() { held.clear(); send(0); }

  function watchKeys(win) {
    try {
      win.addEventListener("keydown", onKey, true);
      win.addEventListener("keyup", onKey, true);
      win.addEventListener("blur", release);
      guardCamera(win);
      hideViewerSettings(win.document);
      hideRendererNotice(win.document);
      revealPanel(win.document);
    } catch (_) { /* not same-origin: the scene's own controls still work */ }
  }

  // viser's panel header has a settings button (render quality, camera controls, dark mode): nothing
  // a participant needs, and a way to lose the view. viser offers no option to hide it.
  function hideViewerSettings(doc) {
    const style = doc.createElement("style");
    // (No :has() here: it makes every DOM change of the panel re-match the selector.)
    style.textContent = '[data-testid="floating-panel-handle"] .mantine-ActionIcon-root { display: none !important; }';
    doc.head.appendChild(style);
  }

  // The scene page keeps viser's panel hidden until the scene's own controls have arrived (their marker is the
  // first thing the scene adds), so viser's default panel never flashes.
  function revealPanel(doc) {
    const ready = () => {
      if (!doc.getElementById("ioda-scene-ready")) return false;
      doc.documentElement.classList.add("ioda-ready");
      return true;
    };
    if (ready()) return;
    const observer = new MutationObserver(() => { if (ready()) observer.disconnect(); });
    observer.observe(doc.body || doc.documentElement, { childList: true, subtree: true });
  }

  // On a software renderer viser tells the participant to check their browser settings: nothing they can or
  // should do (the page has already lowered the resolution), so that one notice is hidden.
  function hideRendererNotice(doc) {
    const observer = new MutationObserver(() => {
      for (const title of doc.querySelectorAll(".mantine-Notification-title")) {
        if (title.textContent.includes("Software WebGL")) {
          title.closest(".mantine-Notification-root").style.display = "none";
          observer.disconnect();
        }
      }
    });
    observer.observe(doc.body || doc.documentElement, { childList: true, subtree: true });
    setTimeout(() => observer.disconnect(), 20000); // it shows at start-up or not at all
  }

  // viser's camera has no lock: drags, wheel and right-clicks that start on the 3-D canvas never
  // reach it, so the top-down view cannot be lost. Clicks (predictions) and the panel's own
  // widgets (the slider is dragged too) are untouched.
  function guardCamera(win) {
    let fromCanvas = false;
    const onCanvas = (e) => e.target && e.target.tagName === "CANVAS";
    const stop = (e) => { e.stopImmediatePropagation(); e.preventDefault(); };
    win.addEventListener("pointerdown", (e) => {
      fromCanvas = onCanvas(e);
      if (fromCanvas && e.button !== 0) stop(e);
    }, true);
    win.addEventListener("pointerup", () => { fromCanvas = false; }, true);
    win.addEventListener("pointermove", (e) => { if (fromCanvas && e.buttons) e.stopImmediatePropagation(); }, true);
    win.addEventListener("wheel", (e) => { if (onCanvas(e)) stop(e); }, { capture: true, passive: false });
    win.addEventListener("contextmenu", stop, true);
  }

  // -- rendering ----------------------------------------------------------------------------------
  function render(state) {
    storeToken(state);
    showProgress(state);
    if (state.offset === shown.offset && state.phase === shown.phase) return;
    const keepScene = SCENE.has(shown.phase) && state.scene && main.querySelector("iframe[data-scene]");
    shown = { offset: state.offset, phase: state.phase };
    document.body.dataset.phase = state.phase;
    document.body.dataset.offset = String(state.offset);
    document.body.classList.toggle("scene-mode", state.scene);
    if (keepScene) {
      // No reload between trials: only the heading and the instruction line change.
      const section = main.querySelector(".step");
      section.dataset.phase = state.phase;
      section.dataset.offset = String(state.offset);
      section.querySelector("h1").textContent = state.page.heading;
      section.querySelector("#scene-instruction").textContent = state.page.instruction;
    } else {
      main.innerHTML = state.html;
      mountScene(state);
      main.querySelector("h1").focus();
      const link = main.querySelector("[data-redirect]");
      if (link) setTimeout(() => location.assign(link.href), 4000);
    }
    updateControl();
  }

  async function refresh(wait) {
    try {
      const query = wait ? "&after=" + shown.offset + "&wait=" + wait : "";
      const r = await call("GET", "/api/session?html=true" + query);
      if (r.status === 401) { lost(); return null; }
      // 502-504: the server is restarting (the proxy answers for it); the poll goes on and resumes the page.
      if (r.status >= 502 && r.status <= 504) { say(PAUSED, true); return null; }
      if (r.status !== 200) return null;
      if (!busy) { render(r.data); mountScene(r.data); } // mountScene: a no-op once the frame has its src
      if (statusEl.textContent.startsWith("Connection lost") || statusEl.textContent === PAUSED) say("");
      return r.data;
    } catch (_) {
      say("Connection lost. Trying again…", true);
      return null;
    }
  }

  function schedule() {
    clearTimeout(pollTimer);
    if (FINAL.has(shown.phase)) return;
    if (!SCENE.has(shown.phase)) {
      pollTimer = setTimeout(async () => { await refresh(); schedule(); }, POLL_PAGE_MS);
      return;
    }
    pollTimer = setTimeout(async () => {
      const state = await refresh(LONG_POLL_S);
      // Straight back to waiting; a failed poll, or one answered while an action is in flight, retries
      // a little later, so the loop never spins.
      pollTimer = setTimeout(schedule, state && !busy ? 0 : RETRY_MS);
    }, 0);
  }

  async function act(path, body) {
    if (busy) return null;
    busy = true;
    const buttons = [...main.querySelectorAll("button")];
    buttons.forEach((b) => { b.disabled = true; });
    try {
      const r = await call("POST", path + "?offset=" + shown.offset + "&html=true", body);
      if (r.status === 200) { say(""); busy = false; render(r.data); schedule(); }
      else if (r.status === 401) lost();
      else if (r.status === 409 || r.status === 410) {
        say(r.status === 409 ? "This page was out of date, so it now shows where you are." : "", r.status === 409);
        busy = false;
        await refresh();
      } else if (r.status !== 422) say((r.data && r.data.detail) || "Something went wrong. Please try again.", true);
      return r;
    } catch (_) {
      say("Could not reach the study server. Please check your connection and try again.", true);
      return null;
    } finally {
      busy = false;
      buttons.forEach((b) => { b.disabled = false; });
    }
  }

  // -- questionnaires -----------------------------------------------------------------------------
  function setError(item, text) {
    item.classList.toggle("invalid", Boolean(text));
    item.querySelector(".error").textContent = text;
  }

  async function submitForm(form) {
    const answers = {};
    const missing = [];
    form.querySelectorAll("[data-item]").forEach((item) => {
      const id = item.dataset.item;
      const area = item.querySelector("textarea");
      if (area) { answers[id] = area.value; return; }
      const checked = item.querySelector("input:checked");
      if (checked) { answers[id] = Number(checked.value); setError(item, ""); }
      else { missing.push(item); setError(item, "Please choose an answer."); }
    });
    if (missing.length) {
      say(missing.length === 1 ? "One question still needs an answer." : missing.length + " questions still need an answer.", true);
      missing[0].querySelector("input").focus();
      return;
    }
    const r = await act("/api/session/answers", answers);
    if (r && r.status === 422) {
      const detail = r.data && typeof r.data.detail === "string" ? r.data.detail : "Some answers could not be read.";
      const item = r.data && r.data.item ? form.querySelector('[data-item="' + CSS.escape(r.data.item) + '"]') : null;
      if (item) { setError(item, detail); (item.querySelector("input, textarea") || item).focus(); }
      say(detail, true);
    }
  }

  async function copyCode() {
    const code = main.querySelector("#completion-code");
    let ok = false;
    try { await navigator.clipboard.writeText(code.textContent.trim()); ok = true; } catch (_) {
      const range = document.createRange(); // http on a LAN host has no clipboard API: select and copy
      range.selectNodeContents(code);
      const sel = window.getSelection();
      sel.removeAllRanges();
      sel.addRange(range);
      try { ok = document.execCommand("copy"); } catch (_) { ok = false; }
    }
    say(ok ? "Code copied." : "Please copy the code by hand: it is selected.");
  }

  main.addEventListener("click", (event) => {
    const button = event.target.closest("[data-action]");
    if (!button) return;
    const confirm = main.querySelector("#decline-confirm");
    switch (button.dataset.action) {
      case "consent": act("/api/session/consent"); break;
      case "continue": act("/api/session/continue"); break;
      case "decline": act("/api/session/decline"); break;
      case "ask-decline": confirm.hidden = false; confirm.querySelector("button").focus(); break;
      case "cancel-decline": confirm.hidden = true; main.querySelector('[data-action="ask-decline"]').focus(); break;
      case "copy": copyCode(); break;
      default: break;
    }
  });
  main.addEventListener("submit", (event) => { event.preventDefault(); submitForm(event.target); });
  main.addEventListener("change", (event) => {
    const item = event.target.closest("[data-item]");
    if (item) setError(item, "");
  });
  document.addEventListener("keydown", onKey, true);
  document.addEventListener("keyup", onKey, true);
  window.addEventListener("blur", release);

  // The study is one page: Back would leave it (to a blank tab or the recruiting site). A guard entry keeps
  // the participant here, on the same step, with a short note; a page restored from the browser's cache
  // asks the server where the session is.
  const BACK_NOTE = "The study continues on this page. Use the buttons on the page to go on.";
  history.replaceState({ ioda: "base" }, "");
  history.pushState({ ioda: "guard" }, "");
  window.addEventListener("popstate", () => {
    history.pushState({ ioda: "guard" }, "");
    say(BACK_NOTE);
  });
  window.addEventListener("pageshow", (event) => { if (event.persisted) refresh(); });

  // Start: the token goes to localStorage before the scene frame (if any) gets its src.
  document.body.classList.toggle("scene-mode", SCENE.has(shown.phase));
  (async () => {
    await refresh(); // stores the token, then gives the server-rendered scene frame its src
    updateControl();
    schedule();
  })();
})();
