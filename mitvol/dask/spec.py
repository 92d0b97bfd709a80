"""Batch specs for ``mitvol render-many``: a JSON or TOML file (chosen by its extension)
that lists frames to render. Pure Python: reading a spec imports neither Dask nor Mitsuba.

A spec (TOML shown; the same keys in JSON)::

    scene = "scenes/tf_three_colour.xml"     # relative to the spec file
    defines = { res = 64 }                   # -D values for every job
    params = { "integrator.step_size" = 0.01 }   # mi.traverse overrides for every job
    spp = 1
    seed = 0
    format = "png"                           # exr (default), png, jpg, hdr, pfm

    [[jobs]]
    name = "front"                           # output: DIR/front.png
    camera = { origin = [0, -4, 0], target = [0, 0, 0], up = [0, 0, 1], fov = 35 }
    params = { "head.interior_medium.transfer_function.mid_position" = 0.4 }

    [turntable]                              # frames turntable_0000 ... of the scene's own camera
    frames = 36                              # (--turntable N sets or overrides it)
    axis = [0, 0, 1]                         # the rotation axis, through center
    center = [0, 0, 0]
    degrees = 360                            # frame i is at degrees * i / frames
    video = "turntable.mp4"                  # .mp4 or .gif, written once every frame exists
    fps = 24

    [path]                                   # a camera path: look-at keys, linearly interpolated
    name = "flight"
    frames = 48
    keys = [ { origin = [3, 0, 1], target = [0, 0, 0], up = [0, 0, 1] },
             { origin = [0, 3, 1], target = [0, 0, 0], up = [0, 0, 1] } ]
    video = "flight.gif"

A job's ``camera`` is one of: a look-at (``origin``, ``target``, ``up``), a ``to_world``
4×4 matrix, or an ``orbit`` (degrees about ``axis`` through ``center``) of the scene's own
camera; ``fov`` (degrees, the sensor's ``x_fov``) may go with any. Without a camera a job
renders from the scene's own. ``scene``, ``defines``, ``params``, ``spp`` and ``seed`` of a
job (or of ``turntable``/``path``) override the spec's. Unknown keys, wrong types, duplicate
output names and unsafe names are refused, one line naming the spec and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re

import numpy as np

FORMATS = ("exr", "png", "jpg", "jpeg", "hdr", "pfm")
VIDEO_EXTENSIONS = (".mp4", ".gif")

SPEC_KEYS = ("scene", "defines", "params", "spp", "seed", "format", "jobs", "turntable", "path")
JOB_KEYS = ("name", "scene", "defines", "params", "camera", "spp", "seed")
COMMON_KEYS = ("scene", "defines", "params", "spp", "seed")
TURNTABLE_KEYS = COMMON_KEYS + ("name", "frames", "axis", "center", "degrees", "video", "fps")
PATH_KEYS = COMMON_KEYS + ("name", "frames", "keys", "video", "fps")
CAMERA_KEYS = ("origin", "target", "up", "to_world", "orbit", "axis", "center", "fov")

#: A frame's name: a file name stem without folders or surprises.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,200}$")


def _freeze(value):
    """JSON/TOML values made hashable and picklable (lists to tuples)."""
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((str(k), _freeze(v)) for k, v in value.items()))
    return value


@dataclasses.dataclass(frozen=True)
class Camera:
    """Where a job looks from: ``kind`` is ``look_at`` (``origin``, ``target``, ``up``),
    ``to_world`` (a 4×4 matrix) or ``orbit`` (``degrees`` about ``axis`` through
    ``center``, applied to the scene's own camera); ``fov`` in degrees or None."""

    kind: str
    origin: tuple = ()
    target: tuple = ()
    up: tuple = ()
    to_world: tuple = ()
    degrees: float = 0.0
    axis: tuple = (0.0, 0.0, 1.0)
    center: tuple = (0.0, 0.0, 0.0)
    fov: float | None = None

    def matrix(self, original: np.ndarray) -> np.ndarray:
        """The sensor's ``to_world`` (float64 4×4), given the scene's own ``original``."""
        if self.kind == "to_world":
            return np.array(self.to_world, np.float64)
        if self.kind == "orbit":
            return orbit_matrix(self.degrees, self.axis, self.center) @ np.asarray(original, np.float64)
        return look_at_matrix(self.origin, self.target, self.up)


def look_at_matrix(origin, target, up) -> np.ndarray:
    """Mitsuba's ``look_at`` (as ``<lookat>`` in a scene file) in float64: the camera
    looks along +z of its frame, x is ``up × forward``."""
    o, t, u = (np.asarray(v, np.float64) for v in (origin, target, up))
    d = (t - o) / np.linalg.norm(t - o)
    left = np.cross(u, d)
    left /= np.linalg.norm(left)
    new_up = np.cross(d, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, o
    return m


def orbit_matrix(degrees, axis, center) -> np.ndarray:
    """The rotation by ``degrees`` about ``axis`` through ``center`` (float64 4×4)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    θ = math.radians(float(degrees))
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    r = np.eye(3) + math.sin(θ) * k + (1.0 - math.cos(θ)) * (k @ k)
    c = np.asarray(center, np.float64)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = c - r @ c
    return m


@dataclasses.dataclass(frozen=True)
class Job:
    """One frame: ``scene`` (an absolute path) loaded with ``defines``, the ``params``
    overrides (``mi.traverse`` key, value) applied, rendered from ``camera`` (None: the
    scene's own) at ``spp`` (None: the scene's) and ``seed``, written as ``output``."""

    name: str
    scene: str
    defines: tuple = ()
    params: tuple = ()
    camera: Camera | None = None
    spp: int | None = None
    seed: int = 0
    format: str = "exr"

    @property
    def output(self) -> str:
        return f"{self.name}.{self.format}"

    @property
    def scene_key(self) -> tuple:
        """What a worker keeps one loaded scene for."""
        return (self.scene, self.defines)


@dataclasses.dataclass(frozen=True)
class Video:
    """A movie of ``frames`` (output names, in order) at ``fps``, written as ``path``."""

    path: str
    frames: tuple
    fps: float = 24.0


@dataclasses.dataclass
class Batch:
    jobs: list
    videos: list


# ----------------------------------------------------------------- reading


def read_spec_file(path) -> dict:
    """A spec file's contents: ``.json`` through json, ``.toml`` through tomllib."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".json", ".toml"):
        raise ValueError(f"spec {path!r} has the extension {ext or '(none)'!r}: expected .json or .toml")
    if not os.path.isfile(path):
        raise ValueError(f"spec {path!r} does not exist: expected a JSON or TOML batch spec")
    try:
        if ext == ".json":
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        else:
            try:
                import tomllib
            except ImportError:         # Python 3.10
                raise ValueError(f"spec {path!r}: TOML needs Python 3.11 or later (tomllib): "
                                 "write the spec as .json") from None
            with open(path, "rb") as f:
                data = tomllib.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"spec {path}: not valid JSON: {' '.join(str(e).split())}") from None
    except ValueError as e:
        if str(e).startswith("spec "):
            raise
        raise ValueError(f"spec {path}: not valid TOML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict):
        raise ValueError(f"spec {path}: the top level is a {type(data).__name__}: expected an object of "
                         f"{', '.join(SPEC_KEYS)}")
    return data


def load_spec(path, turntable: int | None = None) -> Batch:
    """The jobs and videos of the spec file at ``path``; ``turntable`` (``--turntable N``)
    sets the number of turntable frames, adding a turntable where the spec has none."""
    path = os.fspath(path)
    return parse_spec(read_spec_file(path), os.path.dirname(os.path.abspath(path)), path, turntable)


class _Checker:
    def __init__(self, where: str, base: str):
        self.where = where
        self.base = base

    def fail(self, field: str, value, expected: str):
        raise ValueError(f"spec {self.where}: {field} = {_show(value)} is invalid: expected {expected}")

    def keys(self, field: str, obj, allowed):
        if not isinstance(obj, dict):
            self.fail(field, obj, "an object (a table in TOML)")
        unknown = [k for k in obj if k not in allowed]
        if unknown:
            raise ValueError(f"spec {self.where}: {field} has the unknown key {unknown[0]!r}: expected "
                             f"one of {', '.join(allowed)}")

    def number(self, field, value, low=-math.inf, high=math.inf, integer=False, low_open=False):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if ok and integer:
            ok = float(value) == int(value)
        if ok:
            ok = (value > low if low_open else value >= low) and value <= high
        if not ok:
            kind = "an integer" if integer else "a finite number"
            bounds = []
            if low > -math.inf:
                bounds.append(f"{'>' if low_open else '>='} {low:g}")
            if high < math.inf:
                bounds.append(f"<= {high:g}")
            self.fail(field, value, kind + (" " + " and ".join(bounds) if bounds else ""))
        return int(value) if integer else float(value)

    def vector(self, field, value, n=3, nonzero=False):
        if not (isinstance(value, (list, tuple)) and len(value) == n):
            self.fail(field, value, f"{n} numbers")
        out = tuple(self.number(f"{field}[{i}]", v) for i, v in enumerate(value))
        if nonzero and not any(out):
            self.fail(field, value, f"{n} numbers, not all zero")
        return out

    def scene(self, field, value):
        if not isinstance(value, str) or not value:
            self.fail(field, value, "the path of a Mitsuba XML scene file")
        full = value if os.path.isabs(value) else os.path.join(self.base, value)
        full = os.path.normpath(full)
        if not os.path.isfile(full):
            self.fail(field, value, f"an existing Mitsuba XML scene file ({full} does not exist)")
        return full

    def defines(self, field, value):
        if not isinstance(value, dict):
            self.fail(field, value, "an object of scene parameters (key = value)")
        out = {}
        for k, v in value.items():
            if isinstance(v, bool):
                v = "true" if v else "false"
            elif isinstance(v, (int, float)):
                v = repr(v) if isinstance(v, float) else str(v)
            elif not isinstance(v, str):
                self.fail(f"{field}.{k}", v, "a string or a number (a $KEY of the scene file)")
            out[str(k)] = v
        return out

    def params(self, field, value):
        if not isinstance(value, dict):
            self.fail(field, value, "an object of mi.traverse keys and values")
        for k, v in value.items():
            if not _json_value(v):
                self.fail(f"{field}.{k}", v, "a number, a boolean or a list of numbers")
        return dict(value)

    def name(self, field, value):
        if not isinstance(value, str) or not _NAME.match(value):
            self.fail(field, value, "a file name stem of letters, digits, '.', '_' and '-' "
                                    "(no folders), starting with a letter or digit")
        return value

    def camera(self, field, value) -> Camera:
        self.keys(field, value, CAMERA_KEYS)
        fov = None if "fov" not in value else self.number(f"{field}.fov", value["fov"], 0.0, 180.0,
                                                           low_open=True)
        look = [k for k in ("origin", "target", "up") if k in value]
        kinds = [k for k, present in (("look_at", bool(look)), ("to_world", "to_world" in value),
                                      ("orbit", "orbit" in value)) if present]
        if len(kinds) != 1:
            self.fail(field, value, "one of a look-at (origin, target, up), a to_world 4×4 matrix or an "
                                    "orbit (degrees, with axis and center)")
        kind = kinds[0]
        if kind != "orbit":
            for k in ("axis", "center"):
                if k in value:
                    raise ValueError(f"spec {self.where}: {field}.{k} goes with an orbit: expected it "
                                     "with orbit = DEGREES only")
        if kind == "look_at":
            if len(look) != 3:
                missing = [k for k in ("origin", "target", "up") if k not in value]
                raise ValueError(f"spec {self.where}: {field} is a look-at without {', '.join(missing)}: "
                                 "expected origin, target and up")
            o, t, u = (self.vector(f"{field}.{k}", value[k]) for k in ("origin", "target", "up"))
            check_look_at(self, field, o, t, u)
            return Camera("look_at", origin=o, target=t, up=u, fov=fov)
        if kind == "to_world":
            m = value["to_world"]
            if not (isinstance(m, (list, tuple)) and len(m) == 4 and all(isinstance(r, (list, tuple)) and len(r) == 4
                                                                        for r in m)):
                self.fail(f"{field}.to_world", m, "a 4×4 matrix (four rows of four numbers)")
            rows = tuple(tuple(self.number(f"{field}.to_world[{i}][{j}]", x) for j, x in enumerate(r))
                         for i, r in enumerate(m))
            a = np.array(rows)
            if not (np.allclose(a[3], [0, 0, 0, 1]) and abs(np.linalg.det(a[:3, :3])) > 1e-12):
                self.fail(f"{field}.to_world", m, "an invertible affine matrix (last row 0, 0, 0, 1)")
            return Camera("to_world", to_world=rows, fov=fov)
        degrees = self.number(f"{field}.orbit", value["orbit"])
        axis = self.vector(f"{field}.axis", value.get("axis", (0.0, 0.0, 1.0)), nonzero=True)
        center = self.vector(f"{field}.center", value.get("center", (0.0, 0.0, 0.0)))
        return Camera("orbit", degrees=degrees, axis=axis, center=center, fov=fov)


def check_look_at(checker, field, o, t, u):
    d = np.subtract(t, o)
    if not np.linalg.norm(d) > 0:
        checker.fail(f"{field}.target", list(t), "a point other than the origin")
    if not np.linalg.norm(np.cross(u, d / np.linalg.norm(d))) > 1e-6 * max(np.linalg.norm(u), 1e-30):
        checker.fail(f"{field}.up", list(u), "a direction not parallel to target - origin")


def _json_value(v) -> bool:
    if isinstance(v, bool) or (isinstance(v, (int, float)) and math.isfinite(v)):
        return True
    if isinstance(v, (list, tuple)):
        return len(v) > 0 and all(_json_value(x) for x in v)
    return False


def _show(value) -> str:
    text = json.dumps(value) if _jsonable(value) else repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _jsonable(value) -> bool:
    try:
        json.dumps(value)
        return True
    except (TypeError, ValueError):
        return False


def parse_spec(data: dict, base: str, where: str = "<spec>", turntable: int | None = None) -> Batch:
    """:func:`load_spec` on an already read ``data``; relative paths from ``base``."""
    c = _Checker(where, base)
    c.keys("the spec", data, SPEC_KEYS)
    fmt = data.get("format", "exr")
    if not isinstance(fmt, str) or fmt.lower().lstrip(".") not in FORMATS:
        c.fail("format", fmt, f"one of {', '.join(FORMATS)}")
    fmt = fmt.lower().lstrip(".")
    top = {
        "scene": c.scene("scene", data["scene"]) if "scene" in data else None,
        "defines": c.defines("defines", data.get("defines", {})),
        "params": c.params("params", data.get("params", {})),
        "spp": None if data.get("spp") is None else c.number("spp", data["spp"], 1, 2 ** 32 - 1, integer=True),
        "seed": c.number("seed", data.get("seed", 0), 0, 2 ** 32 - 1, integer=True),
    }

    def job(field, entry, name, camera):
        scene = c.scene(f"{field}.scene", entry["scene"]) if "scene" in entry else top["scene"]
        if scene is None:
            raise ValueError(f"spec {where}: {field} has no scene: expected scene = PATH in it or at the top")
        defines = {**top["defines"], **c.defines(f"{field}.defines", entry.get("defines", {}))}
        params = {**top["params"], **c.params(f"{field}.params", entry.get("params", {}))}
        spp = (c.number(f"{field}.spp", entry["spp"], 1, 2 ** 32 - 1, integer=True)
               if entry.get("spp") is not None else top["spp"])
        seed = (c.number(f"{field}.seed", entry["seed"], 0, 2 ** 32 - 1, integer=True)
                if "seed" in entry else top["seed"])
        return Job(name, scene, _freeze(defines), _freeze(params), camera, spp, seed, fmt)

    jobs, videos = [], []
    entries = data.get("jobs", [])
    if not isinstance(entries, list):
        c.fail("jobs", entries, "a list of jobs ([[jobs]] tables in TOML)")
    for i, entry in enumerate(entries):
        field = f"jobs[{i}]"
        c.keys(field, entry, JOB_KEYS)
        name = c.name(f"{field}.name", entry.get("name", f"job_{i:04d}"))
        camera = c.camera(f"{field}.camera", entry["camera"]) if "camera" in entry else None
        jobs.append(job(field, entry, name, camera))

    table = data.get("turntable")
    if turntable is not None:
        c.number("--turntable", turntable, 1, 100_000, integer=True)
        table = dict(table or {}, frames=turntable)
    if table is not None:
        c.keys("turntable", table, TURNTABLE_KEYS)
        if "frames" not in table:
            raise ValueError(f"spec {where}: turntable has no frames: expected frames = N (or --turntable N)")
        n = c.number("turntable.frames", table["frames"], 1, 100_000, integer=True)
        name = c.name("turntable.name", table.get("name", "turntable"))
        degrees = c.number("turntable.degrees", table.get("degrees", 360.0))
        axis = c.vector("turntable.axis", table.get("axis", (0.0, 0.0, 1.0)), nonzero=True)
        center = c.vector("turntable.center", table.get("center", (0.0, 0.0, 0.0)))
        frames = [job("turntable", table, f"{name}_{i:04d}",
                      Camera("orbit", degrees=degrees * i / n, axis=axis, center=center)) for i in range(n)]
        jobs.extend(frames)
        videos.extend(_video(c, "turntable", table, frames))

    table = data.get("path")
    if table is not None:
        c.keys("path", table, PATH_KEYS)
        n = c.number("path.frames", table.get("frames"), 2, 100_000, integer=True)
        name = c.name("path.name", table.get("name", "path"))
        keys = table.get("keys")
        if not isinstance(keys, list) or len(keys) < 2:
            c.fail("path.keys", keys, "a list of at least two look-at cameras (origin, target, up)")
        cams = [c.camera(f"path.keys[{i}]", k) for i, k in enumerate(keys)]
        if any(cam.kind != "look_at" for cam in cams):
            c.fail("path.keys", keys, "look-at cameras (origin, target, up) only")
        frames = [job("path", table, f"{name}_{i:04d}", _interpolate(c, cams, i / (n - 1))) for i in range(n)]
        jobs.extend(frames)
        videos.extend(_video(c, "path", table, frames))

    if not jobs:
        raise ValueError(f"spec {where}: no frames: expected jobs, a turntable or a path")
    seen = {}
    for j in jobs:
        if j.output in seen:
            raise ValueError(f"spec {where}: two frames are named {j.name!r}: expected unique names "
                             "(each names its output file)")
        seen[j.output] = j
    return Batch(jobs, videos)


def _video(c: _Checker, field: str, table: dict, frames: list) -> list:
    if "video" not in table:
        if "fps" in table:
            raise ValueError(f"spec {c.where}: {field}.fps goes with a video: expected video = NAME.mp4|.gif")
        return []
    video = table["video"]
    if not (isinstance(video, str) and os.path.splitext(video)[1].lower() in VIDEO_EXTENSIONS
            and _NAME.match(video)):
        c.fail(f"{field}.video", video, "a file name ending in .mp4 or .gif (no folders)")
    fps = c.number(f"{field}.fps", table.get("fps", 24), 0.0, 1000.0, low_open=True)
    return [Video(video, tuple(f.output for f in frames), fps)]


def _interpolate(c: _Checker, cams: list, s: float) -> Camera:
    """The camera at ``s`` ∈ [0, 1] along piecewise-linear look-at keys."""
    x = s * (len(cams) - 1)
    i = min(int(math.floor(x)), len(cams) - 2)
    f = x - i
    a, b = cams[i], cams[i + 1]

    def lerp(p, q):
        return tuple(float((1.0 - f) * u + f * v) for u, v in zip(p, q))
    fov = None
    if a.fov is not None or b.fov is not None:
        fa = a.fov if a.fov is not None else b.fov
        fb = b.fov if b.fov is not None else a.fov
        fov = (1.0 - f) * fa + f * fb
    o, t, u = lerp(a.origin, b.origin), lerp(a.target, b.target), lerp(a.up, b.up)
    check_look_at(c, f"path at {s:.4g}", o, t, u)
    return Camera("look_at", origin=o, target=t, up=u, fov=fov)
