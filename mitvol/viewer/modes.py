"""The integrator's part of the viewer state, for scenes that ``raymarch``: the
rendering mode with its window and iso-surface, the crop box and one clipping plane.

Two sections of a state::

    {"mode": {"name": "mip",                       # one of raymarch's modes
              "window_min": 0.1, "window_max": 0.9,  # projection modes: the medium's value units
              "attenuation": 0.05,                 # attenuated_mip
              "iso_value": 90.0,                   # iso: the data's units (e.g. HU)
              "iso_colour": [1, 1, 1], "iso_opacity": 1.0},
     "clip": {"crop_min": [0, 0, 0], "crop_max": [1, 1, 1],   # the volume's own [0, 1]³
              "plane": false, "plane_point": [x, y, z], "plane_normal": [x, y, z]}}   # world

What is fixed when the scene loads: the mode (a new mode is loaded anew from the
edited scene file and compiles once; Dr.Jit's cache has it on a revisit) and which
cuts exist. So that a crop or plane edit never compiles, the viewer's own copy of
the scene always has a crop box and plane 0 (:func:`add_cuts`, from its first load):
the box [0, 1]³ and, while the plane is off, a plane that keeps everything
(:func:`off_plane`). Both cut nothing: the segments, and so the image, are those of a
scene without them, bit for bit. The saved scene carries a crop box or a plane only
where they cut.
"""

from __future__ import annotations

import copy
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .scenexml import remove_properties, set_property
from .state import StateError, number, shortest_float32, vector3
from .transfer import check_colour, floats32, opaque

#: The integrator's properties the viewer writes, and removes before writing.
MODE_PROPERTIES = ("mode", "window_min", "window_max", "attenuation", "iso_value", "iso_colour", "iso_opacity")
CUT_PROPERTIES = ("crop_min", "crop_max", "clip_point_0", "clip_normal_0")
FULL_BOX = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
#: Window and iso-values: any finite number a float32 holds comfortably.
VALUE_BOUND = 1e30


#: How far behind the origin the viewer's "off" plane lies, along its normal.
OFF_DISTANCE = 1e30


def off_plane(normal) -> list[float]:
    """A point for a plane of ``normal`` that keeps everything: ``OFF_DISTANCE`` behind
    the origin. Scenes (and cameras) lie within float32's precise range, far inside
    it; along any ray the plane's distance is then about ±1e30, and cutting a
    volume's segment by it (max/min) leaves the segment as it was, bit for bit."""
    n = np.asarray(normal, np.float64)
    return [float(x) for x in -OFF_DISTANCE * n / np.linalg.norm(n)]


def add_cuts(root) -> bool:
    """Give the scene document's ``raymarch`` a crop box and plane 0 where it has none
    (the whole box; a plane that keeps everything, :func:`off_plane`), so that the
    viewer's copy of the scene has them from its first load. False where there is
    nothing to add (no ``raymarch``, or it has both)."""
    integrator = root.find("integrator")
    if integrator is None or integrator.get("type") != "raymarch":
        return False
    names = {child.get("name") for child in integrator}
    added = False
    if not names & {"crop_min", "crop_max"}:
        set_property(integrator, "vector", "crop_min", _vec(FULL_BOX[0]))
        set_property(integrator, "vector", "crop_max", _vec(FULL_BOX[1]))
        added = True
    if not names & {"clip_point_0", "clip_normal_0"}:
        set_property(integrator, "point", "clip_point_0", _vec(off_plane([1.0, 0.0, 0.0])))
        set_property(integrator, "vector", "clip_normal_0", _vec([1.0, 0.0, 0.0]))
        added = True
    return added


def crops(clip: dict) -> bool:
    """Whether the ``clip`` section's crop box is less than the whole volume."""
    return (tuple(clip["crop_min"]), tuple(clip["crop_max"])) != FULL_BOX


def _float(x) -> float:
    return shortest_float32(dr.slice(x))


def _num(x) -> str:
    return repr(float(x))


def _vec(v) -> str:
    return ", ".join(_num(x) for x in v)


class ModeAdapter:
    """Reads, checks and writes the mode and the cuts of the scene's ``raymarch``
    integrator. ``fixed``: a scene object, which cannot be loaded anew: the mode and
    the cuts that exist are the scene's."""

    def __init__(self, service, previous: "ModeAdapter | None" = None):
        self.integrator = service.scene.integrator()
        self.params = service.integrator_params
        self.fixed = service.document is None
        self.loaded_mode = self.integrator.mode
        self.has_crop = "crop_min" in self.params
        self.has_plane = "clip_point_0" in self.params
        # A posed volume (raymarch's pose_rotation/pose_translation) takes no clipping
        # planes (they are in the world) and no iso-surfaces (lit): the viewer offers neither.
        self.posed = getattr(self.integrator, "pose", None) is not None
        #: Whether each cut can be edited: a scene object's only where it has it.
        self.crop_editable = self.has_crop or not self.fixed
        self.plane_editable = self.has_plane or not (self.fixed or self.posed)
        self.center = [float(x) for x in service.center]
        self.extent = service.extent
        if previous is not None:
            self.modes, self.value_span, self.data_span = previous.modes, previous.value_span, previous.data_span
        else:
            self.modes, self.value_span, self.data_span = self._scene_ranges(service.scene)
        self._applied = None

    def _scene_ranges(self, scene):
        """The modes the scene can take, and its volume's range of values (the
        default window) and of data (the iso-value's slider)."""
        # Here, not at the top: the viewer's modules are imported before a variant is
        # set (mitvol view's command line), and the plugins' modules need one.
        from ..geometry import cube_to_world
        from ..integrators.modes import MODES, value_range
        from ..media import as_ea_medium
        volumes = [s for s in scene.shapes() if s.interior_medium() is not None]
        if self.fixed:
            modes = (self.loaded_mode,)
        elif len(volumes) == 1 and self.integrator.integration == "midpoint":
            modes = tuple(m for m in MODES if not (self.posed and m == "iso"))
        else:       # projections render one volume; integration = "segments" only composites
            modes = ("composite",)
        if len(volumes) != 1:
            return modes, (0.0, 1.0), (0.0, 1.0)
        medium = as_ea_medium(volumes[0].interior_medium())
        lo, hi = value_range(medium, cube_to_world(volumes[0]))
        # value_of_data is affine for every medium (a normalisation, or × scale): its
        # inverse from two points gives the data's range from the values'.
        a = medium.value_of_data(0.0)
        b = medium.value_of_data(1.0) - a
        data = ((lo - a) / b, (hi - a) / b) if b > 0 else (lo, hi)
        return modes, (shortest_float32(lo), shortest_float32(hi)), tuple(shortest_float32(x) for x in data)

    # ------------------------------------------------------------------ state

    def default_state(self) -> dict:
        p = self.params
        window = (_float(p["window_min"]), _float(p["window_max"])) if "window_min" in p else self.value_span
        mode = {"name": self.loaded_mode, "window_min": window[0], "window_max": window[1],
                "attenuation": _float(p["attenuation"]) if "attenuation" in p else 0.05,
                "iso_value": (_float(p["iso_value"]) if self.loaded_mode == "iso"
                              else shortest_float32(0.5 * (self.data_span[0] + self.data_span[1]))),
                "iso_colour": floats32(p["iso_colour"]) if "iso_colour" in p else [1.0, 1.0, 1.0],
                "iso_opacity": _float(p["iso_opacity"]) if "iso_opacity" in p else 1.0}
        clip = {"crop_min": floats32(p["crop_min"]) if self.has_crop else list(FULL_BOX[0]),
                "crop_max": floats32(p["crop_max"]) if self.has_crop else list(FULL_BOX[1]),
                "plane": self.has_plane,
                "plane_point": floats32(p["clip_point_0"]) if self.has_plane else list(self.center),
                "plane_normal": floats32(p["clip_normal_0"]) if self.has_plane else [1.0, 0.0, 0.0]}
        if self.has_plane and not self._cuts(clip["plane_point"], clip["plane_normal"]):
            # A plane beyond the volumes cuts nothing (the viewer's own, or the file's): off
            clip["plane"], clip["plane_point"] = False, list(self.center)
        return {"mode": mode, "clip": clip}

    def structure(self, state: dict | None = None) -> tuple:
        """What is fixed when the scene loads: the mode and which cuts exist."""
        if state is None or self.fixed:
            return self.loaded_mode, self.has_crop, self.has_plane
        return state["mode"]["name"], self.crop_editable, self.plane_editable

    def validate_mode(self, patch, base: dict) -> dict:
        if not isinstance(patch, dict):
            raise StateError("mode", patch, "an object")
        out = copy.deepcopy(base)
        checks = {"window_min": number(-VALUE_BOUND, VALUE_BOUND), "window_max": number(-VALUE_BOUND, VALUE_BOUND),
                  "attenuation": number(0.0, 1e6), "iso_value": number(-VALUE_BOUND, VALUE_BOUND),
                  "iso_colour": check_colour, "iso_opacity": number(0.0, 1.0)}
        for key, value in patch.items():
            name = f"mode.{key}"
            if key == "name":
                if value not in self.modes:
                    why = ("" if len(self.modes) > 1 else " (this scene: " + (
                        "a scene object is not loaded anew" if self.fixed else
                        "projections render one volume, and integration = \"segments\" composites") + ")")
                    if self.posed and value == "iso":
                        why = " (a posed volume takes no iso-surface: it is lit)"
                    raise StateError(name, value, "one of " + ", ".join(f'"{m}"' for m in self.modes) + why)
                out[key] = value
            elif key in checks:
                out[key] = checks[key](name, value)
            else:
                raise StateError(name, value, f"one of {sorted(['name', *checks])}")
        if not out["window_min"] < out["window_max"]:
            raise StateError("mode.window_max", out["window_max"],
                             f"a number above mode.window_min = {out['window_min']:g}")
        return out

    def validate_clip(self, patch, base: dict) -> dict:
        if not isinstance(patch, dict):
            raise StateError("clip", patch, "an object")
        out = copy.deepcopy(base)
        bound = 1000.0 * max(self.extent, 1e-3)
        for key, value in patch.items():
            name = f"clip.{key}"
            if key in ("crop_min", "crop_max"):
                if not (isinstance(value, list) and len(value) == 3 and all(
                        not isinstance(x, bool) and isinstance(x, (int, float)) and 0.0 <= x <= 1.0 for x in value)):
                    raise StateError(name, value, "three numbers in [0, 1] (the volume's own [0, 1]³)")
                out[key] = [float(x) for x in value]
            elif key == "plane":
                if not isinstance(value, bool):
                    raise StateError(name, value, "true or false")
                out[key] = value
            elif key in ("plane_point", "plane_normal"):
                out[key] = vector3(bound)(name, value)
            else:
                raise StateError(name, value, f"one of {sorted(base)}")
        if not all(a < b for a, b in zip(out["crop_min"], out["crop_max"])):
            changed = "crop_min" if "crop_min" in patch else "crop_max"
            other = "crop_max" if changed == "crop_min" else "crop_min"
            raise StateError(f"clip.{changed}", out[changed],
                             f"clip.crop_min < clip.crop_max on every axis (clip.{other} = {out[other]})")
        if not math.sqrt(sum(x * x for x in out["plane_normal"])) > 0.0:
            raise StateError("clip.plane_normal", out["plane_normal"], "a non-zero direction")
        # A scene object is not loaded anew: it keeps the cuts it has, and no others.
        if not self.crop_editable and crops(out):
            key = "crop_max" if "crop_max" in patch else "crop_min"
            raise StateError(f"clip.{key}", out[key], f"{list(FULL_BOX[key == 'crop_max'])}: this scene object's "
                                                      "raymarch has no crop box to edit")
        if not self.plane_editable and out["plane"]:
            raise StateError("clip.plane", True, "false: " + (
                "this scene's volume is posed (pose_rotation, pose_translation), which takes no clipping plane"
                if self.posed else "this scene object's raymarch has no clip_point_0 to edit"))
        return out

    # ------------------------------------------------------------------ the plugin

    def _cuts(self, point, normal) -> bool:
        """Whether the plane through ``point`` keeps less than every volume: the
        viewer's "off" plane lies beyond them (see :meth:`plane_written`)."""
        n = np.asarray(normal, np.float64)
        n = n / np.linalg.norm(n)
        return float(np.dot(np.asarray(self.center) - np.asarray(point), n)) < 0.75 * self.extent

    @staticmethod
    def plane_written(clip: dict) -> tuple[list[float], list[float]]:
        """Plane 0 as the viewer's scene holds it: the state's, or, while it is off,
        :func:`off_plane` with the state's normal."""
        if clip["plane"]:
            return clip["plane_point"], clip["plane_normal"]
        return off_plane(clip["plane_normal"]), clip["plane_normal"]

    def apply(self, state: dict) -> None:
        """Write the state's window, iso-surface and cuts into the integrator (what changed)."""
        mode, clip = state["mode"], state["clip"]
        last = self._applied or {"mode": {}, "clip": {}}
        p = self.params
        changed = False
        if self.loaded_mode != "composite":
            for key in ("window_min", "window_max", "attenuation", "iso_value", "iso_opacity"):
                if key in p and mode[key] != last["mode"].get(key):
                    p[key] = opaque(mi.Float(mode[key]))
                    changed = True
            if "iso_colour" in p and mode["iso_colour"] != last["mode"].get("iso_colour"):
                p["iso_colour"] = opaque(mi.Color3f(*mode["iso_colour"]))
                changed = True
        if self.has_crop:
            for key in ("crop_min", "crop_max"):
                if clip[key] != last["clip"].get(key):
                    p[key] = opaque(mi.Vector3f(*clip[key]))
                    changed = True
        if self.has_plane and clip != last["clip"]:
            point, normal = self.plane_written(clip)
            p["clip_point_0"] = opaque(mi.Point3f(*point))
            p["clip_normal_0"] = opaque(mi.Vector3f(*normal))
            changed = True
        if changed:
            self._applied = None        # until the update below succeeds
            p.update()                  # the integrator makes the values opaque
        self._applied = copy.deepcopy(state)

    def invalidate(self) -> None:
        self._applied = None

    def values(self) -> dict:
        """What the integrator holds now, read back from ``mi.traverse``."""
        p = self.params
        out = {"mode": self.integrator.mode}
        for key in MODE_PROPERTIES[1:]:
            if key in p:
                out[key] = floats32(p[key]) if key == "iso_colour" else _float(p[key])
        for key, name in zip(CUT_PROPERTIES, ("crop_min", "crop_max", "plane_point", "plane_normal")):
            if key in p:
                out[name] = floats32(p[key])
        return out

    def info(self) -> dict:
        """What the page needs to build its controls."""
        return {"modes": list(self.modes), "value_range": list(self.value_span), "data_range": list(self.data_span),
                "crop": self.crop_editable, "plane": self.plane_editable}

    # ------------------------------------------------------------------ the scene file

    def canonical(self, state: dict) -> dict:
        """``state`` with the values this adapter writes replaced by fixed ones (the
        mode kept): what the viewer's own copy of the scene is loaded with. The
        integrator's checks read its properties, and a literal read for the first
        time may compile a kernel; fixed values make a mode's reload the same every
        time, and :meth:`apply` then writes the state's values, opaque."""
        lo, hi = self.value_span
        return {"mode": {"name": state["mode"]["name"], "window_min": lo, "window_max": hi, "attenuation": 0.05,
                         "iso_value": 0.5 * (self.data_span[0] + self.data_span[1]), "iso_colour": [1.0, 1.0, 1.0],
                         "iso_opacity": 1.0},
                "clip": {"crop_min": list(FULL_BOX[0]), "crop_max": list(FULL_BOX[1]), "plane": False,
                         "plane_point": [0.0, 0.0, 0.0], "plane_normal": [1.0, 0.0, 0.0]}}

    def edit_xml(self, root, state: dict, viewer: bool) -> None:
        """Write the mode and the cuts into the scene document's ``raymarch``;
        ``viewer``: the viewer's own copy (always a crop box and plane 0, fixed values:
        :meth:`canonical`) rather than the saved scene (the state's values, only the
        cuts that cut)."""
        integrator = root.find("integrator")
        if viewer:
            state = self.canonical(state)
        mode, clip = state["mode"], state["clip"]
        remove_properties(integrator, MODE_PROPERTIES + CUT_PROPERTIES)
        if mode["name"] != "composite":
            set_property(integrator, "string", "mode", mode["name"])
            for key in ("window_min", "window_max", "attenuation"):
                set_property(integrator, "float", key, _num(mode[key]))
            set_property(integrator, "float", "iso_value", _num(mode["iso_value"]))
            set_property(integrator, "rgb", "iso_colour", _vec(mode["iso_colour"]))
            set_property(integrator, "float", "iso_opacity", _num(mode["iso_opacity"]))
        if viewer or crops(clip):
            set_property(integrator, "vector", "crop_min", _vec(clip["crop_min"]))
            set_property(integrator, "vector", "crop_max", _vec(clip["crop_max"]))
        if (viewer and self.plane_editable) or clip["plane"]:
            point, normal = self.plane_written(clip)
            set_property(integrator, "point", "clip_point_0", _vec(point))
            set_property(integrator, "vector", "clip_normal_0", _vec(normal))
