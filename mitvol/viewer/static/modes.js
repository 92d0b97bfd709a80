// mitvol view: the controls of raymarch's mode and cuts. They edit the viewer
// state's `mode` and `clip` sections in place and call onChange(preview), as the
// transfer-function editor does: preview while a slider is dragged, the refined
// frame when it is let go or a value is typed.
//
//   * Mode: one of raymarch's modes (a new mode loads the scene anew on the
//     server and compiles once; a revisit compiles nothing). Projection modes show
//     their window (the medium's value units), attenuated_mip its attenuation, iso
//     its surface: the value in the data's units, its colour and opacity.
//   * Crop box: the volume's own [0, 1]³, min and max per axis, typed (the server
//     refuses min >= max by name, and the view goes back to what it accepted).
//   * Clipping plane: on/off, a point and a normal in world space (it keeps the side
//     the normal points to), Flip.
import { el, fromHex, hex } from "./transfer.js";

export function createModes(root) {
  const $ = (id) => root.querySelector(`#${id}`);
  const WINDOWED = ["mip", "minip", "average", "attenuated_mip"];
  const AXES = ["x", "y", "z"];
  const SLIDER = 1000;                 // slider positions across a range

  let info = null, getState = null, onChange = null;
  const mode = () => getState().mode;
  const clip = () => getState().clip;

  const number = (id, attrs = {}) => el("input", { id, type: "number", step: "any", ...attrs });
  const slider = (id) => el("input", { id, type: "range", min: 0, max: SLIDER, step: 1 });
  const toSlider = ([lo, hi], v) => Math.round((SLIDER * (v - lo)) / (hi - lo));
  const fromSlider = ([lo, hi], p) => Number((lo + ((hi - lo) * p) / SLIDER).toPrecision(6));

  function build(modeBox, cutBox, modesInfo, stateOf, changed) {
    info = modesInfo;
    getState = stateOf;
    onChange = changed;
    modeBox.append(
      el("label", { title: "raymarch's mode: a new one compiles once" }, "Mode",
         el("select", { id: "mode" }, ...info.modes.map((m) => el("option", { value: m }, m)))),
      el("div", { id: "mode-window" },
         el("label", { title: "the projected value's window, in the medium's value units" }, "Window min",
            slider("window-min-slider"), number("window-min")),
         el("label", {}, "Window max", slider("window-max-slider"), number("window-max"))),
      el("label", { id: "mode-attenuation", title: "per voxel length of windowed value" }, "Attenuation",
         number("attenuation", { min: 0 })),
      el("div", { id: "mode-iso" },
         el("label", { title: "the iso-surface's level, in the data's units" }, "Iso-value",
            slider("iso-slider"), number("iso-value")),
         el("label", {}, "Colour", el("input", { id: "iso-colour", type: "color" }),
            "Opacity", el("input", { id: "iso-opacity", type: "range", min: 0, max: 1, step: 0.01 }))),
    );
    const cropRows = AXES.map((a, i) => el("label", { class: "crop" }, a,
      number(`crop-min-${a}`, { min: 0, max: 1, step: 0.01, "data-axis": i }),
      number(`crop-max-${a}`, { min: 0, max: 1, step: 0.01, "data-axis": i })));
    const triple = (name) => el("span", { class: "triple" }, ...AXES.map((a) => number(`${name}-${a}`, { step: 0.05 })));
    cutBox.append(
      el("p", { class: "hint" }, "crop box: the volume's own [0, 1]³, min and max per axis"),
      ...cropRows,
      el("div", { class: "buttons" }, el("button", { id: "crop-reset", type: "button" }, "Whole volume")),
      el("label", { class: "check" }, el("input", { id: "plane", type: "checkbox" }), "Clipping plane"),
      el("label", { title: "a point on the plane (world)" }, "Point", triple("plane-point")),
      el("label", { title: "the plane keeps the side its normal points to" }, "Normal", triple("plane-normal")),
      el("div", { class: "buttons" }, el("button", { id: "plane-flip", type: "button" }, "Flip")),
    );
    cutBox.hidden = !(info.crop || info.plane);
    bind();
    sync();
  }

  function sync() {
    if (!info) return;
    const m = mode(), c = clip();
    $("mode").value = m.name;
    $("mode-window").hidden = !WINDOWED.includes(m.name);
    $("mode-attenuation").hidden = m.name !== "attenuated_mip";
    $("mode-iso").hidden = m.name !== "iso";
    for (const key of ["min", "max"]) {
      $(`window-${key}`).value = m[`window_${key}`];
      $(`window-${key}-slider`).value = toSlider(info.value_range, m[`window_${key}`]);
    }
    $("attenuation").value = m.attenuation;
    $("iso-value").value = m.iso_value;
    $("iso-slider").value = toSlider(info.data_range, m.iso_value);
    $("iso-colour").value = hex(m.iso_colour);
    $("iso-opacity").value = m.iso_opacity;
    AXES.forEach((a, i) => {
      $(`crop-min-${a}`).value = c.crop_min[i];
      $(`crop-max-${a}`).value = c.crop_max[i];
      $(`plane-point-${a}`).value = Number(c.plane_point[i].toPrecision(4));
      $(`plane-normal-${a}`).value = Number(c.plane_normal[i].toPrecision(4));
    });
    $("plane").checked = c.plane;
    for (const id of ["crop-reset", ...AXES.flatMap((a) => [`crop-min-${a}`, `crop-max-${a}`])]) $(id).disabled = !info.crop;
    for (const id of ["plane", "plane-flip", ...AXES.flatMap((a) => [`plane-point-${a}`, `plane-normal-${a}`])]) {
      $(id).disabled = !info.plane;
    }
  }

  // A typed number: sent as typed (the server names a bad one).
  const typed = (input) => (Number.isFinite(Number(input.value)) && input.value !== "" ? Number(input.value) : input.value);

  function bindSlider(sliderId, numberId, range, set) {
    const s = $(sliderId);
    s.addEventListener("input", () => { set(fromSlider(range(), Number(s.value))); sync(); onChange(true); });
    s.addEventListener("change", () => onChange(false));
    $(numberId).addEventListener("change", () => { set(typed($(numberId))); onChange(false); });
  }

  function bind() {
    $("mode").addEventListener("change", () => {
      mode().name = $("mode").value;
      sync();
      onChange(false);            // loaded anew on the server: straight to the refined frame
    });
    for (const key of ["min", "max"]) {
      bindSlider(`window-${key}-slider`, `window-${key}`, () => info.value_range, (v) => { mode()[`window_${key}`] = v; });
    }
    $("attenuation").addEventListener("change", () => { mode().attenuation = typed($("attenuation")); onChange(false); });
    bindSlider("iso-slider", "iso-value", () => info.data_range, (v) => { mode().iso_value = v; });
    const colour = $("iso-colour");
    colour.addEventListener("input", () => { mode().iso_colour = fromHex(colour.value); onChange(true); });
    colour.addEventListener("change", () => { mode().iso_colour = fromHex(colour.value); onChange(false); });
    const opacity = $("iso-opacity");
    opacity.addEventListener("input", () => { mode().iso_opacity = Number(opacity.value); onChange(true); });
    opacity.addEventListener("change", () => onChange(false));

    AXES.forEach((a, i) => {
      for (const key of ["min", "max"]) {
        const input = $(`crop-${key}-${a}`);
        input.addEventListener("change", () => { clip()[`crop_${key}`][i] = typed(input); onChange(false); });
      }
      for (const key of ["point", "normal"]) {
        const input = $(`plane-${key}-${a}`);
        input.addEventListener("change", () => { clip()[`plane_${key}`][i] = typed(input); onChange(false); });
      }
    });
    $("crop-reset").addEventListener("click", () => {
      clip().crop_min = [0, 0, 0];
      clip().crop_max = [1, 1, 1];
      sync();
      onChange(false);
    });
    $("plane").addEventListener("change", () => { clip().plane = $("plane").checked; onChange(false); });
    $("plane-flip").addEventListener("click", () => {
      clip().plane_normal = clip().plane_normal.map((x) => (x === 0 ? 0 : -x));
      sync();
      onChange(false);
    });
  }

  return { build, sync };
}
