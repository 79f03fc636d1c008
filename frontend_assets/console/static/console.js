// The experimenter's console. Vanilla JS, no build step, no CDN. The server renders each page; this script keeps the
// progress and the analysis current, opens the scene viewers, reads a chosen YAML file into the form and loads files
// in chunks. Every request it makes that changes something carries the page's CSRF token.
(() => {
  "use strict";

  const body = document.body;
  const csrf = body.dataset.csrf || "";
  const SIGN_IN = "/console/sign-in?expired=1&next=" + encodeURIComponent(location.pathname);

  async function getJSON(path) {
    const res = await fetch(path, { credentials: "same-origin", cache: "no-store", headers: { Accept: "application/json" } });
    if (res.status === 401) { location.assign(SIGN_IN); throw new Error("signed out"); }
    if (!res.ok) throw new Error("HTTP " + res.status);
    return res.json();
  }

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") node.className = v; else node.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) node.append(c instanceof Node ? c : document.createTextNode(String(c)));
    return node;
  }

  function table(caption, headers, rows, id) {
    const t = el("table", { id });
    t.append(el("caption", {}, caption));
    t.append(el("thead", {}, el("tr", {}, ...headers.map((h) => el("th", { scope: "col" }, h)))));
    const tb = el("tbody");
    if (!rows.length) tb.append(el("tr", {}, el("td", { colspan: headers.length, class: "muted" }, "None yet.")));
    for (const r of rows) tb.append(r);
    t.append(tb);
    return t;
  }

  function duration(s) {
    if (s === null || s === undefined) return "–";
    s = Math.round(s);
    if (s < 60) return s + " s";
    const m = Math.floor(s / 60);
    return m < 60 ? m + " min " + (s % 60) + " s" : Math.floor(m / 60) + " h " + (m % 60) + " min";
  }

  // -- progress --------------------------------------------------------------------------------------
  function renderProgress(data) {
    const c = data.counts;
    document.getElementById("progress-counts").replaceChildren(
      el("p", {}, `${c.active} in progress · ${c.completed} completed · ${c.abandoned} dropped out · ` +
        `${c.withdrawn} withdrawn · ${c.declined} declined at consent · ${c.previews} previews (not counted)`));
    const cells = data.cells.map((x) => el("tr", {}, el("td", {}, "row " + (x.cell + 1)), el("td", {}, x.order.join(" → ")),
      el("td", {}, x.taken), el("td", {}, x.completed), el("td", {}, x.open)));
    document.getElementById("progress-cells").replaceChildren(
      table("Latin-square rows: seats filled", ["Row", "Condition order", "In progress", "Completed", "Offered again"], cells, "cells"));
    const people = data.participants.map((p) => {
      const flags = [];
      if (p.preview) flags.push(el("span", { class: "badge" }, "preview"));
      if (p.stuck) flags.push(el("span", { class: "badge stuck" }, "stuck: no activity for " + duration(p.idle_s)));
      const block = p.condition ? `${p.condition}` + (p.block ? ` (block ${p.block} of ${p.blocks})` : "") : "–";
      const actions = el("td", {}, el("a", { href: `/console/participants/${p.id}` }, "Trials"));
      if (p.scene) actions.append(" · ", el("a", { href: `/console/participants/${p.id}/live` }, "Watch live"));
      const row = el("tr", { class: p.stuck ? "stuck" : null, "data-participant": p.id },
        el("td", {}, String(p.id), " ", ...flags), el("td", {}, p.status), el("td", {}, p.phase), el("td", {}, p.step),
        el("td", {}, block), el("td", {}, duration(p.in_study_s)),
        el("td", {}, new Date(p.last_activity_at).toLocaleTimeString() + " (" + duration(p.idle_s) + " ago)"),
        el("td", {}, p.scene ? "in the scene" : p.connected ? "on a page" : "no"), actions);
      return row;
    });
    document.getElementById("progress-people").replaceChildren(table("Participants",
      ["Id", "Status", "Phase", "Step", "Condition (experimenter only)", "In study", "Last activity", "Connected", "Pages"],
      people, "participants"));
    const stuck = data.participants.filter((p) => p.stuck).length;
    document.getElementById("progress-status").textContent = `Updated ${new Date(data.at).toLocaleTimeString()}` +
      (stuck ? ` · ${stuck} stuck (no activity for ${duration(data.stuck_after_s)} while connected)` : "");
  }

  function followProgress(section) {
    const path = `/console/api/studies/${encodeURIComponent(section.dataset.slug)}/progress`;
    const tick = async () => {
      try { renderProgress(await getJSON(path)); } catch (e) {
        document.getElementById("progress-status").textContent = "Could not update (" + e.message + "); trying again.";
      }
      setTimeout(tick, 2000);
    };
    tick();
  }

  // -- analysis --------------------------------------------------------------------------------------
  function followAnalysis(section) {
    const slug = section.dataset.slug;
    const status = document.getElementById("analysis-status");
    const bar = document.getElementById("analysis-bar");
    const tick = async () => {
      let s;
      try { s = await getJSON(`/console/api/studies/${encodeURIComponent(slug)}/analysis`); } catch (e) {
        setTimeout(tick, 2000); return;
      }
      document.getElementById("analysis-output").textContent = s.output;
      const report = document.getElementById("analysis-report");
      if (s.state === "running") {
        status.textContent = `Running for ${duration(s.seconds)}: ${s.written} files written so far.`;
        bar.removeAttribute("value");
        setTimeout(tick, 1000);
      } else {
        bar.max = 1; bar.value = s.state === "none" ? 0 : 1;
        status.textContent = { none: "Not run yet.", done: `Done in ${duration(s.seconds)}.`, failed: "It failed: see what it printed below." }[s.state] || s.state;
      }
      if (s.report) {
        report.replaceChildren(el("a", { href: `/console/studies/${encodeURIComponent(slug)}/analysis/report.html`, class: "button primary", id: "open-report" }, "Open report.html"));
        report.hidden = false;
      }
    };
    tick();
  }

  // -- the scene viewer ------------------------------------------------------------------------------
  // viser warns about a software WebGL renderer (no GPU): an experimenter watching only needs the scene, which
  // the notice would cover.
  function quietRenderer(doc) {
    if (!doc) return;
    const quiet = () => {
      for (const t of doc.querySelectorAll(".mantine-Notification-title")) {
        if (/Software WebGL/.test(t.textContent)) t.closest(".mantine-Notification-root").style.display = "none";
      }
    };
    const hide = new MutationObserver(quiet);
    hide.observe(doc.documentElement, { childList: true, subtree: true });
    quiet();
    setTimeout(() => hide.disconnect(), 20000);
  }

  function openViewer(box) {
    // The scene server reads this key as a participant's page writes theirs; a console ticket says what to show.
    try { localStorage.setItem("viser-user:ioda-token", box.dataset.ticket); } catch (_) { /* blocked: the view says so */ }
    const ws = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/console/scene/ws";
    const frame = box.querySelector("iframe");
    frame.addEventListener("load", () => quietRenderer(frame.contentDocument));
    frame.src = "/console/scene/?websocket=" + encodeURIComponent(ws);
  }

  // -- forms -----------------------------------------------------------------------------------------
  function readYamlFile() {
    const input = document.getElementById("yaml-file");
    if (!input) return;
    input.addEventListener("change", async () => {
      const file = input.files && input.files[0];
      if (file) document.getElementById("yaml").value = await file.text();
    });
  }

  function uploads(form) {
    const say = (t) => { document.getElementById("upload-status").textContent = t; };
    const size = Number(form.dataset.chunk);
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      const file = document.getElementById("upload-file").files[0];
      if (!file) { say("Choose a file first."); return; }
      const name = file.name.replace(/[^A-Za-z0-9._-]/g, "-");
      for (let at = 0; at < file.size || at === 0; at += size) {
        const last = at + size >= file.size;
        const res = await fetch(`/console/api/imports/${encodeURIComponent(name)}?offset=${at}&last=${last ? 1 : 0}`, {
          method: "POST", credentials: "same-origin", body: file.slice(at, at + size),
          headers: { "X-CSRF-Token": csrf, "Content-Type": "application/octet-stream" },
        });
        if (res.status === 401) { location.assign(SIGN_IN); return; }
        if (!res.ok) {
          let detail = "HTTP " + res.status;
          try { detail = (await res.json()).detail || detail; } catch (_) { /* not JSON */ }
          say("The file was not loaded: " + detail); return;
        }
        say(`Loading ${name}: ${Math.min(100, Math.round(((at + size) / Math.max(file.size, 1)) * 100))}%`);
        if (last) break;
      }
      say(`Loaded ${name}.`);
      location.assign(`/console/imports/${encodeURIComponent(name)}`);
    });
  }

  const progress = document.getElementById("progress");
  if (progress) followProgress(progress);
  const analysis = document.getElementById("analysis");
  if (analysis) followAnalysis(analysis);
  const viewer = document.querySelector(".viewer[data-ticket]");
  if (viewer) openViewer(viewer);
  readYamlFile();
  const upload = document.getElementById("upload-form");
  if (upload) uploads(upload);
})();
