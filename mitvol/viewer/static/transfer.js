// mitvol view: the transfer-function editor. It edits the viewer state's transfer
// section in place and calls onChange(preview) — preview while a slider or a point
// is dragged, full resolution when it is let go. One editor per viewer: its
// elements are looked up inside the viewer's root (a notebook may show several).
//
// Two kinds of control points, each drawn where it acts:
//   * opacity points on the plot (opacity over intensity, the data's histogram and
//     percentiles behind it), filled with the colour at their intensity;
//   * colour points as markers under the colour bar: a threecolour function's low,
//     mid and high (the mid one moves: its mid position), a piecewise function's
//     own points (any number). A colour map's colours are its name's: no markers.
// Click a point to select it (a colour point's colour is then edited in the
// "point" picker), drag to move it, double-click to add or remove one; with a
// point selected, Delete or Backspace removes it and + or Insert adds one beside it.
//
// Colours are linear RGB in the state (as the plugin holds them); colour inputs
// and the colour bar show them sRGB-encoded, so a picked colour is the colour seen
// (hex and fromHex: the colour inputs' conversions, modes.js's iso colour too).
const toSrgb = (c) => (c <= 0.0031308 ? 12.92 * c : 1.055 * Math.pow(c, 1 / 2.4) - 0.055);
const toLinear = (c) => (c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4));
const clamp01 = (x) => Math.min(1, Math.max(0, x));
export const hex = (rgb) => "#" + rgb.map((c) => Math.round(clamp01(toSrgb(c)) * 255).toString(16).padStart(2, "0")).join("");
export const fromHex = (s) => [1, 3, 5].map((i) => toLinear(parseInt(s.slice(i, i + 2), 16) / 255));

// An element `tag` with `attrs` and `children` (the editors build their controls with it).
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  e.append(...children);
  return e;
}

export function createTransfer(root) {
  const $ = (id) => root.querySelector(`#${id}`);
  const css = (rgb) => `rgb(${rgb.map((x) => Math.round(clamp01(toSrgb(x)) * 255)).join(",")})`;
  const lerp = (a, b, w) => a.map((x, i) => x + (b[i] - x) * w);

  let info = null;
  let onChange = null;
  let getState = null;
  let yMax = 1;                         // top of the opacity plot
  let logScale = true;                  // the histogram's counts: log (default) or linear
  let selected = null;                  // {kind: "opacity" | "colour", index}
  const t = () => getState().transfer;
  const MAX_POINTS = () => info.max_points;

  function threeColour(tf, u) {
    const m = tf.mid_position;
    if (u >= m) return lerp(tf.mid, tf.high, m < 1 ? (u - m) / (1 - m) : 0);
    return lerp(tf.low, tf.mid, m > 0 ? u / m : 1);
  }

  function piecewise(points, u) {
    // Linear between points, clamped outside; of two points at one u the right one holds.
    if (u <= points[0][0]) return points[0].slice(1);
    for (let k = 1; k < points.length; k++) {
      const [a, b] = [points[k - 1], points[k]];
      if (u < b[0]) return lerp(a.slice(1), b.slice(1), b[0] > a[0] ? (u - a[0]) / (b[0] - a[0]) : 1);
    }
    return points[points.length - 1].slice(1);
  }

  function colourAt(u) {
    if (info.kind === "threecolour") return threeColour(t(), u);
    if (info.kind === "piecewise") return piecewise(t().colour, u);
    const bar = info.colour_bar;
    return bar[Math.round(u * (bar.length - 1))];
  }

  // The colour points as [u, rgb] (threecolour: low, mid, high), or [] where not editable.
  function colourPoints() {
    const tf = t();
    if (info.kind === "threecolour") return [[0, tf.low], [tf.mid_position, tf.mid], [1, tf.high]];
    if (info.kind === "piecewise") return tf.colour.map((p) => [p[0], p.slice(1)]);
    return [];
  }

  // ---------------------------------------------------------------- the page

  function slider(id, label, min, max, step) {
    const range = el("input", { id, type: "range", min, max, step });
    const shown = el("span", { id: `${id}-value`, class: "hint" });
    return el("label", {}, label, range, shown);
  }

  function build(container, tfInfo, stateOf, changed) {
    info = tfInfo;
    getState = stateOf;
    onChange = changed;
    if (info.kind === "threecolour") {
      const colours = el("div", { class: "buttons" });
      for (const name of ["low", "mid", "high"]) {
        colours.append(el("label", {}, name, el("input", { id: `tf-${name}`, type: "color" })));
      }
      container.append(colours, slider("tf-mid-position", "Mid position", 0, 1, 0.001));
    }
    if (info.classifications.length > 1) {
      const select = el("select", { id: "tf-classification" },
        ...info.classifications.map((c) => el("option", { value: c }, `${c}-classification`)));
      container.append(el("label", { title: "post: interpolate the intensity, then classify; " +
                                            "pre: classify the voxels, then interpolate" }, "Order", select));
    }
    if (info.shading) container.append(el("label", { class: "check" }, el("input", { id: "tf-shading", type: "checkbox" }), "Shading (Blinn–Phong)"));
    const hint = "click: select · drag: move · double-click: add or remove · Delete: remove · +: add";
    container.append(
      el("canvas", { id: "tf-plot", width: 600, height: 260, title: `opacity points: ${hint}` }),
      el("canvas", { id: "tf-bar", width: 600, height: BAR_H + MARK_H,
                     title: info.colour_points ? `colour points: ${hint}` : "the colour map's colours" }),
      el("div", { class: "buttons" },
        el("label", { class: "check", title: "the histogram's counts on a log scale" },
           el("input", { id: "tf-log", type: "checkbox" }), "log counts"),
        el("label", { id: "tf-point", hidden: "" },
           el("span", { id: "tf-point-label", class: "hint" }), el("input", { id: "tf-point-colour", type: "color" }))),
      el("p", { class: "hint", id: "tf-axis" }),
      slider("tf-scale", "Extinction scale", 0, 1000, 1),
      el("input", { id: "tf-scale-number", type: "number", step: "any", min: 0 }),
    );
    const pct = info.percentiles ? "; dashed: the data's percentiles " + Object.keys(info.percentiles).join(", ") : "";
    $("tf-axis").textContent = `intensity ${info.range[0]} … ${info.range[1]}; ` +
      `opacity as ${info.unit === "alpha" ? "per-sample alpha" : "extinction per unit length"}, × scale${pct}`;
    $("tf-log").checked = logScale;
    $("tf-log").addEventListener("change", () => { logScale = $("tf-log").checked; draw(); });
    bindColours();
    bindStructure();
    bindScale();
    bindPlot($("tf-plot"));
    bindBar($("tf-bar"));
    bindPointColour();
    sync(t());
  }

  function sync(tf) {
    if (!info) return;
    if (info.kind === "threecolour") {
      for (const name of ["low", "mid", "high"]) $(`tf-${name}`).value = hex(tf[name]);
      $("tf-mid-position").value = tf.mid_position;
      $("tf-mid-position-value").textContent = tf.mid_position.toFixed(3);
    }
    if ($("tf-classification")) $("tf-classification").value = tf.classification;
    if ($("tf-shading")) $("tf-shading").checked = tf.shading;
    scaleRange = [tf.scale > 0 ? tf.scale / 100 : 0.01, tf.scale > 0 ? tf.scale * 100 : 100];
    $("tf-scale").value = scaleToSlider(tf.scale);
    $("tf-scale-number").value = Number(tf.scale.toPrecision(4));
    yMax = niceMax(tf.opacity);
    // A point may be gone (a refused change, a state from the notebook's code).
    if (selected && selected.index >= (selected.kind === "opacity" ? tf.opacity.length : colourPoints().length)) select(null);
    else select(selected);
  }

  // ---------------------------------------------------------------- colours and scale

  function bindColours() {
    if (info.kind !== "threecolour") return;
    for (const name of ["low", "mid", "high"]) {
      const input = $(`tf-${name}`);
      input.addEventListener("input", () => { t()[name] = fromHex(input.value); draw(); select(selected); onChange(true); });
      input.addEventListener("change", () => { t()[name] = fromHex(input.value); draw(); select(selected); onChange(false); });
    }
    const mid = $("tf-mid-position");
    const set = (preview) => {
      t().mid_position = Number(mid.value);
      $("tf-mid-position-value").textContent = t().mid_position.toFixed(3);
      draw();
      onChange(preview);
    };
    mid.addEventListener("input", () => set(true));
    mid.addEventListener("change", () => set(false));
  }

  // Classification order and shading are fixed when a scene loads: the server loads
  // it anew (and compiles, once per combination), so they render at full size.
  function bindStructure() {
    const order = $("tf-classification"), shading = $("tf-shading");
    if (order) order.addEventListener("change", () => { t().classification = order.value; onChange(false); });
    if (shading) shading.addEventListener("change", () => { t().shading = shading.checked; onChange(false); });
  }

  // The scale slider spans four decades about the value the editor started from.
  let scaleRange = [0.01, 100];
  const scaleToSlider = (s) => Math.round((1000 * Math.log(Math.max(s, scaleRange[0]) / scaleRange[0])) /
                                          Math.log(scaleRange[1] / scaleRange[0]));
  const scaleFromSlider = (p) => scaleRange[0] * Math.pow(scaleRange[1] / scaleRange[0], p / 1000);

  function bindScale() {
    const range = $("tf-scale"), number = $("tf-scale-number");
    range.addEventListener("input", () => {
      t().scale = Number(scaleFromSlider(Number(range.value)).toPrecision(4));
      number.value = t().scale;
      onChange(true);
    });
    range.addEventListener("change", () => onChange(false));
    number.addEventListener("change", () => {
      t().scale = Number(number.value);
      onChange(false);
    });
  }

  // ---------------------------------------------------------------- selection and points

  function select(s) {
    selected = s;
    const colour = s && s.kind === "colour";
    $("tf-point").hidden = !colour;
    if (colour) {
      const [u, rgb] = colourPoints()[s.index];
      $("tf-point-label").textContent = `point ${s.index + 1} at u = ${u.toFixed(3)}`;
      $("tf-point-colour").value = hex(rgb);
    }
    root.dataset.selected = s ? `${s.kind}:${s.index}` : "";
    draw();
  }

  function bindPointColour() {
    const input = $("tf-point-colour");
    const set = (preview) => {
      if (!selected || selected.kind !== "colour") return;
      const rgb = fromHex(input.value);
      if (info.kind === "threecolour") {
        const name = ["low", "mid", "high"][selected.index];
        t()[name] = rgb;
        $(`tf-${name}`).value = input.value;
      } else {
        const p = t().colour[selected.index];
        t().colour[selected.index] = [p[0], ...rgb];
      }
      draw();
      onChange(preview);
    };
    input.addEventListener("input", () => set(true));
    input.addEventListener("change", () => set(false));
  }

  // Add a point of `kind` at `u` (value or colour interpolated there unless given);
  // returns its index, or -1 if there is no room.
  function addPoint(kind, u, value) {
    const pts = editablePoints(kind);
    if (!pts || pts.length >= MAX_POINTS()) return -1;
    const at = pts.findIndex((p) => p[0] > u);
    const i = at < 0 ? pts.length : at;
    pts.splice(i, 0, kind === "opacity" ? [u, value ?? opacityAt(u)] : [u, ...colourAt(u)]);
    return i;
  }

  function removePoint(kind, i) {
    const pts = editablePoints(kind);
    if (!pts || pts.length <= 1) return false;
    pts.splice(i, 1);
    return true;
  }

  // The points of `kind` that may be added and removed: the opacity's, a piecewise
  // function's colour points; null for three colours or a colour map's own.
  function editablePoints(kind) {
    return kind === "opacity" ? t().opacity : (info.kind === "piecewise" ? t().colour : null);
  }

  // A double-click on the point `i` of `kind` removes it; on no point (i < 0) adds one
  // at `u` (and `value`), selected. False if nothing changed.
  function toggleAt(kind, i, u, value) {
    if (i >= 0) {
      if (!removePoint(kind, i)) return false;
      select(null);
    } else {
      const k = addPoint(kind, u, value);
      if (k < 0) return false;
      select({ kind, index: k });
    }
    return true;
  }

  function opacityAt(u) {
    const pts = t().opacity;
    if (u <= pts[0][0]) return pts[0][1];
    for (let k = 1; k < pts.length; k++) {
      if (u < pts[k][0]) return pts[k - 1][1] + (pts[k][1] - pts[k - 1][1]) * (u - pts[k - 1][0]) / (pts[k][0] - pts[k - 1][0]);
    }
    return pts[pts.length - 1][1];
  }

  // Keys on the viewer (it calls this first): true if the key was the editor's.
  function key(e) {
    if (!info || !selected) return false;
    const { kind, index } = selected;
    if (e.key === "Delete" || e.key === "Backspace") {
      if (removePoint(kind, index)) {
        select(null);
        yMax = niceMax(t().opacity);
        onChange(false);
      }
      return true;
    }
    if (e.key === "+" || e.key === "=" || e.key === "Insert") {
      // Halfway to the next point, or to the previous one after the last.
      const us = kind === "opacity" ? t().opacity.map((p) => p[0]) : colourPoints().map((p) => p[0]);
      const u = index + 1 < us.length ? (us[index] + us[index + 1]) / 2
              : index > 0 ? (us[index - 1] + us[index]) / 2 : clamp01(us[index] + 0.1);
      const i = addPoint(kind, u);
      if (i >= 0) { select({ kind, index: i }); onChange(false); }
      return true;
    }
    if (e.key === "Escape") { select(null); return true; }
    return false;
  }

  // ---------------------------------------------------------------- the opacity plot

  function niceMax(points) {
    if (info.unit === "alpha") return 1;
    const top = Math.max(...points.map((p) => p[1]));
    return top > 0 ? top * 1.25 : 1;
  }

  const PAD = 12;
  const BAR_H = 24, MARK_H = 16;      // the colour bar, and the colour points' markers under it
  const toX = (c, u) => PAD + u * (c.width - 2 * PAD);
  const toY = (c, v) => c.height - PAD - (v / yMax) * (c.height - 2 * PAD);
  const fromX = (c, x) => clamp01((x - PAD) / (c.width - 2 * PAD));
  const fromY = (c, y) => Math.max(0, Math.min(yMax, ((c.height - PAD - y) / (c.height - 2 * PAD)) * yMax));

  function canvasPoint(c, e) {
    const r = c.getBoundingClientRect();
    return [((e.clientX - r.left) * c.width) / r.width, ((e.clientY - r.top) * c.height) / r.height];
  }

  function nearest(c, x, y) {
    let best = -1, bestD = 18;        // canvas pixels
    t().opacity.forEach(([u, v], i) => {
      const d = Math.hypot(toX(c, u) - x, toY(c, v) - y);
      if (d < bestD) { best = i; bestD = d; }
    });
    return best;
  }

  function bindPlot(c) {
    let dragging = -1;
    c.addEventListener("pointerdown", (e) => {
      const [x, y] = canvasPoint(c, e);
      dragging = nearest(c, x, y);
      if (dragging >= 0) {
        c.setPointerCapture(e.pointerId);
        select({ kind: "opacity", index: dragging });
      }
    });
    c.addEventListener("pointermove", (e) => {
      if (dragging < 0) return;
      const pts = t().opacity;
      const [x, y] = canvasPoint(c, e);
      // A point stays between its neighbours: positions never cross.
      const lo = dragging > 0 ? pts[dragging - 1][0] : 0;
      const hi = dragging < pts.length - 1 ? pts[dragging + 1][0] : 1;
      pts[dragging] = [Math.min(hi, Math.max(lo, fromX(c, x))), fromY(c, y)];
      draw();
      onChange(true);
    });
    const end = () => {
      if (dragging < 0) return;
      dragging = -1;
      yMax = niceMax(t().opacity);
      draw();
      onChange(false);
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("dblclick", (e) => {
      const [x, y] = canvasPoint(c, e);
      if (!toggleAt("opacity", nearest(c, x, y), fromX(c, x), fromY(c, y))) return;
      draw();
      onChange(false);
    });
  }

  // ---------------------------------------------------------------- the colour bar and its points

  function nearestColour(c, x, y) {
    if (y < BAR_H - 4) return -1;
    let best = -1, bestD = 12;
    colourPoints().forEach(([u], i) => {
      const d = Math.abs(toX(c, u) - x);
      if (d < bestD) { best = i; bestD = d; }
    });
    return best;
  }

  function bindBar(c) {
    if (!info.colour_points) return;
    let dragging = -1;
    // Which points move: a piecewise function's all; of the three colours, the mid one.
    const movable = (i) => info.kind === "piecewise" || i === 1;
    c.addEventListener("pointerdown", (e) => {
      const [x, y] = canvasPoint(c, e);
      const i = nearestColour(c, x, y);
      if (i < 0) return;
      select({ kind: "colour", index: i });
      if (movable(i)) { dragging = i; c.setPointerCapture(e.pointerId); }
    });
    c.addEventListener("pointermove", (e) => {
      if (dragging < 0) return;
      const [x] = canvasPoint(c, e);
      const us = colourPoints().map((p) => p[0]);
      const lo = dragging > 0 ? us[dragging - 1] : 0, hi = dragging < us.length - 1 ? us[dragging + 1] : 1;
      const u = Math.min(hi, Math.max(lo, fromX(c, x)));
      if (info.kind === "threecolour") {
        t().mid_position = u;
        $("tf-mid-position").value = u;
        $("tf-mid-position-value").textContent = u.toFixed(3);
      } else {
        t().colour[dragging][0] = u;
      }
      select(selected);
      onChange(true);
    });
    const end = () => {
      if (dragging < 0) return;
      dragging = -1;
      onChange(false);
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("dblclick", (e) => {
      if (info.kind !== "piecewise") return;
      const [x, y] = canvasPoint(c, e);
      if (!toggleAt("colour", nearestColour(c, x, y), fromX(c, x))) return;
      onChange(false);
    });
  }

  // ---------------------------------------------------------------- drawing

  function draw() {
    drawPlot($("tf-plot"));
    drawBar($("tf-bar"));
  }

  function drawPlot(c) {
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    g.fillStyle = "#17181b";
    g.fillRect(0, 0, c.width, c.height);
    // The data's histogram: log counts by default, so that a sparse tissue still
    // shows beside the background's peak; linear on request.
    if (info.histogram) {
      const heights = info.histogram.map((n) => (logScale ? Math.log1p(n) : n));
      const top = Math.max(...heights) || 1;
      const w = (c.width - 2 * PAD) / heights.length;
      g.fillStyle = "#3d4150";
      heights.forEach((h, i) => {
        const bh = (h / top) * (c.height - 2 * PAD);
        g.fillRect(PAD + i * w, c.height - PAD - bh, Math.ceil(w), bh);
      });
    }
    c.dataset.scale = logScale ? "log" : "linear";
    // The data's percentiles: where the voxels lie, whatever the counts' scale.
    if (info.percentiles) {
      g.save();
      g.strokeStyle = "#c9a227";
      g.fillStyle = "#c9a227";
      g.lineWidth = 1;
      g.setLineDash([6, 5]);
      g.font = "16px system-ui";
      for (const [q, u] of Object.entries(info.percentiles)) {
        const x = Math.round(toX(c, clamp01(u))) + 0.5;
        g.beginPath();
        g.moveTo(x, PAD);
        g.lineTo(x, c.height - PAD);
        g.stroke();
        g.fillText(q, x + 3, c.height - PAD - 4 - 16 * (["1", "50", "99"].includes(q) ? 0 : 1));
      }
      g.restore();
    }
    // The opacity ramp, flat beyond its first and last points.
    const pts = t().opacity;
    g.strokeStyle = "#e4e4e7";
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(toX(c, 0), toY(c, pts[0][1]));
    for (const [u, v] of pts) g.lineTo(toX(c, u), toY(c, v));
    g.lineTo(toX(c, 1), toY(c, pts[pts.length - 1][1]));
    g.stroke();
    pts.forEach(([u, v], i) => {
      g.fillStyle = css(colourAt(u));
      g.beginPath();
      g.arc(toX(c, u), toY(c, v), 7, 0, 2 * Math.PI);
      g.fill();
      const on = selected && selected.kind === "opacity" && selected.index === i;
      g.strokeStyle = on ? "#6aa7ff" : "#e4e4e7";
      g.lineWidth = on ? 4 : 2;
      g.stroke();
    });
    g.fillStyle = "#9a9aa3";
    g.font = "20px system-ui";
    g.fillText(yMax.toPrecision(3), PAD + 4, PAD + 18);
  }

  function drawBar(c) {
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    // Aligned with the plot above it: u = 0 and u = 1 under the plot's ends.
    for (let x = 0; x < c.width; x++) {
      g.fillStyle = css(colourAt(fromX(c, x)));
      g.fillRect(x, 0, 1, BAR_H);
    }
    // The colour points: a marker under the bar at each, filled with its colour.
    colourPoints().forEach(([u, rgb], i) => {
      const x = toX(c, u);
      const on = selected && selected.kind === "colour" && selected.index === i;
      g.beginPath();
      g.moveTo(x, BAR_H);
      g.lineTo(x - 7, BAR_H + MARK_H - 2);
      g.lineTo(x + 7, BAR_H + MARK_H - 2);
      g.closePath();
      g.fillStyle = css(rgb);
      g.fill();
      g.strokeStyle = on ? "#6aa7ff" : "#e4e4e7";
      g.lineWidth = on ? 3 : 1.5;
      g.stroke();
    });
  }

  return { build, sync, key, hex, fromHex };
}
