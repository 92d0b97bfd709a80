"""The transfer function's part of the viewer state, for scenes with a classified medium.

The ``transfer`` section of a state::

    {"kind": "threecolour",                      # fixed by the scene
     "low": [r, g, b], "mid": [r, g, b], "high": [r, g, b], "mid_position": 0.5,   # threecolour only
     "colour": [[u, r, g, b], ...],              # piecewise only: its colour points
     "opacity": [[u, value], ...],               # control points of the opacity ramp
     "scale": 40.0}                              # the medium's extinction scale

Colours are linear RGB, as the plugin holds them; over the wire a colour may also
be ``"#rrggbb"``, read as sRGB (what a colour picker shows). The adapter writes a
state into the medium's parameters (``mi.traverse(medium)``, so that the medium's
own ``parameters_changed`` runs: majorant, pre-classified voxels); the transfer
function keeps them opaque, so a change re-uses the compiled kernel. Only a new
*number* of opacity points compiles, once per count (it sets the depth of the
kernel's binary search); the same holds for a ``piecewise`` function's colour points.
"""

from __future__ import annotations

import copy
import math
import xml.etree.ElementTree as ET

import drjit as dr
import mitsuba as mi
import numpy as np

from ..transfer import presets as transfer_presets
from ..transfer.srgb import srgb_to_linear
from .presets import SHADING_TAG, PresetMenu
from .scenexml import set_property
from .state import StateError, shortest_float32

#: Most opacity control points the page may send.
MAX_POINTS = 64
#: Bins of the intensity histogram drawn behind the opacity plot.
HISTOGRAM_BINS = 128
#: Samples of the colour bar sent for transfer functions the page cannot evaluate itself.
COLOUR_BAR_SAMPLES = 128
#: Percentiles of the data's intensities marked on the histogram.
PERCENTILES = (1, 5, 50, 95, 99)
COLOURS = ("low", "mid", "high")


def check_colour(name: str, value) -> list[float]:
    """``[r, g, b]`` linear in [0, 100] (emission may exceed 1), or ``"#rrggbb"`` (sRGB)."""
    if isinstance(value, str):
        s = value.strip()
        if len(s) == 7 and s[0] == "#" and all(ch in "0123456789abcdefABCDEF" for ch in s[1:]):
            return [float(srgb_to_linear(int(s[i:i + 2], 16) / 255.0)) for i in (1, 3, 5)]
    elif isinstance(value, list) and len(value) == 3 and all(
            not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) and 0.0 <= x <= 100.0
            for x in value):
        return [float(x) for x in value]
    raise StateError(name, value, 'a colour "#rrggbb" or three linear RGB values in [0, 100]')


def check_number(name: str, value, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise StateError(name, value, f"a number in [{lo:g}, {hi:g}]")
    return float(value)


def _point_rows(value, width: int) -> list[list[float]] | None:
    """``value`` as 1 to MAX_POINTS rows of ``width`` finite numbers whose first, the
    position ``u``, is in [0, 1] and non-decreasing with at most two rows at one
    ``u`` (a step); None where it is not that."""
    if not (isinstance(value, list) and 1 <= len(value) <= MAX_POINTS and all(
            isinstance(p, list) and len(p) == width and all(
                not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in p)
            for p in value)):
        return None
    rows = [[float(x) for x in p] for p in value]
    u = [p[0] for p in rows]
    if all(0.0 <= x <= 1.0 for x in u) and all(b >= a for a, b in zip(u, u[1:])) \
            and all(c > a for a, c in zip(u, u[2:])):
        return rows
    return None


def check_opacity(name: str, value, v_max: float) -> list[list[float]]:
    """Control points ``[[u, value], ...]``: 1 to MAX_POINTS, ``u`` in [0, 1] and
    non-decreasing with at most two points at one position (a step), values in
    ``[0, v_max]``."""
    rows = _point_rows(value, 2)
    if rows is None or not all(0.0 <= v <= v_max for _, v in rows):
        raise StateError(name, value, f"1 to {MAX_POINTS} points [u, value] with u in [0, 1] non-decreasing "
                                      f"(at most two at one u) and value in [0, {v_max:g}]")
    return rows


def check_colour_points(name: str, value) -> list[list[float]]:
    """Colour control points ``[[u, r, g, b], ...]``: 1 to MAX_POINTS, ``u`` in [0, 1]
    non-decreasing with at most two points at one position, linear RGB in [0, 100]."""
    rows = _point_rows(value, 4)
    if rows is None or not all(0.0 <= c <= 100.0 for p in rows for c in p[1:]):
        raise StateError(name, value, f"1 to {MAX_POINTS} points [u, r, g, b] with u in [0, 1] non-decreasing "
                                      "(at most two at one u) and r, g, b in [0, 100]")
    return rows


def opacity_max(unit: str) -> float:
    """The largest opacity value of a function in ``unit``: alpha values are
    opacities; extinctions are bounded only to keep floats sane."""
    return 1.0 if unit == "alpha" else 1e6


def opaque(value):
    """``value`` in memory rather than as a literal: the plugins' checks read their
    parameters back (``np.array``), and reading a literal compiles a kernel for
    each new value (the transfer function's and the integrator's, :mod:`.modes`)."""
    dr.make_opaque(value)
    return value


def floats32(x) -> list[float]:
    """A parameter's values, read back, as the shortest decimals of their float32s."""
    return [shortest_float32(v) for v in np.array(x, np.float64).ravel()]


class TransferAdapter:
    """Reads, checks and writes the transfer function of the scene's classified medium
    (the first one, if the scene has several)."""

    def __init__(self, medium, shading: bool | None, previous: "TransferAdapter | None" = None,
                 fixed: bool = False, preset: str | None = None, menu: PresetMenu | None = None):
        """``preset``: the preset the medium was loaded with (None: its own function);
        ``menu``: the presets that fit it (None: no menu)."""
        self.medium = medium
        self.tf = medium.transfer_function
        self.kind = getattr(self.tf, "plugin", self.tf.class_name())
        self.unit = self.tf.opacity.unit
        self.params = mi.traverse(medium)
        self.preset = preset
        self.menu = previous.menu if previous is not None else menu
        # The scene's own function (its kind, unit, state and editor): what "no
        # preset" goes back to, across reloads. Set by default_state().
        self.own = previous.own if previous is not None else None
        self._applied = None
        # Fixed when the scene loads; switching them loads it anew (RenderService._reload).
        self.classification = getattr(medium, "classification", None)
        # ``fixed``: no scene file to load anew (a scene object): the order stays.
        self.classifications = (((self.classification,) if fixed else
                                 ("post", "pre") if "volume.data" in self.params else ("post",))
                                if self.classification is not None else ())
        self.shading = shading          # None: shading is not available
        self._histogram, self._percentiles = (previous._histogram, previous._percentiles) if previous is not None \
            else self._intensity_histogram()

    # ------------------------------------------------------------------ state

    def default_state(self) -> dict:
        p = self.params
        state = {"kind": self.kind}
        if self.kind == "threecolour":
            for name in COLOURS:
                state[name] = floats32(p[f"transfer_function.{name}"])
            state["mid_position"] = shortest_float32(dr.slice(p["transfer_function.mid_position"]))
        if self.kind == "piecewise":
            state["colour"] = self._colour_points()
        positions = floats32(p["transfer_function.opacity_positions"])
        values = floats32(p["transfer_function.opacity_values"])
        state["opacity"] = [[u, v] for u, v in zip(positions, values)]
        state["scale"] = shortest_float32(dr.slice(p["scale"]))
        if self.classification is not None:
            state["classification"] = self.classification
        if self.shading is not None:
            state["shading"] = self.shading
        if self.menu is not None or self.preset is not None:
            state["preset"] = self.preset
        self._applied = copy.deepcopy(state)
        if self.own is None:
            self.own = {"kind": self.kind, "unit": self.unit, "state": copy.deepcopy(state), "editor": self._editor()}
        return state

    def structure(self, t: dict | None = None) -> tuple:
        """What of ``t`` (default: the loaded scene) is fixed when the scene loads."""
        if t is None:
            return self.classification, self.shading, self.preset
        return t.get("classification"), t.get("shading"), t.get("preset")

    def validate(self, patch, base: dict) -> dict:
        """``patch`` merged onto ``base`` (the ``transfer`` sections), checked."""
        if not isinstance(patch, dict):
            raise StateError("transfer", patch, "an object")
        out = copy.deepcopy(base)
        if "preset" in patch and patch["preset"] != base.get("preset"):
            # Another preset, or back to the scene's own: the section starts from its
            # function, the classification order kept; the rest of the patch edits it.
            out = self._preset_section(patch["preset"])
            if "classification" in base:
                out["classification"] = base["classification"]
        preset = out.get("preset")
        kind, unit = ("piecewise", "alpha") if preset is not None else (self.own["kind"], self.own["unit"])
        fields = {"kind", "opacity", "scale"} | ({*COLOURS, "mid_position"} if kind == "threecolour" else set())
        fields |= {"colour"} if kind == "piecewise" else set()
        fields |= ({"classification"} if self.classifications else set()) | \
            ({"shading"} if self.shading is not None else set()) | ({"preset"} if "preset" in base else set())
        for key, value in patch.items():
            name = f"transfer.{key}"
            if key not in fields:
                raise StateError(name, value, f"one of {sorted(fields)} (the transfer function "
                                              f"is {kind})")
            if key == "preset":
                continue                     # checked above
            if key == "kind":
                if value != kind:
                    raise StateError(name, value, f'"{kind}" (set by the ' +
                                     (f"preset {preset})" if preset is not None else "scene file)"))
            elif key in COLOURS:
                out[key] = check_colour(name, value)
            elif key == "mid_position":
                out[key] = check_number(name, value, 0.0, 1.0)
            elif key == "scale":
                out[key] = check_number(name, value, 0.0, 1e6)
            elif key == "opacity":
                out[key] = check_opacity(name, value, opacity_max(unit))
            elif key == "colour":
                out[key] = check_colour_points(name, value)
            elif key == "classification":
                if value not in self.classifications:
                    raise StateError(name, value, " or ".join(f'"{c}"' for c in self.classifications)
                                     + ("" if len(self.classifications) > 1 else " (pre needs a grid volume)"))
                out[key] = value
            elif key == "shading":
                if not isinstance(value, bool):
                    raise StateError(name, value, "true or false")
                out[key] = value
        return out

    def _preset_section(self, name) -> dict:
        """The ``transfer`` section of preset ``name`` (None: the scene's own function)."""
        if name is None and self.own["state"].get("preset") is None:
            return copy.deepcopy(self.own["state"])
        names = self.menu.names() if self.menu is not None else []
        if name not in names:
            own = [] if self.own["state"].get("preset") is not None else ["null (the scene's own)"]
            why = (" (the presets that fit this data)" if self.menu is not None else
                   ": this scene offers no presets (a scene object is not loaded anew; presets need a grid)")
            raise StateError("transfer.preset", name, "one of " + ", ".join(own + [f'"{n}"' for n in names]) + why)
        return self.menu.state(name)

    # ------------------------------------------------------------------ the plugin

    def apply(self, t: dict) -> None:
        """Write ``t`` into the medium's parameters (only what changed since the last call)."""
        last = self._applied or {}
        if t == last:
            return
        self._applied = None        # until the update below succeeds
        p = self.params
        for name in COLOURS:
            if name in t and t[name] != last.get(name):
                p[f"transfer_function.{name}"] = opaque(mi.Color3f(*t[name]))
        if "mid_position" in t and t["mid_position"] != last.get("mid_position"):
            p["transfer_function.mid_position"] = opaque(mi.Float(t["mid_position"]))
        if "colour" in t and t["colour"] != last.get("colour"):
            p["transfer_function.colour_positions"] = mi.Float([c[0] for c in t["colour"]])
            p["transfer_function.colour_values"] = mi.Float([x for c in t["colour"] for x in c[1:]])
        if t["opacity"] != last.get("opacity"):
            p["transfer_function.opacity_positions"] = mi.Float([u for u, _ in t["opacity"]])
            p["transfer_function.opacity_values"] = mi.Float([v for _, v in t["opacity"]])
        if t["scale"] != last.get("scale"):
            p["scale"] = opaque(mi.Float(t["scale"]))
        p.update()
        self._applied = copy.deepcopy(t)

    def release(self) -> None:
        """Drop the references to the plugins (the viewer stopped)."""
        self.medium = self.tf = self.params = None

    def invalidate(self) -> None:
        """Forget what was written: the next :meth:`apply` writes every parameter."""
        self._applied = None

    def values(self) -> dict:
        """What the plugins hold now, read back from ``mi.traverse`` (float32)."""
        p = self.params
        out = {"kind": self.kind}
        if self.kind == "threecolour":
            for name in COLOURS:
                out[name] = floats32(p[f"transfer_function.{name}"])
            out["mid_position"] = float(dr.slice(p["transfer_function.mid_position"]))
        if self.kind == "piecewise":
            out["colour"] = self._colour_points()
        out["opacity_positions"] = floats32(p["transfer_function.opacity_positions"])
        out["opacity_values"] = floats32(p["transfer_function.opacity_values"])
        out["scale"] = float(dr.slice(p["scale"]))
        if self.classification is not None:
            out["classification"] = self.medium.classification
        if self.shading is not None:
            out["shading"] = self.shading
        return out

    def _editor(self) -> dict:
        """What of the editor depends on the kind of function: this medium's."""
        out = {"kind": self.kind, "unit": self.unit, "value_max": opacity_max(self.unit),
               "colour_points": self.kind in ("threecolour", "piecewise")}
        if self.kind != "threecolour":
            # The page draws the three-colour bar itself; others are sampled here (fixed).
            u = mi.Float(np.linspace(0.0, 1.0, COLOUR_BAR_SAMPLES))
            out["colour_bar"] = np.array(self.tf.eval_colour(u), np.float64).T.tolist()
        return out

    def info(self) -> dict:
        """What the page needs to build its editor: this function's (``editor`` keys at
        the top level), the scene's own function's and a preset's (``editors``, for a
        switch), and the presets menu."""
        out = {**self._editor(), "max_points": MAX_POINTS,
               "histogram": self._histogram, "percentiles": self._percentiles,
               "classifications": list(self.classifications),
               "shading": self.shading is not None,
               "range": [float(dr.slice(self.params["range_min"])), float(dr.slice(self.params["range_max"]))],
               "presets": self.menu.info() if self.menu is not None else [],
               "editors": {"scene": self.own["editor"],
                           "preset": {"kind": "piecewise", "unit": "alpha", "value_max": opacity_max("alpha"),
                                      "colour_points": True}}}
        return out

    def _colour_points(self) -> list[list[float]]:
        p = self.params
        u = floats32(p["transfer_function.colour_positions"])
        rgb = floats32(p["transfer_function.colour_values"])
        return [[x, *rgb[3 * k:3 * k + 3]] for k, x in enumerate(u)]

    def _intensity_histogram(self):
        """Voxel counts over ``u`` in [0, 1] (normalised by the medium's range) and the
        percentiles of ``u`` (:data:`PERCENTILES`, keyed by their number as text), or
        (None, None) for a volume without voxels."""
        if "volume.data" not in self.params:
            return None, None
        data = np.array(self.params["volume.data"].array, np.float32)
        lo, hi = float(dr.slice(self.params["range_min"])), float(dr.slice(self.params["range_max"]))
        u = (data[np.isfinite(data)].astype(np.float64) - lo) / (hi - lo)
        counts, _ = np.histogram(np.clip(u, 0.0, 1.0), bins=HISTOGRAM_BINS, range=(0.0, 1.0))
        if u.size == 0:
            return counts.tolist(), None
        values = np.percentile(u, PERCENTILES)
        return counts.tolist(), {str(q): float(v) for q, v in zip(PERCENTILES, values)}

    # ------------------------------------------------------------------ the saved scene

    def edit_xml(self, root, t: dict) -> None:
        """Write ``t`` into the first classified medium of the scene document ``root``."""
        medium = next((el for el in root.iter("medium") if el.get("type") == "classified"), None)
        if medium is None:
            raise ValueError("the scene file has no <medium type=\"classified\"> to save the transfer function in")
        if t.get("preset") is not None:
            self.menu.edit_medium(medium, t)
            if "classification" in t:
                set_property(medium, "string", "classification", t["classification"])
            return
        tf = next((el for el in medium if el.get("name") == "transfer_function"), None)
        if tf is None:
            tf = ET.SubElement(medium, "texture", {"type": self.kind, "name": "transfer_function"})
        for name in COLOURS:
            if name in t:
                set_property(tf, "rgb", name, ", ".join(repr(x) for x in t[name]))
        if "mid_position" in t:
            set_property(tf, "float", "mid_position", repr(t["mid_position"]))
        if "colour" in t:
            set_property(tf, "string", "colour", ", ".join(" ".join(repr(x) for x in c) for c in t["colour"]))
        set_property(tf, "string", "opacity", ", ".join(f"{u!r} {v!r}" for u, v in t["opacity"]))
        set_property(medium, "float", "scale", repr(t["scale"]))
        if "classification" in t:
            set_property(medium, "string", "classification", t["classification"])
        if "shading" in t:
            shading = [el for el in medium if el.get("name") == "shading"]
            if not t["shading"]:
                for el in shading:
                    medium.remove(el)
            elif not shading:
                ET.SubElement(medium, SHADING_TAG, {"type": "blinn_phong", "name": "shading"})


def factory_for(service, previous: TransferAdapter | None = None, shading: bool | None = None,
                preset: str | None = None):
    """The transfer-function adapter for ``service``'s scene, or None if it has no
    classified medium (a medium with a ``transfer_function``).

    After a reload: ``previous`` is the adapter before it (its histogram and presets
    menu are re-used), ``shading`` whether the reloaded scene shades and ``preset``
    the preset it was loaded with. Otherwise the scene file says whether the medium
    shades (the medium's attribute for it is not an interface) and the medium which
    preset it has."""
    for shape in service.scene.shapes():
        medium = shape.interior_medium()
        if medium is not None and hasattr(medium, "transfer_function") and hasattr(medium.transfer_function, "opacity"):
            loaded_preset = getattr(medium, "preset", None)
            if service.document is None:
                # A scene object: nothing to load anew, so shading and the preset cannot be switched.
                return TransferAdapter(medium, None, previous, fixed=True, preset=loaded_preset)
            element = next((el for el in service.document.tree.getroot().iter("medium")
                            if el.get("type") == "classified"), None)
            if shading is None:
                # Its own shading element, or the shading of the preset it was loaded with
                shading = (element is not None and any(el.get("name") == "shading" for el in element)) or (
                    loaded_preset is not None and transfer_presets.get(loaded_preset).shading is not None)
            if previous is not None:
                return TransferAdapter(medium, shading, previous, preset=preset)
            params = mi.traverse(medium)
            menu = None
            if "volume.data" in params:         # presets need the data's range and voxels
                # On a view of the voxels, no copy (the medium made them finite when it loaded)
                data = dr.detach(params["volume.data"]).numpy()
                if data.size and not np.all(np.isnan(data)):
                    menu = PresetMenu(medium, element, (float(np.nanmin(data)), float(np.nanmax(data))))
            return TransferAdapter(medium, shading, previous, preset=loaded_preset, menu=menu)
    return None
