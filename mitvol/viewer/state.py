"""The viewer's state: what the user set, validated, and kept in a file beside the scene.

A state is plain JSON::

    {"camera":   {"origin": [x, y, z], "target": [x, y, z], "up": [x, y, z], "fov": 35.0},
     "render":   {"width": 512, "height": 512, "spp": 4, "step_size": 0.004, "jitter": true,
                  "tolerance": 0.001},   # raymarch scenes: null = off (the step and jitter apply)
     "transfer": {...}}           # only for scenes with a classified medium

The page sends a whole state (or part of one, merged onto the current state) with
every render request. Everything that arrives over the wire goes through
:meth:`Schema.validate`; a bad value is refused with a :class:`StateError` that names
the parameter, the value and what was expected, and changes nothing.
"""

from __future__ import annotations

import copy
import json
import math
import os
import reprlib
import warnings

from .scenexml import write_text_atomic

STATE_VERSION = 1


class StateError(ValueError):
    """A value that the viewer refuses: ``str(e)`` is meant for the user."""

    def __init__(self, name: str, value, expected: str):
        super().__init__(f"{name} = {shown_value(value)} is invalid: expected {expected}")
        self.name = name


def shown_value(value, limit: int = 80) -> str:
    """``value`` for a one-line message: as JSON where it is JSON, at most ``limit``
    characters (a value may be a megabyte of nesting)."""
    try:
        shown = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        shown = reprlib.repr(value)
    if len(shown) > limit:
        shown = shown[:limit - 3] + "..."
    return shown


# ---------------------------------------------------------------------- field checks
# Each takes (name, value) and returns the normalised value or raises StateError.

def number(lo: float, hi: float, *, open_lo: bool = False):
    def check(name, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or value > hi or value < lo or (open_lo and value == lo):
            raise StateError(name, value, f"a number in {'(' if open_lo else '['}{lo:g}, {hi:g}]")
        return float(value)
    return check


def integer(lo: int, hi: int):
    def check(name, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or value != int(value) or not lo <= value <= hi:
            raise StateError(name, value, f"an integer in [{lo}, {hi}]")
        return int(value)
    return check


def fraction(name, value):
    """A number strictly between 0 and 1 (a tolerance: raymarch refuses what it cannot
    reach, by name)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0.0 < value < 1.0:
        raise StateError(name, value, "a number in (0, 1)")
    return float(value)


def fraction_or_off(name, value):
    """A tolerance, or null: off (a scene file's raymarch may have it switched)."""
    if value is None:
        return None
    try:
        return fraction(name, value)
    except StateError:
        raise StateError(name, value, "a number in (0, 1), or null (off)") from None


def boolean(name, value):
    if not isinstance(value, bool):
        raise StateError(name, value, "true or false")
    return value


def vector3(bound: float):
    def check(name, value):
        if not (isinstance(value, list) and len(value) == 3
                and all(not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)
                        and abs(x) <= bound for x in value)):
            raise StateError(name, value, f"three numbers, each within ±{bound:g}")
        return [float(x) for x in value]
    return check


def shortest_float32(x) -> float:
    """``x`` as float32, written with the fewest digits that read back as the same
    float32: a plugin's 0.1f reads 0.10000000149011612 as a double, and shows as 0.1."""
    import numpy as np
    return float(np.format_float_positional(np.float32(x), unique=True))


# ---------------------------------------------------------------------- the schema

class Schema:
    """The fields of a state and their ranges, some of which depend on the scene.

    ``extent``: the diagonal of the scene's volumes (bounds the step size and the
    camera's coordinates); ``sections``: extra top-level sections, each a callable
    ``(patch, base) -> value`` that validates its own part (the transfer function);
    ``tolerance``: the state holds raymarch's tolerance (``render.tolerance``), which
    chooses the step; ``switchable``: it may be null too (off: the state's step and
    jitter apply), for a raymarch scene the viewer can load anew either way.
    """

    #: Largest image side and pixel count the server renders: a "huge image size"
    #: over the wire must not make the server allocate gigabytes.
    MAX_SIDE = 2048
    MAX_PIXELS = 2048 * 2048
    MAX_SPP = 256

    def __init__(self, extent: float, sections: dict | None = None, tolerance: bool = False,
                 switchable: bool = False):
        self.extent = float(extent)
        # Steps: at most 10 000 per diagonal (a smaller step would stall the server
        # for minutes per frame), at least one.
        self.step_range = (self.extent / 10000.0, self.extent)
        bound = 1000.0 * max(self.extent, 1e-3)
        self.fields = {
            "camera": {"origin": vector3(bound), "target": vector3(bound), "up": vector3(bound),
                       "fov": number(1.0, 170.0)},
            "render": {"width": integer(8, self.MAX_SIDE), "height": integer(8, self.MAX_SIDE),
                       "spp": integer(1, self.MAX_SPP),
                       "step_size": number(*self.step_range), "jitter": boolean},
        }
        if tolerance:
            self.fields["render"]["tolerance"] = fraction_or_off if switchable else fraction
        self.sections = dict(sections or {})

    def limits(self) -> dict:
        """What the page needs to build its inputs."""
        return {"max_side": self.MAX_SIDE, "max_pixels": self.MAX_PIXELS, "max_spp": self.MAX_SPP,
                "step_size": list(self.step_range)}

    def validate(self, patch, base: dict) -> dict:
        """``patch`` (a whole state or part of one) merged onto ``base`` and checked.

        Returns a new state; ``base`` is not modified."""
        if not isinstance(patch, dict):
            raise StateError("state", patch, "an object")
        out = copy.deepcopy(base)
        for section, value in patch.items():
            if section in self.sections:
                out[section] = self.sections[section](value, base.get(section))
                continue
            if section not in self.fields:
                raise StateError(section, value, f"one of the sections {sorted([*self.fields, *self.sections])}")
            if not isinstance(value, dict):
                raise StateError(section, value, "an object")
            checks = self.fields[section]
            for key, v in value.items():
                if key not in checks:
                    raise StateError(f"{section}.{key}", v, f"one of {sorted(checks)}")
                out[section][key] = checks[key](f"{section}.{key}", v)
        self._check_whole(out)
        return out

    def _check_whole(self, s: dict) -> None:
        cam, r = s["camera"], s["render"]
        d = [t - o for t, o in zip(cam["target"], cam["origin"])]
        n = math.sqrt(sum(x * x for x in d))
        if not n > 1e-6 * self.extent:
            raise StateError("camera.target", cam["target"], "a point away from camera.origin")
        up = cam["up"]
        nu = math.sqrt(sum(x * x for x in up))
        cross = [d[1] * up[2] - d[2] * up[1], d[2] * up[0] - d[0] * up[2], d[0] * up[1] - d[1] * up[0]]
        if not nu > 0 or math.sqrt(sum(x * x for x in cross)) <= 1e-6 * n * nu:
            raise StateError("camera.up", up, "a direction not parallel to the view direction")
        if r["width"] * r["height"] > self.MAX_PIXELS:
            raise StateError("render.width × render.height", r["width"] * r["height"],
                             f"at most {self.MAX_PIXELS} pixels")


# ---------------------------------------------------------------------- persistence

def default_state_path(scene_path: str) -> str:
    """``scenes/box.xml`` → ``scenes/box.view.json``."""
    stem, _ = os.path.splitext(os.path.abspath(scene_path))
    return stem + ".view.json"


class StateFile:
    """The state kept beside the scene, so that a server restart resumes where the
    user left off. Written atomically; a file that no longer fits the scene (edited
    by hand, or the scene changed) is ignored with a warning, never fatal.

    Keeping the state is a convenience: a file that cannot be written (a read-only
    folder, a folder in its place) never fails a render or a stop. The first failure
    is warned about, ``error`` says what failed until a write succeeds again."""

    def __init__(self, path: str | None):
        self.path = path
        #: Why the last write failed, or None.
        self.error: str | None = None

    def load(self, schema: Schema, default: dict) -> dict:
        if self.path is None or not os.path.exists(self.path):
            return copy.deepcopy(default)
        try:
            with open(self.path, encoding="utf-8") as f:
                data = json.load(f)
            if data.get("version") != STATE_VERSION:
                raise StateError("version", data.get("version"), str(STATE_VERSION))
            return schema.validate(data["state"], default)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            warnings.warn(f"mitvol view: ignoring the saved state {self.path}: {e}")
            return copy.deepcopy(default)

    def save(self, state: dict) -> bool:
        """Write ``state``; False (and a warning the first time) if it cannot be written."""
        if self.path is None:
            return True
        try:
            write_text_atomic(self.path, json.dumps({"version": STATE_VERSION, "state": state}, indent=1) + "\n")
        except OSError as e:
            first = self.error is None
            self.error = f"state file {self.path} is not written: {e.strerror or e}"
            if first:
                # Once, not per render: the page renders on every change.
                warnings.warn(f"mitvol view: {self.error}; what you set is not kept once the viewer stops",
                              stacklevel=2)
            return False
        self.error = None
        return True
