"""Named transfer functions in data units: CT (Hounsfield units) and MR presets.

A preset is what a 3D Slicer or ParaView user picks before touching a transfer
function ("CT-Bone", "MR-Default"): colour and opacity control points at *data
values* (Hounsfield units for CT), the shading the preset implies, a scale and, for
projection presets, the rendering mode it is meant for. The points are facts taken
from published presets (3D Slicer's volume-rendering ``presets.xml``); the source of
each is in :attr:`Preset.source` and in ``docs/transfer_functions.md``.

Because the points are data values, a preset means the same on every scan: the
``classified`` medium (``<string name="preset" value="ct-bone"/>``) or :func:`build`
converts them to the normalised intensity ``u`` of *its* range, so that -16 HU gets
CT-Bone's red and 641 HU its ivory whatever the scan's minimum and maximum.

Units, as the sources use them:

* **colours** are display values (sRGB-encoded, what VTK shows on screen and what a
  DICOM window maps linearly); the transfer function holds their linear-RGB
  equivalents at the same points (as ``colourmap`` linearises matplotlib's maps), so
  that an opaque region in an sRGB image shows the source's colour. Between two
  points the colour is linear in linear RGB (VTK interpolates display values: the two
  differ between points only).
* **opacities** are per-sample alphas at one voxel (VTK's ``ScalarOpacityUnitDistance``
  of a 1 mm scan in a millimetre world, ParaView's default of about a voxel):
  ``opacity_unit = "alpha"`` with ``unit_distance`` = the smallest voxel edge in world
  units, so that the image does not change with the step size.

From Python::

    from mitvol.transfer import presets
    presets.names()                  # ['ct-bone', 'ct-soft-tissue', ..., 'mr-t1-brain']
    print(presets.describe("ct-bone"))
    entries = presets.build("ct-bone", data_range=(-1024, 3071), voxel_size=0.5)
    medium = {"type": "classified", "volume": grid, **entries}

Numpy only: no Mitsuba variant is needed to list, describe or build.
"""

from __future__ import annotations

import dataclasses
import difflib
import math

import numpy as np

from .srgb import srgb_to_linear

#: Where the published points come from (3D Slicer 5, the file every Slicer install ships).
SLICER = ("3D Slicer, Modules/Loadable/VolumeRendering/Resources/presets.xml, "
          "VolumeProperty \"{}\"")

#: Points of a grey ramp that is linear in display value across its interval: an sRGB
#: curve followed by straight segments in linear RGB (8 segments: at most 0.006 off in
#: display value between points).
RAMP_POINTS = 9


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named transfer function in data units (see the module's docstring).

    ``colour``: ``(x, r, g, b)`` rows, ``x`` in data units, display (sRGB) values;
    ``opacity``: ``(x, α)`` rows, α per voxel; ``shading``: ``blinn_phong``
    coefficients or None (unlit); ``scale``: the medium's scale; ``mode``: the
    ``raymarch`` mode it is meant for; ``window``: the points follow a window
    ``(center, width)`` given at build time (``ct-window``), and ``colour`` and
    ``opacity`` are then those of the default window ``(0, 1)`` (unused).
    """

    name: str
    modality: str
    description: str
    units: str
    colour: tuple
    opacity: tuple
    shading: dict | None
    source: str
    scale: float = 1.0
    mode: str = "composite"
    window: bool = False

    def points(self, window=None, plugin: str = "preset"):
        """``(colour, opacity)`` as float64 arrays ``(n, 4)`` and ``(m, 2)`` in data units
        (``window``: ``(center, width)``, for a window preset)."""
        if self.window:
            return _window_points(*window, plugin=plugin)
        return np.array(self.colour, np.float64), np.array(self.opacity, np.float64)


def _slicer_shading(ambient, diffuse, specular, power):
    """VTK's lighting coefficients as ``blinn_phong``'s (VTK's ambient, diffuse, specular
    and specular power are the same four numbers of the same model)."""
    return {"k_a": ambient, "k_d": diffuse, "k_s": specular, "shininess": power}


def _grey_ramp(lo: float, hi: float, opacity_top: float):
    """A grey ramp over ``[lo, hi]``, display value 0 at ``lo`` to 1 at ``hi``, and an
    opacity ramp from 0 to ``opacity_top`` over the same interval."""
    t = np.linspace(0.0, 1.0, RAMP_POINTS)
    x = lo + t * (hi - lo)
    colour = np.stack([x, t, t, t], axis=1)
    opacity = np.array([[lo, 0.0], [hi, opacity_top]])
    return colour, opacity


#: The window preset's opacity at the window's top: a translucent ramp, so that the
#: bright end does not hide everything behind it (a DICOM window has no opacity).
WINDOW_OPACITY = 0.5


def _window_points(center, width, plugin="preset"):
    center, width = float(center), float(width)
    if not (math.isfinite(center) and math.isfinite(width) and width > 0.0):
        raise ValueError(f"{plugin}: window_center = {center}, window_width = {width} is invalid: expected "
                         "a finite center and a width > 0 (in the preset's units, e.g. HU)")
    return _grey_ramp(center - width / 2.0, center + width / 2.0, WINDOW_OPACITY)


_angio_colour, _ = _grey_ramp(-637.62, 700.0, 1.0)

#: Every preset, by name, in menu order.
PRESETS = {p.name: p for p in (
    Preset("ct-bone", "CT", "bone, shaded; soft tissue faint red", "HU",
           colour=((-3024, 0, 0, 0), (-16.4458, 0.729412, 0.254902, 0.301961),
                   (641.385, 0.905882, 0.815686, 0.552941), (3071, 1, 1, 1)),
           opacity=((-3024, 0), (-16.4458, 0), (641.385, 0.715686), (3071, 0.705882)),
           shading=_slicer_shading(0.1, 0.9, 0.2, 10.0), source=SLICER.format("CT-Bone")),
    Preset("ct-soft-tissue", "CT", "soft tissue and everything denser opaque, grey by density, unlit",
           "HU",
           colour=((-2048, 0, 0, 0), (-167.01, 0, 0, 0), (-160, 0.0556356, 0.0556356, 0.0556356),
                   (240, 1, 1, 1), (3661, 1, 1, 1)),
           opacity=((-2048, 0), (-167.01, 0), (-160, 1), (240, 1), (3661, 1)),
           shading=None, source=SLICER.format("CT-Soft-Tissue")),
    Preset("ct-lung", "CT", "lung parenchyma (-600 to -400 HU) translucent, shaded", "HU",
           colour=((-1000, 0.3, 0.3, 1), (-600, 0, 0, 1), (-530, 0.134704, 0.781726, 0.0724558),
                   (-460, 0.929244, 1, 0.109473), (-400, 0.888889, 0.254949, 0.0240258),
                   (2952, 1, 0.3, 0.3)),
           opacity=((-1000, 0), (-600, 0), (-599, 0.15), (-400, 0.15), (-399, 0), (2952, 0)),
           shading=_slicer_shading(0.2, 1.0, 0.0, 1.0), source=SLICER.format("CT-Lung")),
    Preset("ct-muscle", "CT", "muscle red to bone white, shaded", "HU",
           colour=((-3024, 0, 0, 0), (-155.407, 0.54902, 0.25098, 0.14902),
                   (217.641, 0.882353, 0.603922, 0.290196), (419.736, 1, 0.937033, 0.954531),
                   (3071, 0.827451, 0.658824, 1)),
           opacity=((-3024, 0), (-155.407, 0), (217.641, 0.676471), (419.736, 0.833333),
                    (3071, 0.803922)),
           shading=_slicer_shading(0.1, 0.9, 0.2, 10.0), source=SLICER.format("CT-Muscle")),
    Preset("ct-angio-mip", "CT", "angiography as a maximum intensity projection: contrast and bone "
           "bright (render with raymarch mode = mip)", "HU",
           colour=tuple(map(tuple, _angio_colour)),
           opacity=((-3024, 0), (-637.62, 0), (700, 1), (3071, 1)),
           shading=None, mode="mip",
           source=SLICER.format("CT-MIP") + "; its opacity ramp (-637.62 to 700 HU) as the grey "
           "ramp, which is what VTK's MIP of that preset shows on black"),
    Preset("ct-window", "CT", "a window/level: the window [center - width/2, center + width/2] onto "
           "a grey ramp (window_center/window_width; a DICOM series' own from presets.window_of)", "HU (any data units)",
           colour=(), opacity=(), shading=None, window=True,
           source="DICOM PS3.3 C.11.2.1.2 (the VOI window, in rescaled units); opacity mitvol's own"),
    Preset("mr-default", "MR", "tissue above the background, brown to white, shaded", "MR intensity "
           "(a scanner's raw units, tissue about 40-220)",
           colour=((0, 0, 0, 0), (20, 0.168627, 0, 0), (40, 0.403922, 0.145098, 0.0784314),
                   (120, 0.780392, 0.607843, 0.380392), (220, 0.847059, 0.835294, 0.788235),
                   (1024, 1, 1, 1)),
           opacity=((0, 0), (20, 0), (40, 0.15), (120, 0.3), (220, 0.375), (1024, 0.5)),
           shading=_slicer_shading(0.2, 1.0, 0.0, 1.0), source=SLICER.format("MR-Default")),
    Preset("mr-t1-brain", "MR", "a skull-stripped T1 brain: the cortex (grey matter) as a shaded "
           "surface, white matter ivory inside", "8-bit T1 (0-255; MNI152: grey matter about 170, "
           "white matter about 220)",
           colour=((0, 0, 0, 0), (100, 0.35, 0.16, 0.14), (160, 0.86, 0.62, 0.56),
                   (215, 0.98, 0.95, 0.88), (255, 1, 1, 1)),
           opacity=((0, 0), (100, 0), (160, 0.3), (215, 0.8), (255, 0.8)),
           shading={"k_a": 0.2, "k_d": 0.8, "k_s": 0.25, "shininess": 20.0},
           source="mitvol's own (3D Slicer has MR-T2-Brain, no T1): points at the MNI152 2009a "
           "template's grey- and white-matter peaks (its histogram: 168 and 216-224)"),
)}

MODALITIES = ("CT", "MR")


def names(modality: str | None = None) -> list[str]:
    """The presets' names, in menu order; ``modality`` ("CT" or "MR") keeps one kind."""
    if modality is None:
        return list(PRESETS)
    key = str(modality).strip().upper()
    if key not in MODALITIES:
        raise ValueError(f"modality = {modality!r} is invalid: expected one of {', '.join(MODALITIES)}")
    return [n for n, p in PRESETS.items() if p.modality == key]


def get(name: str, plugin: str = "preset") -> Preset:
    """The preset called ``name``, or an error listing the names (and close ones)."""
    key = str(name).strip().lower()
    if key not in PRESETS:
        close = difflib.get_close_matches(key, list(PRESETS), n=3)
        raise ValueError(f'{plugin}: preset = "{name}" is not known: expected one of {", ".join(PRESETS)}'
                         + (f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""))
    return PRESETS[key]


def describe(name: str) -> str:
    """A few lines on the preset: modality, units, points, shading, mode, source."""
    p = get(name)
    lines = [f"{p.name} ({p.modality}): {p.description}", f"  units: {p.units}"]
    if p.window:
        lines.append("  colour: display grey 0 at center - width/2 to 1 at center + width/2 "
                     f"({RAMP_POINTS} points); opacity: alpha 0 to {WINDOW_OPACITY} across the window")
    else:
        colour, opacity = p.points()
        lines.append("  colour (x r g b): " + ", ".join(" ".join(f"{v:g}" for v in row) for row in colour))
        lines.append("  opacity (x alpha per voxel): " + ", ".join(" ".join(f"{v:g}" for v in row)
                                                         for row in opacity))
    lines.append("  shading: " + ("none" if p.shading is None else "blinn_phong "
                                  + ", ".join(f"{k} {v:g}" for k, v in p.shading.items())))
    lines.append(f"  scale: {p.scale:g}; mode: {p.mode}")
    lines.append(f"  source: {p.source}")
    return "\n".join(lines)


def window_of(volume) -> tuple[float, float] | None:
    """``(WindowCenter, WindowWidth)`` a volume carries in its metadata (a DICOM series
    read by :mod:`mitvol.io.dicom`), or None."""
    metadata = getattr(volume, "metadata", None) or {}
    if "WindowCenter" in metadata and "WindowWidth" in metadata:
        return float(metadata["WindowCenter"]), float(metadata["WindowWidth"])
    return None


# ---------------------------------------------------------------------- data units to u


def restrict(x, f, lo: float, hi: float):
    """The piecewise-linear function through ``(x_i, f_i)`` (clamped outside, steps at
    shared positions, right-continuous) restricted to ``[lo, hi]``: the points inside
    and the function's values at the two ends. Exact: the same function on ``[lo, hi]``."""
    x = np.asarray(x, np.float64)
    f = np.asarray(f, np.float64).reshape(len(x), -1)

    def at(v):
        i = np.clip(np.searchsorted(x[1:], v, side="right"), 0, len(x) - 2) if len(x) > 1 else 0
        if len(x) == 1:
            return f[0]
        x0, x1 = x[i], x[i + 1]
        w = np.clip((v - x0) / (x1 - x0), 0.0, 1.0) if x1 > x0 else float(v >= x1)
        return f[i] + (f[i + 1] - f[i]) * w

    inside = (x >= lo) & (x <= hi)
    xs, fs = list(x[inside]), list(f[inside])
    if not xs or xs[0] > lo:
        xs.insert(0, lo)
        fs.insert(0, at(lo))
    if xs[-1] < hi:
        xs.append(hi)
        fs.append(at(hi))
    return np.array(xs), np.array(fs)


def _points_string(x, f) -> str:
    # repr: the exact float64, as mitvol.transfer.points.format_points writes them
    return ", ".join(" ".join(repr(float(v)) for v in (p, *row)) for p, row in zip(x, f))


def build(name: str, data_range, voxel_size: float = 1.0, rescale=(1.0, 0.0), window=None,
          plugin: str = "preset") -> dict:
    """The ``classified`` medium's entries for preset ``name``: ``transfer_function`` (a
    ``piecewise`` dictionary), ``range_min``, ``range_max``, ``scale`` and, where the
    preset is shaded, ``shading`` (a ``blinn_phong`` dictionary). Add ``type`` and
    ``volume`` for a whole medium.

    ``data_range``: ``(min, max)`` of the data's raw values that map to ``u = 0`` and 1.
    ``voxel_size``: the voxel's edge in world units (the preset's alphas are per voxel).
    ``rescale``: ``(slope, intercept)`` from the data's raw values to the preset's units
    (``HU = slope·v + intercept``, DICOM's RescaleSlope and RescaleIntercept: ``(1, -1024)``
    for 12-bit CT stored with an offset); ``(1, 0)`` when the data is in those units.
    ``window``: ``(center, width)`` in the preset's units, for ``ct-window`` only
    (default: the data's range).
    """
    preset = get(name, plugin)
    lo, hi = (float(v) for v in data_range)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{plugin}: data range = ({lo}, {hi}) is invalid: expected finite min < max")
    voxel_size = float(voxel_size)
    if not (math.isfinite(voxel_size) and voxel_size > 0.0):
        raise ValueError(f"{plugin}: voxel size = {voxel_size} is invalid: expected a finite value > 0 "
                         "(world units)")
    slope, intercept = (float(v) for v in rescale)
    if not (math.isfinite(slope) and slope > 0.0):
        # A negative slope would reverse the points' order; no CT or MR stores that.
        raise ValueError(f"{plugin}: rescale_slope = {slope} is invalid: expected a finite value > 0")
    if not math.isfinite(intercept):
        raise ValueError(f"{plugin}: rescale_intercept = {intercept} is invalid: expected a finite value")
    if window is not None and not preset.window:
        raise ValueError(f'{plugin}: a window (window_center, window_width) is given, but preset = '
                         f'"{preset.name}" does not take one: expected preset = "ct-window"')
    if preset.window and window is None:
        a, b = slope * lo + intercept, slope * hi + intercept
        window = ((a + b) / 2.0, b - a)
    colour, opacity = preset.points(window, plugin)

    def to_u(x):            # data units -> raw values -> u
        return ((np.asarray(x, np.float64) - intercept) / slope - lo) / (hi - lo)

    cx, cf = restrict(to_u(colour[:, 0]), srgb_to_linear(colour[:, 1:]), 0.0, 1.0)
    ox, of = restrict(to_u(opacity[:, 0]), opacity[:, 1:], 0.0, 1.0)
    entries = {
        "transfer_function": {"type": "piecewise", "colour": _points_string(cx, cf),
                              "opacity": _points_string(ox, of), "opacity_unit": "alpha",
                              "unit_distance": voxel_size},
        "range_min": lo, "range_max": hi, "scale": float(preset.scale),
    }
    if preset.shading is not None:
        entries["shading"] = {"type": "blinn_phong", **preset.shading}
    return entries
