// mitvol view: the page. It holds the state the user edits, sends it with every
// render request, and shows the newest image that comes back.
//
// Requests: at most one in flight. Changes made meanwhile coalesce into one
// follow-up request with the latest state, so a slow frame never builds a
// queue. The server drops stale requests too (another tab, a script), and the
// page only ever shows an image newer than the one it shows.
"use strict";

const $ = (id) => document.getElementById(id);

const view = {
  state: null,        // what the user set (sent with every request)
  accepted: null,     // the last state the server accepted (restored after a refusal)
  info: null,         // GET /api/state: defaults, limits, scene
  inFlight: false,
  queued: null,       // {preview} of the follow-up request, if any
  shown: 0,           // request number of the image on screen
  objectUrl: null,
};

// ------------------------------------------------------------------ requests

// The session's token, from the address the server printed (…/?token=…). The
// server answers API requests only with it; it travels in a header, never in a
// cookie, so no other page (another port of this host included) is sent it.
const TOKEN = new URLSearchParams(location.search).get("token") || "";

function api(path, options = {}) {
  return fetch(path, { ...options, headers: { ...(options.headers || {}), "X-Mitvol-Token": TOKEN } });
}

async function post(path, body) {
  return api(path, {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  });
}

async function errorOf(r) {
  try { return (await r.json()).error || r.statusText; } catch { return `${r.status} ${r.statusText}`; }
}

function requestRender(preview) {
  // A full-resolution request is never downgraded by a later preview of the same state.
  view.queued = { preview: preview && !(view.queued && !view.queued.preview) };
  pump();
}

async function pump() {
  if (view.inFlight || !view.queued) return;
  const { preview } = view.queued;
  view.queued = null;
  view.inFlight = true;
  const sent = structuredClone(view.state);
  const t0 = performance.now();
  try {
    const r = await post("/api/render", { state: sent, preview });
    if (r.ok) {
      view.accepted = sent;
      showError(null);
      await show(r, performance.now() - t0);
    } else if (r.status === 409) {
      view.accepted = sent;       // valid, but a newer request (elsewhere) won
    } else {
      refused(await errorOf(r));
    }
  } catch (e) {
    showError(`the viewer's server does not answer (${e.message}); is it still running?`);
  } finally {
    view.inFlight = false;
    pump();
  }
}

async function show(r, roundTripMs) {
  const seq = Number(r.headers.get("X-Request"));
  const blob = await r.blob();
  if (seq <= view.shown) return;           // an older frame overtaken by a newer one
  view.shown = seq;
  if (view.objectUrl) URL.revokeObjectURL(view.objectUrl);
  view.objectUrl = URL.createObjectURL(blob);
  const img = $("view");
  img.src = view.objectUrl;
  // Always shown at full size: previews are scaled up by the browser.
  img.style.width = `${view.state.render.width}px`;
  img.style.aspectRatio = `${view.state.render.width} / ${view.state.render.height}`;
  img.dataset.request = seq;
  img.dataset.size = r.headers.get("X-Image-Size");
  img.dataset.preview = r.headers.get("X-Preview");
  const size = r.headers.get("X-Image-Size").replace("x", "×");
  const preview = r.headers.get("X-Preview") === "1" ? " (preview)" : "";
  const compiled = Number(r.headers.get("X-Kernels-Compiled"));
  $("status").textContent =
    `${size}${preview} · render ${Number(r.headers.get("X-Render-Ms")).toFixed(0)} ms` +
    ` · round trip ${roundTripMs.toFixed(0)} ms` + (compiled ? ` · ${compiled} kernel(s) compiled` : "");
}

function refused(message) {
  // Nothing of a refused change is kept: back to what the server accepted last.
  view.state = structuredClone(view.accepted);
  syncInputs();
  showError(message);
}

function showError(message) {
  $("error").hidden = !message;
  $("error").textContent = message || "";
}

// ------------------------------------------------------------------ inputs

const stepScale = {
  // The step slider is logarithmic over the server's allowed range.
  toSlider(step) {
    const [lo, hi] = view.info.limits.step_size;
    return Math.round((1000 * Math.log(step / lo)) / Math.log(hi / lo));
  },
  fromSlider(pos) {
    const [lo, hi] = view.info.limits.step_size;
    return lo * Math.pow(hi / lo, pos / 1000);
  },
};

function syncInputs() {
  const r = view.state.render;
  $("width").value = r.width;
  $("height").value = r.height;
  $("spp").value = r.spp;
  $("step").value = Number(r.step_size.toPrecision(4));
  $("step-slider").value = stepScale.toSlider(r.step_size);
  $("jitter").checked = r.jitter;
  if (typeof Transfer !== "undefined" && view.state.transfer) Transfer.sync(view.state.transfer);
}

function bindNumber(id, key, parse) {
  $(id).addEventListener("change", () => {
    const v = parse($(id).value);
    view.state.render[key] = Number.isFinite(v) ? v : $(id).value;   // the server explains a bad value
    requestRender(false);
  });
}

function bindInputs() {
  bindNumber("width", "width", (s) => Number(s));
  bindNumber("height", "height", (s) => Number(s));
  bindNumber("spp", "spp", (s) => Number(s));
  bindNumber("step", "step_size", (s) => Number(s));
  $("step-slider").addEventListener("input", () => {
    view.state.render.step_size = stepScale.fromSlider(Number($("step-slider").value));
    $("step").value = Number(view.state.render.step_size.toPrecision(4));
    requestRender(true);
  });
  $("step-slider").addEventListener("change", () => requestRender(false));
  $("jitter").addEventListener("change", () => {
    view.state.render.jitter = $("jitter").checked;
    requestRender(false);
  });
  $("reset-camera").addEventListener("click", () => {
    view.state.camera = structuredClone(view.info.default.camera);
    requestRender(false);
  });
  for (const button of document.querySelectorAll("[data-save]")) {
    button.addEventListener("click", () => save(button.dataset.save));
  }
}

async function save(ext) {
  const name = $("save-name").value.trim().replace(/\.(png|exr|xml)$/i, "");
  $("save-result").textContent = "saving…";
  const body = { state: view.state, path: name + ext };
  let r = await post("/api/save", body);
  if (r.status === 409) {
    // The file exists: replaced only if the user says so.
    const answer = await r.json();
    if (!answer.exists || !confirm(`${body.path} exists beside the scene. Replace it?`)) {
      $("save-result").textContent = `not saved: ${body.path} exists`;
      return;
    }
    r = await post("/api/save", { ...body, overwrite: true });
  }
  if (r.ok) {
    $("save-result").textContent = `saved ${(await r.json()).relative} (beside the scene)`;
    showError(null);
  } else {
    $("save-result").textContent = "";
    showError(await errorOf(r));
  }
}

// ------------------------------------------------------------------ mouse

function bindMouse() {
  const frame = $("frame");
  let drag = null;
  let wheelTimer = null;
  frame.addEventListener("contextmenu", (e) => e.preventDefault());
  frame.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button !== 0 };
    frame.setPointerCapture(e.pointerId);
    frame.classList.add("dragging");
  });
  frame.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX;
    drag.y = e.clientY;
    const width = $("view").clientWidth || view.state.render.width;
    const cam = view.state.camera;
    // Dragging across the whole image turns the view by half a turn.
    view.state.camera = drag.pan ? Camera.pan(cam, dx, dy, width) : Camera.orbit(cam, dx, dy, Math.PI / width);
    requestRender(true);
  });
  const end = (e) => {
    if (!drag) return;
    drag = null;
    frame.classList.remove("dragging");
    if (frame.hasPointerCapture(e.pointerId)) frame.releasePointerCapture(e.pointerId);
    requestRender(false);                  // full resolution once the user stops
  };
  frame.addEventListener("pointerup", end);
  frame.addEventListener("pointercancel", end);
  frame.addEventListener("wheel", (e) => {
    e.preventDefault();
    const extent = view.info.extent;
    view.state.camera = Camera.zoom(view.state.camera, Math.exp(e.deltaY * 0.0015), 1e-3 * extent, 100 * extent);
    requestRender(true);
    clearTimeout(wheelTimer);
    wheelTimer = setTimeout(() => requestRender(false), 250);
  }, { passive: false });
}

// ------------------------------------------------------------------ start

async function start() {
  const r = await api("/api/state");
  if (!r.ok) {
    $("status").textContent = "";
    showError(await errorOf(r));      // e.g. opened without the token
    return;
  }
  view.info = await r.json();
  view.state = structuredClone(view.info.state);
  view.accepted = structuredClone(view.state);
  $("scene").textContent = view.info.scene;
  $("save-name").value = view.info.scene.replace(/\.xml$/i, "") + "-view";
  const L = view.info.limits;
  for (const id of ["width", "height"]) $(id).max = L.max_side;
  $("spp").max = L.max_spp;
  $("step").min = L.step_size[0];
  $("step").max = L.step_size[1];
  for (const el of document.querySelectorAll(".marching")) el.hidden = !view.info.marches;
  if (typeof Transfer !== "undefined" && view.info.transfer) {
    $("transfer").hidden = false;
    Transfer.build($("transfer-controls"), view.info.transfer, view.state.transfer, (preview) => requestRender(preview));
  }
  syncInputs();
  bindInputs();
  bindMouse();
  requestRender(false);
}

// The transfer-function editor (transfer.js) edits view.state.transfer in place.
window.viewerState = () => view.state;
window.viewerBusy = () => view.inFlight || view.queued !== null;   // for tests and scripts
start();
