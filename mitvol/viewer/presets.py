"""The presets menu: the named transfer functions of :mod:`mitvol.transfer.presets`
that fit the scene's classified medium, each as the ``transfer`` section it gives,
and how a state made from one is written into the scene file.

Choosing a preset does what ``<string name="preset" value="..."/>`` does in a scene
file: a ``piecewise`` function in per-voxel alphas at the preset's points (data
units converted to ``u`` for the medium's range), the preset's scale and its
shading (Blinn–Phong with its coefficients, or none). The kind of function changes,
so the viewer loads the scene anew with the preset (once; every later edit of its
points compiles nothing). ``rescale_slope``/``rescale_intercept`` and the window of
``ct-window`` are the scene file's where it gives them.

A preset *fits* the data when the data's values, in the preset's units (rescaled as
the scene file says), are the kind the preset is for: CT presets need Hounsfield
units (air, below -500 HU, and tissue above 0), MR presets non-negative intensities
reaching the preset's first opaque point; ``ct-window`` fits any data (its window is
the data's range).

Saved, a state that is still the preset's own (points, scale, shading) is written as
the ``preset`` property; one edited since is written out in full (the medium refuses
a preset beside a transfer function).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import drjit as dr
import numpy as np

from ..transfer import presets
from .scenexml import remove_properties, set_property
from .state import shortest_float32

#: The medium's properties that only a preset reads.
PRESET_OPTIONS = ("rescale_slope", "rescale_intercept", "window_center", "window_width")
#: Below this (HU) a CT scan has air: data that reaches it is in Hounsfield units.
AIR_HU = -500.0
#: The XML tag of mitvol's ``blinn_phong`` shading (a texture plugin).
SHADING_TAG = "texture"


def _rows(points: str, width: int) -> list[list[float]]:
    """``"x a b c, x a b c"`` (as :func:`mitvol.transfer.presets.build` writes them) as rows
    of float32 values in their shortest digits (what the plugin holds, read back)."""
    values = [float(v) for v in points.replace(",", " ").split()]
    return [[shortest_float32(v) for v in values[i:i + width]] for i in range(0, len(values), width)]


def fits(preset: presets.Preset, data_range: tuple[float, float]) -> bool:
    """Whether ``preset`` is for data whose values span ``data_range`` (in its units)."""
    lo, hi = data_range
    if preset.window:
        return True
    if preset.modality == "CT":
        return lo < AIR_HU and hi > 0.0
    opaque = [x for x, alpha in preset.opacity if alpha > 0.0]
    return lo >= 0.0 and bool(opaque) and hi > min(opaque)


class PresetMenu:
    """The presets that fit a classified medium, built for its range and voxel size.

    ``medium``: the loaded classified medium; ``element``: its ``<medium>`` in the scene
    document (for the preset options the file gives); ``data_range``: the data's min
    and max (raw values)."""

    def __init__(self, medium, element, data_range: tuple[float, float]):
        self.options = {}
        for el in element if element is not None else ():
            if el.get("name") in PRESET_OPTIONS:
                self.options[el.get("name")] = float(el.get("value"))
        slope = self.options.get("rescale_slope", 1.0)
        intercept = self.options.get("rescale_intercept", 0.0)
        window = (self.options["window_center"], self.options["window_width"]) \
            if "window_center" in self.options and "window_width" in self.options else None
        lo, hi = float(dr.slice(medium.range_min)), float(dr.slice(medium.range_max))
        # The preset's alphas are per voxel: the medium's own voxel edge (as its preset does)
        bbox = medium.volume.bbox()
        extent = np.array(bbox.max - bbox.min, np.float64).ravel()
        voxel = float(np.min(extent / np.maximum(np.asarray(medium.voxel_resolution(), np.float64), 1.0)))
        in_units = (slope * data_range[0] + intercept, slope * data_range[1] + intercept)
        self.entries = {}
        for name, preset in presets.PRESETS.items():
            if fits(preset, in_units):
                self.entries[name] = presets.build(name, (lo, hi), voxel, (slope, intercept),
                                                   window if preset.window else None)

    def names(self) -> list[str]:
        return list(self.entries)

    def state(self, name: str) -> dict:
        """The ``transfer`` section preset ``name`` gives (classification aside)."""
        e = self.entries[name]
        tf = e["transfer_function"]
        return {"kind": "piecewise", "preset": name, "colour": _rows(tf["colour"], 4),
                "opacity": _rows(tf["opacity"], 2), "scale": shortest_float32(e["scale"]),
                "shading": "shading" in e}

    def info(self) -> list[dict]:
        """The menu, for the page: each preset's name, description, mode and state."""
        return [{"name": name, "description": presets.PRESETS[name].description,
                 "modality": presets.PRESETS[name].modality, "mode": presets.PRESETS[name].mode,
                 "state": self.state(name)} for name in self.entries]

    def is_own(self, t: dict) -> bool:
        """Whether ``t`` is still its preset's own function (then saved as the preset)."""
        own = self.state(t["preset"])
        return all(t.get(key) == own[key] for key in ("colour", "opacity", "scale", "shading"))

    def edit_medium(self, medium: ET.Element, t: dict) -> None:
        """Write ``t`` (a state made from a preset) into the scene's ``<medium>``."""
        name = t["preset"]
        e = self.entries[name]
        remove_properties(medium, ("transfer_function", "preset", "scale", "shading", *PRESET_OPTIONS))
        if self.is_own(t):
            set_property(medium, "string", "preset", name)
            for key, value in self.options.items():
                if key.startswith("rescale") or presets.PRESETS[name].window:
                    set_property(medium, "float", key, repr(value))
            return
        tf = ET.SubElement(medium, "texture", {"type": "piecewise", "name": "transfer_function"})
        set_property(tf, "string", "colour", ", ".join(" ".join(repr(x) for x in c) for c in t["colour"]))
        set_property(tf, "string", "opacity", ", ".join(f"{u!r} {v!r}" for u, v in t["opacity"]))
        set_property(tf, "string", "opacity_unit", "alpha")
        set_property(tf, "float", "unit_distance", repr(e["transfer_function"]["unit_distance"]))
        # The range the preset fixed (the medium's own when it was chosen)
        set_property(medium, "float", "range_min", repr(e["range_min"]))
        set_property(medium, "float", "range_max", repr(e["range_max"]))
        set_property(medium, "float", "scale", repr(t["scale"]))
        if t["shading"]:
            shading = ET.SubElement(medium, SHADING_TAG, {"type": "blinn_phong", "name": "shading"})
            for key, value in (e.get("shading") or {}).items():
                if key != "type":
                    set_property(shading, "float", key, repr(float(value)))
