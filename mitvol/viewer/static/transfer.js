// mitvol view: the transfer-function editor. It edits the viewer state's transfer
// section in place and calls onChange(preview) — preview while a slider or a point
// is dragged, full resolution when it is let go. One editor per viewer: its
// elements are looked up inside the viewer's root (a notebook may show several).
//
// Colours are linear RGB in the state (as the plugin holds them); colour inputs
// and the colour bar show them sRGB-encoded, so a picked colour is the colour seen.
export function createTransfer(root) {
  const $ = (id) => root.querySelector(`#${id}`);
  const toSrgb = (c) => (c <= 0.0031308 ? 12.92 * c : 1.055 * Math.pow(c, 1 / 2.4) - 0.055);
  const toLinear = (c) => (c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4));
  const clamp01 = (x) => Math.min(1, Math.max(0, x));
  const hex = (rgb) => "#" + rgb.map((c) => Math.round(clamp01(toSrgb(c)) * 255).toString(16).padStart(2, "0")).join("");
  const fromHex = (s) => [1, 3, 5].map((i) => toLinear(parseInt(s.slice(i, i + 2), 16) / 255));
  const lerp = (a, b, w) => a.map((x, i) => x + (b[i] - x) * w);

  let info = null;
  let onChange = null;
  let getState = null;
  let yMax = 1;                         // top of the opacity plot
  const t = () => getState().transfer;

  function threeColour(tf, u) {
    const m = tf.mid_position;
    if (u >= m) return lerp(tf.mid, tf.high, m < 1 ? (u - m) / (1 - m) : 0);
    return lerp(tf.low, tf.mid, m > 0 ? u / m : 1);
  }

  function colourAt(u) {
    if (info.kind === "threecolour") return threeColour(t(), u);
    const bar = info.colour_bar;
    return bar[Math.round(u * (bar.length - 1))];
  }

  // ---------------------------------------------------------------- the page

  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    e.append(...children);
    return e;
  }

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
    container.append(
      el("canvas", { id: "tf-plot", width: 600, height: 260, title: "drag a point · double-click: add or remove a point" }),
      el("canvas", { id: "tf-bar", width: 600, height: 28 }),
      el("p", { class: "hint", id: "tf-axis" }),
      slider("tf-scale", "Extinction scale", 0, 1000, 1),
      el("input", { id: "tf-scale-number", type: "number", step: "any", min: 0 }),
    );
    $("tf-axis").textContent = `intensity ${info.range[0]} … ${info.range[1]}; ` +
      `opacity as ${info.unit === "alpha" ? "per-sample alpha" : "extinction per unit length"}, × scale`;
    bindColours();
    bindStructure();
    bindScale();
    bindPlot($("tf-plot"));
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
    draw();
  }

  // ---------------------------------------------------------------- colours and scale

  function bindColours() {
    if (info.kind !== "threecolour") return;
    for (const name of ["low", "mid", "high"]) {
      const input = $(`tf-${name}`);
      input.addEventListener("input", () => { t()[name] = fromHex(input.value); draw(); onChange(true); });
      input.addEventListener("change", () => { t()[name] = fromHex(input.value); draw(); onChange(false); });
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

  // ---------------------------------------------------------------- the opacity plot

  function niceMax(points) {
    if (info.unit === "alpha") return 1;
    const top = Math.max(...points.map((p) => p[1]));
    return top > 0 ? top * 1.25 : 1;
  }

  const PAD = 12;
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
      if (dragging >= 0) c.setPointerCapture(e.pointerId);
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
      const pts = t().opacity;
      const i = nearest(c, x, y);
      if (i >= 0 && pts.length > 1) pts.splice(i, 1);
      else if (i < 0 && pts.length < info.max_points) {
        const u = fromX(c, x);
        const at = pts.findIndex((p) => p[0] > u);
        pts.splice(at < 0 ? pts.length : at, 0, [u, fromY(c, y)]);
      } else return;
      draw();
      onChange(false);
    });
  }

  function draw() {
    drawPlot($("tf-plot"));
    drawBar($("tf-bar"));
  }

  function drawPlot(c) {
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    g.fillStyle = "#17181b";
    g.fillRect(0, 0, c.width, c.height);
    // The data's histogram, log-scaled so that a sparse tissue still shows.
    if (info.histogram) {
      const logs = info.histogram.map((n) => Math.log1p(n));
      const top = Math.max(...logs) || 1;
      const w = (c.width - 2 * PAD) / logs.length;
      g.fillStyle = "#3d4150";
      logs.forEach((h, i) => {
        const bh = (h / top) * (c.height - 2 * PAD);
        g.fillRect(PAD + i * w, c.height - PAD - bh, Math.ceil(w), bh);
      });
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
    for (const [u, v] of pts) {
      g.fillStyle = `rgb(${colourAt(u).map((x) => Math.round(clamp01(toSrgb(x)) * 255)).join(",")})`;
      g.beginPath();
      g.arc(toX(c, u), toY(c, v), 7, 0, 2 * Math.PI);
      g.fill();
      g.stroke();
    }
    g.fillStyle = "#9a9aa3";
    g.font = "20px system-ui";
    g.fillText(yMax.toPrecision(3), PAD + 4, PAD + 18);
  }

  function drawBar(c) {
    const g = c.getContext("2d");
    // Aligned with the plot above it: u = 0 and u = 1 under the plot's ends.
    for (let x = 0; x < c.width; x++) {
      const rgb = colourAt(fromX(c, x)).map((v) => Math.round(clamp01(toSrgb(v)) * 255));
      g.fillStyle = `rgb(${rgb.join(",")})`;
      g.fillRect(x, 0, 1, c.height);
    }
  }

  return { build, sync, hex, fromHex };
}
