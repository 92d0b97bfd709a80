// mitvol view: the viewer's front end, one implementation for the browser page
// (page.js: HTTP to `mitvol view`) and the notebook widget (widget.js: Jupyter's
// comm channel). It builds its controls inside `root`, holds the state the user
// edits, sends it with every render request through `transport`, and shows the
// newest image that comes back.
//
// Requests: at most one in flight. Changes made meanwhile coalesce into one
// follow-up request with the latest state, so a slow frame never builds a
// queue. The server drops stale requests too (another tab, a script), and the
// viewer only ever shows an image newer than the one it shows.
//
// The image fills its area: it is rendered at the area's size in device pixels
// (within the server's limits) and follows it. While the user drags or edits,
// requests are interactive (the server renders fewer pixels to hold its frame-time
// budget); the refined frame is asked for when the gesture ends, or `idle_ms`
// after the last change.
//
// A transport has three methods, each returning a promise:
//   state()      -> the viewer info (GET /api/state), or throws an Error(message)
//   render(body) -> {status: 200, meta, blob} | {status, error}   (409: superseded)
//   save(body)   -> {status, json}
import { Camera } from "./camera.js";
import { createModes } from "./modes.js";
import { createTransfer } from "./transfer.js";

const MARKUP = `
  <section class="mv-stage">
    <div id="frame" class="mv-frame" title="drag: orbit · shift-drag or right-drag: pan · wheel: zoom · keys: r reset camera, s save PNG">
      <img id="view" alt="the rendered volume" draggable="false">
      <div id="save-frame" class="mv-save-frame" hidden title="the saved image"></div>
      <span id="mark" class="mv-mark"></span>
      <p id="error" class="mv-error" role="alert" hidden></p>
    </div>
    <p id="status" class="mv-status">loading…</p>
  </section>
  <aside id="panel" class="mv-panel">
    <h1 id="scene">mitvol view</h1>
    <fieldset>
      <legend>Camera</legend>
      <p class="hint">drag to orbit, shift-drag to pan, wheel to zoom; keys: r resets the camera, s saves a PNG</p>
      <button id="reset-camera" type="button" title="r">Reset camera</button>
    </fieldset>
    <fieldset id="transfer" hidden>
      <legend>Transfer function</legend>
      <label id="preset-row" hidden title="a named transfer function in the data's units, with its scale and shading (the presets that fit this data)">Preset
        <select id="preset"></select></label>
      <div id="transfer-controls"></div>
    </fieldset>
    <fieldset id="modes" hidden>
      <legend>Mode</legend>
      <div id="mode-controls"></div>
    </fieldset>
    <fieldset id="cuts" hidden>
      <legend>Crop and clip</legend>
      <div id="cut-controls"></div>
    </fieldset>
    <fieldset>
      <legend>Rendering</legend>
      <label>Samples / pixel <input id="spp" type="number" min="1" step="1"></label>
      <label class="marching">Step size
        <input id="step-slider" type="range" min="0" max="1000" step="1">
        <input id="step" type="number" step="any">
      </label>
      <label class="marching check"><input id="jitter" type="checkbox"> Jitter</label>
      <label id="tolerance-switch" class="check" hidden title="the renderer chooses the step and the opacity threshold for a largest pixel error (jitter off); the scene is loaded anew, the first frame runs probe rays"><input id="tolerance-on" type="checkbox"> Step from a tolerance</label>
      <label class="tolerating" title="the largest pixel error asked for (linear RGB, at pixel centres): the renderer chooses the step and the opacity threshold that meet it">Tolerance
        <input id="tolerance" type="number" step="any" min="0" max="1">
      </label>
    </fieldset>
    <fieldset>
      <legend>Save</legend>
      <p class="hint">The saved image is the dashed frame of the view (all of it when the sizes' aspects agree).</p>
      <label>Width <input id="width" type="number" min="8" step="1"></label>
      <label>Height <input id="height" type="number" min="8" step="1"></label>
      <div class="buttons">
        <button id="size-view" type="button" title="save at the size the view is shown">View size</button>
        <button id="size-scene" type="button" title="the scene file's film size">Scene size</button>
      </div>
      <label>File name <input id="save-name" type="text" spellcheck="false"></label>
      <div class="buttons">
        <button type="button" data-save=".png" title="s">PNG</button>
        <button type="button" data-save=".exr">EXR</button>
        <button type="button" data-save=".xml">Scene XML</button>
      </div>
      <p id="save-result" class="hint"></p>
    </fieldset>
  </aside>`;

// The device-pixel size to render for an area of `css` CSS pixels shown at `dpr`
// (or measured in device pixels already), within the server's limits (the browser
// scales a smaller image up).
export function viewSize(device, limits) {
  let [w, h] = device.map((x) => Math.max(8, Math.round(x)));
  const s = Math.min(1, limits.max_side / w, limits.max_side / h, Math.sqrt(limits.max_pixels / (w * h)));
  if (s < 1) [w, h] = [Math.max(8, Math.floor(w * s)), Math.max(8, Math.floor(h * s))];
  return [w, h];
}

// The part of a view of size `view` that the saved frame `frame` takes, as
// fractions of the view's width and height (the server's fitted_fov, mirrored).
export function savedFraction(frame, view) {
  const [fw, fh] = frame, [w, h] = view;
  if (w * fh <= h * fw) return [1, (fh / fw) / (h / w)];
  return [(fw / fh) / (w / h), 1];
}

export function mount(root, transport) {
  root.classList.add("mitvol");
  root.innerHTML = MARKUP;
  const $ = (id) => root.querySelector(`#${id}`);

  const view = {
    state: null,        // what the user set (sent with every request)
    accepted: null,     // the last state the server accepted (restored after a refusal)
    info: null,         // the viewer info: defaults, limits, scene
    size: null,         // [w, h]: the view's size in device pixels
    inFlight: false,
    queued: null,       // {preview} of the follow-up request, if any
    refineTimer: null,  // pending refinement after the last interactive change
    resizeTimer: null,  // pending render at a new view size
    editor: null,       // which editor is built: "scene" (the scene's own function) or "preset"
    shown: 0,           // request number of the image on screen
    objectUrl: null,
  };
  const transfer = createTransfer(root);
  const modes = createModes(root);

  // ---------------------------------------------------------------- requests

  function requestRender(preview) {
    // The latest wins: an interactive change after a refinement was queued makes
    // the next frame interactive again, and a new refinement is scheduled.
    view.queued = { preview };
    clearTimeout(view.refineTimer);
    view.refineTimer = null;
    if (preview) {
      view.refineTimer = setTimeout(() => { view.refineTimer = null; requestRender(false); },
                                    view.info.refine.idle_ms);
    }
    pump();
  }

  async function pump() {
    if (view.inFlight || !view.queued || !view.size) return;
    const { preview } = view.queued;
    view.queued = null;
    view.inFlight = true;
    const sent = structuredClone(view.state);
    const t0 = performance.now();
    try {
      const r = await transport.render({ state: sent, preview, view: { width: view.size[0], height: view.size[1] } });
      if (r.status === 200) {
        view.accepted = sent;
        showError(null);
        show(r, performance.now() - t0);
      } else if (r.status === 409) {
        view.accepted = sent;       // valid, but a newer request (elsewhere) won
      } else {
        refused(r.error);
      }
    } catch (e) {
      showError(`the viewer's server does not answer (${e.message}); is it still running?`);
    } finally {
      view.inFlight = false;
      pump();
    }
  }

  function show(r, roundTripMs) {
    const m = r.meta;
    if (m.request <= view.shown) return;        // an older frame overtaken by a newer one
    view.shown = m.request;
    if (view.objectUrl) URL.revokeObjectURL(view.objectUrl);
    view.objectUrl = URL.createObjectURL(r.blob);
    const img = $("view");
    img.src = view.objectUrl;
    img.dataset.request = m.request;
    img.dataset.size = m.size;
    img.dataset.preview = m.preview ? "1" : "0";
    img.dataset.level = m.level;
    const mark = $("mark");
    mark.textContent = m.preview ? "preview" : "refined";
    mark.dataset.state = mark.textContent;
    mark.title = m.preview
      ? `level ${m.level}: ${m.size.replace("x", "×")}, ${m.spp} spp, step ${Number(m.step).toPrecision(3)} (refined when you stop)`
      : `${m.size.replace("x", "×")}, ${m.spp} spp, ` +
        (tolerating() ? `the tolerance's step ${Number(m.step).toPrecision(3)}` : "the state's step");
    drawSaveFrame();
    $("status").textContent =
      `${m.size.replace("x", "×")}${m.preview ? " (preview)" : ""} · render ${m.renderMs.toFixed(0)} ms` +
      ` · round trip ${roundTripMs.toFixed(0)} ms` + (m.compiled ? ` · ${m.compiled} kernel(s) compiled` : "");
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

  // The saved image's place in the view: dashed, when it is not the whole view.
  function drawSaveFrame() {
    const box = $("save-frame");
    if (!view.size) return;
    const [fx, fy] = savedFraction([view.state.render.width, view.state.render.height], view.size);
    box.hidden = fx > 0.995 && fy > 0.995;
    box.style.width = `${100 * fx}%`;
    box.style.height = `${100 * fy}%`;
    box.style.left = `${50 * (1 - fx)}%`;
    box.style.top = `${50 * (1 - fy)}%`;
  }

  // ---------------------------------------------------------------- inputs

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
    // The tolerance (on: a number; off: null) or the hand step and jitter, not both
    const on = tolerating();
    if (on) $("tolerance").value = r.tolerance;
    $("tolerance-on").checked = on;
    const steps = view.info.marches || view.info.switches_tolerance;      // a step the viewer may set
    for (const el of root.querySelectorAll(".marching")) el.hidden = on || !steps;
    for (const el of root.querySelectorAll(".tolerating")) el.hidden = !on;
    if (view.state.transfer && view.info.transfer) {
      if (editorKind() !== view.editor) buildEditor();     // a preset replaced the function, or went back
      transfer.sync(view.state.transfer);
      if (view.info.transfer.presets.length) $("preset").value = view.state.transfer.preset ?? "";
    }
    if (view.state.mode && view.info.modes) modes.sync();
    drawSaveFrame();
  }

  // Whether raymarch's tolerance chooses the step (render.tolerance a number; null: off).
  const tolerating = () => view.state.render.tolerance != null;

  // ---------------------------------------------------------------- the transfer function

  // The kind of function the state holds: the scene's own, or a preset's (piecewise).
  const editorKind = () => (view.state.transfer.preset != null ? "preset" : "scene");

  function buildEditor() {
    const t = view.info.transfer;
    view.editor = editorKind();
    $("transfer-controls").innerHTML = "";
    transfer.build($("transfer-controls"), { ...t, ...t.editors[view.editor] }, () => view.state,
                   (preview) => requestRender(preview));
  }

  function buildPresets() {
    const t = view.info.transfer;
    if (!t.presets.length) return;
    const select = $("preset");
    if (view.info.default.transfer.preset == null) {
      select.append(Object.assign(document.createElement("option"), { value: "", textContent: "the scene's own" }));
    }
    for (const p of t.presets) {
      select.append(Object.assign(document.createElement("option"), { value: p.name, textContent: p.name,
                                                                       title: p.description }));
    }
    $("preset-row").hidden = false;
    select.addEventListener("change", () => {
      // As the preset property of a scene file: its function, scale and shading (the
      // order of classification kept), and the mode it is meant for.
      const preset = t.presets.find((p) => p.name === select.value);
      const next = structuredClone(preset ? preset.state : view.info.default.transfer);
      if ("classification" in view.state.transfer) next.classification = view.state.transfer.classification;
      view.state.transfer = next;
      if (preset && view.state.mode && view.info.modes.modes.includes(preset.mode)) view.state.mode.name = preset.mode;
      syncInputs();
      requestRender(false);          // loaded anew on the server: straight to the refined frame
    });
  }

  function bindNumber(id, key) {
    $(id).addEventListener("change", () => {
      const v = Number($(id).value);
      view.state.render[key] = Number.isFinite(v) ? v : $(id).value;   // the server explains a bad value
      drawSaveFrame();
      requestRender(false);
    });
  }

  function setSaveSize(w, h) {
    view.state.render.width = w;
    view.state.render.height = h;
    syncInputs();
    requestRender(false);
  }

  function resetCamera() {
    view.state.camera = structuredClone(view.info.default.camera);
    requestRender(false);
  }

  function bindInputs() {
    bindNumber("width", "width");
    bindNumber("height", "height");
    bindNumber("spp", "spp");
    bindNumber("step", "step_size");
    bindNumber("tolerance", "tolerance");
    $("tolerance-on").addEventListener("change", () => {
      // Loaded anew on the server: on with the tolerance last shown (0.01 at first),
      // off back to the state's step and jitter
      const last = Number($("tolerance").value);
      view.state.render.tolerance = $("tolerance-on").checked ? (last > 0 && last < 1 ? last : 0.01) : null;
      syncInputs();
      requestRender(false);
    });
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
    $("reset-camera").addEventListener("click", resetCamera);
    $("size-view").addEventListener("click", () => view.size && setSaveSize(...view.size));
    $("size-scene").addEventListener("click", () =>
      setSaveSize(view.info.default.render.width, view.info.default.render.height));
    for (const button of root.querySelectorAll("[data-save]")) {
      button.addEventListener("click", () => save(button.dataset.save));
    }
  }

  async function save(ext) {
    const name = $("save-name").value.trim().replace(/\.(png|exr|xml)$/i, "");
    $("save-result").textContent = "saving…";
    const body = { state: view.state, path: name + ext };
    let r = await transport.save(body);
    if (r.status === 409) {
      // The file exists: replaced only if the user says so.
      if (!r.json.exists || !confirm(`${body.path} exists beside the scene. Replace it?`)) {
        $("save-result").textContent = `not saved: ${body.path} exists`;
        return;
      }
      r = await transport.save({ ...body, overwrite: true });
    }
    if (r.status === 200) {
      const size = r.json.width ? ` at ${r.json.width}×${r.json.height}` : "";
      $("save-result").textContent = `saved ${r.json.relative} (beside the scene)${size}`;
      showError(null);
    } else {
      $("save-result").textContent = "";
      showError(r.json.error || `saving failed (${r.status})`);
    }
  }

  // ---------------------------------------------------------------- the view's size

  function observeSize() {
    const frame = $("frame");
    const measure = () => {
      // CSS pixels × the device-pixel ratio. (ResizeObserver's device-pixel box
      // would be exact, but headless Chromium reports it without an emulated ratio.)
      const r = frame.getBoundingClientRect();
      if (!r.width || !r.height) return;            // not laid out (a hidden notebook cell)
      const size = viewSize([r.width * devicePixelRatio, r.height * devicePixelRatio], view.info.limits);
      if (view.size && size[0] === view.size[0] && size[1] === view.size[1]) return;
      const first = !view.size;
      view.size = size;
      frame.dataset.viewSize = `${size[0]}x${size[1]}`;
      drawSaveFrame();
      // Each new size compiles its kernels (once): while the window is being
      // resized the last image is stretched, and the new size renders when it rests.
      clearTimeout(view.resizeTimer);
      view.resizeTimer = null;
      if (first) requestRender(false);
      else view.resizeTimer = setTimeout(() => { view.resizeTimer = null; requestRender(false); },
                                         view.info.refine.idle_ms);
    };
    const observer = new ResizeObserver(measure);
    observer.observe(frame);
    // The ratio changes without a resize when the window moves to another screen.
    let media = null;
    const watchRatio = () => {
      media = matchMedia(`(resolution: ${devicePixelRatio}dppx)`);
      media.addEventListener("change", () => { measure(); watchRatio(); }, { once: true });
    };
    watchRatio();
    return observer;
  }

  // ---------------------------------------------------------------- mouse and keys

  function bindMouse() {
    const frame = $("frame");
    let drag = null;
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
      const width = frame.clientWidth || 256;
      const cam = view.state.camera;
      // Dragging across the whole view turns it by half a turn; a pan moves the
      // point under the cursor with it (the view's horizontal field of view).
      view.state.camera = drag.pan ? Camera.pan({ ...cam, fov: viewFov() }, dx, dy, width)
                                   : Camera.orbit(cam, dx, dy, Math.PI / width);
      view.state.camera.fov = cam.fov;
      requestRender(true);
    });
    const end = (e) => {
      if (!drag) return;
      drag = null;
      frame.classList.remove("dragging");
      if (frame.hasPointerCapture(e.pointerId)) frame.releasePointerCapture(e.pointerId);
      requestRender(false);                  // refined once the user lets go
    };
    frame.addEventListener("pointerup", end);
    frame.addEventListener("pointercancel", end);
    frame.addEventListener("wheel", (e) => {
      e.preventDefault();
      const extent = view.info.extent;
      view.state.camera = Camera.zoom(view.state.camera, Math.exp(e.deltaY * 0.0015), 1e-3 * extent, 100 * extent);
      requestRender(true);                   // refined idle_ms after the wheel stops
    }, { passive: false });
  }

  // The view's horizontal field of view (degrees), as the server fits it.
  function viewFov() {
    const fov = view.state.camera.fov;
    if (!view.size) return fov;
    const [fx] = savedFraction([view.state.render.width, view.state.render.height], view.size);
    return (360 / Math.PI) * Math.atan(Math.tan((fov * Math.PI) / 360) / fx);
  }

  function bindKeys() {
    // Shortcuts act when the viewer has the focus (a click in it gives it) and no
    // text field does: r resets the camera, s saves the image (PNG, at the saved
    // size, under the file name shown); the editor's keys act on its selected point.
    root.tabIndex = 0;
    // JupyterLab and Notebook 7 (Lumino) leave keys inside such an element to it.
    root.dataset.lmSuppressShortcuts = "true";
    root.addEventListener("keydown", (e) => {
      const t = e.target;
      if (e.ctrlKey || e.metaKey || e.altKey || (t.tagName === "INPUT" && !["range", "checkbox", "color"].includes(t.type))
          || t.tagName === "SELECT" || t.tagName === "TEXTAREA") return;
      let handled = view.info.transfer ? transfer.key(e) : false;
      if (!handled && e.key === "r") { resetCamera(); handled = true; }
      else if (!handled && e.key === "s") { save(".png"); handled = true; }
      if (handled) {
        e.preventDefault();
        e.stopPropagation();      // not also a notebook's command-mode shortcut
      }
    });
    // A click on the image gives the viewer the focus, for its keys.
    $("frame").addEventListener("pointerdown", () => root.focus({ preventScroll: true }));
  }

  // ---------------------------------------------------------------- start

  let observer = null;

  async function start() {
    try {
      view.info = await transport.state();
    } catch (e) {
      $("status").textContent = "";
      showError(e.message);      // e.g. opened without the token
      return;
    }
    view.state = structuredClone(view.info.state);
    view.accepted = structuredClone(view.state);
    $("scene").textContent = view.info.scene;
    $("save-name").value = view.info.scene.replace(/\.xml$/i, "") + "-view";
    const L = view.info.limits;
    for (const id of ["width", "height"]) $(id).max = L.max_side;
    $("spp").max = L.max_spp;
    $("step").min = L.step_size[0];
    $("step").max = L.step_size[1];
    $("tolerance-switch").hidden = !view.info.switches_tolerance;
    root.querySelector("[data-save='.xml']").hidden = view.info.saves_xml === false;   // a scene object has no file
    if (view.info.transfer) {
      $("transfer").hidden = false;
      buildPresets();
      buildEditor();
    }
    if (view.info.modes) {
      $("modes").hidden = false;
      $("cuts").hidden = false;
      modes.build($("mode-controls"), $("cut-controls"), view.info.modes, () => view.state,
                  (preview) => requestRender(preview));
      $("cuts").hidden = $("cut-controls").hidden;
    }
    syncInputs();
    bindInputs();
    bindMouse();
    bindKeys();
    observer = observeSize();        // renders the first frame once the area is measured
  }

  const started = start();
  return {
    started,
    state: () => view.state,
    busy: () => view.inFlight || view.queued !== null || view.refineTimer !== null || view.resizeTimer !== null
                || !view.size,
    // The state changed from outside (the notebook's code): show it and render it.
    setState(state) {
      view.state = structuredClone(state);
      view.accepted = structuredClone(state);
      syncInputs();
      requestRender(false);
    },
    destroy() {
      if (observer) observer.disconnect();
      clearTimeout(view.refineTimer);
      clearTimeout(view.resizeTimer);
      if (view.objectUrl) URL.revokeObjectURL(view.objectUrl);
      root.innerHTML = "";
    },
  };
}
