"""Random volume scenes for the differential fuzz test (tests/test_fuzz.py), and the
float64 model of the march that sizes its tolerance.

A :class:`Case` holds what Hypothesis draws (grid size, data kind and seed,
non-finite voxels, the box's ``to_world``, the transfer function, the camera); the
functions here turn it into a Mitsuba scene and into the matching float64 objects
of :mod:`mitvol.reference`, and compute, in float64 at the sample positions
documented in docs/raymarch.md, the midpoint scheme the marcher implements
(:func:`midpoint_march`) with a bound of what float32 can change in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from mitvol import reference as R

ST = mi.ScalarTransform4f

#: Film side: one size for every example, so that it compiles no new kernels.
FILM = 16
#: float32 unit round-off.
EPS32 = 2.0 ** -24
#: The fine step, in voxels (the smallest voxel extent of the box).
STEP_VOXELS = 1.0 / 8.0
#: At most this many steps along the box's diagonal (very flat boxes would take more).
MAX_DIAGONAL_STEPS = 3000


# ---------------------------------------------------------------------- what is drawn

@dataclass(frozen=True)
class Box:
    """``to_world = translate · rotate(axis, angle) · shear · scale(size·stretch)``."""

    axis: tuple[float, float, float]          # any length: normalised here, not by Mitsuba
    angle: float                              # degrees
    shear: tuple[float, float, float]         # xy, xz, yz entries of an upper unit triangle
    stretch: tuple[float, float, float]       # per-axis factors of the size
    size: float                               # 1e-3, ~1 or 1e3
    offset: tuple[float, float, float]        # direction of the translation (any length)
    distance: float                           # |translation| in units of the size (or absolute, far)
    far: bool                                 # translation 1e3 (absolute), for boxes not tiny


@dataclass(frozen=True)
class Camera:
    kind: str                                 # "outside", "inside", "face"
    position: tuple[float, float, float]      # outside: a direction; inside/face: local point
    direction: tuple[float, float, float]     # look direction, local (inside/face) or target offset
    axis: int                                 # face: which face plane
    sign: float                               # face: +1 or -1
    look: str                                 # face: "in", "out", "along", "any"
    distance: float                           # outside: in box radii
    fov: float
    up: tuple[float, float, float]


@dataclass(frozen=True)
class Transfer:
    opacity_x: tuple[float, ...]
    opacity_y: tuple[float, ...]
    colour_x: tuple[float, ...]
    colour_y: tuple[tuple[float, float, float], ...]
    kind: str


@dataclass(frozen=True)
class Case:
    medium: str                               # "classified" or "heterogeneous"
    shape: tuple[int, int, int]               # (nz, ny, nx), Mitsuba's tensor order
    data: str                                 # data kind, see make_data
    seed: int
    nonfinite: tuple[str, ...]                # one entry per bad voxel: "nan", "inf", "-inf"
    box: Box
    camera: Camera
    tf: Transfer | None                       # classified only
    value_map: tuple[float, float]            # classified: intensity = offset + span·data
    value_range: tuple[float, float] | None   # classified: explicit range as fractions of the span
    optical_depth: float                      # typical optical depth across the box
    background: tuple[float, float, float]
    threshold: float                          # opacity_threshold


# ---------------------------------------------------------------------- geometry

def rotation(axis, angle_deg) -> np.ndarray:
    """A true rotation about ``axis`` (normalised here: Mitsuba's rotate() does not)."""
    a = np.asarray(axis, np.float64)
    n = np.linalg.norm(a)
    a = np.array([0.0, 0.0, 1.0]) if not n > 1e-9 else a / n
    th = math.radians(angle_deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K
    return m


def box_matrix(box: Box) -> np.ndarray:
    """The box's ``to_world`` as Mitsuba holds it (rounded to float32)."""
    shear = np.eye(4)
    shear[0, 1], shear[0, 2], shear[1, 2] = box.shear
    scale = np.diag([*(box.size * np.asarray(box.stretch)), 1.0])
    off = np.asarray(box.offset, np.float64)
    n = np.linalg.norm(off)
    off = off / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    length = 1e3 if box.far else box.distance * box.size
    m = R.translate(length * off) @ rotation(box.axis, box.angle) @ shear @ scale
    return np.array(ST(m).matrix, np.float64)


UNIT_TO_CUBE = R.translate(-1.0) @ R.scale(2.0)      # the grid's [0, 1]³ onto the cube's [-1, 1]³


def grid_matrix(box32: np.ndarray) -> np.ndarray:
    """The grid's ``to_world`` (filling the box), rounded to float32 as Mitsuba holds it."""
    return np.array(ST(box32 @ UNIT_TO_CUBE).matrix, np.float64)


def edge_lengths(box32):
    return 2.0 * np.linalg.norm(box32[:3, :3], axis=0)


def step_size(box32, shape) -> float:
    """The fine step: 1/8 of the smallest voxel extent, at most MAX_DIAGONAL_STEPS steps
    along the box diagonal."""
    extent = edge_lengths(box32)
    res = np.array(shape[::-1], np.float64)             # (nx, ny, nz)
    diagonal = float(np.linalg.norm(extent))
    return max(STEP_VOXELS * float(np.min(extent / res)), diagonal / MAX_DIAGONAL_STEPS)


def camera_matrix(cam: Camera, box32):
    """``(origin, target, up)`` in world coordinates (float64; look_at rounds them)."""
    A, t = box32[:3, :3], box32[:3, 3]
    corners = np.array(list(np.ndindex(2, 2, 2)), np.float64) * 2 - 1
    radius = float(np.linalg.norm(corners @ A.T, axis=1).max())

    def unit(v, fallback):
        v = np.asarray(v, np.float64)
        n = np.linalg.norm(v)
        return v / n if n > 1e-6 else np.asarray(fallback, np.float64)

    if cam.kind == "outside":
        origin = t + cam.distance * radius * unit(cam.position, [1.0, 0.3, 0.2])
        target = t + A @ (0.5 * np.asarray(cam.direction))
    else:
        local = np.asarray(cam.position, np.float64).copy()
        look = unit(cam.direction, [0.3, -0.2, 1.0])
        if cam.kind == "face":
            local[cam.axis] = cam.sign                  # exactly on the face plane
            normal = np.zeros(3)
            normal[cam.axis] = cam.sign                 # outward
            tangent = look - (look @ normal) * normal
            if cam.look == "in":
                look = -normal + 0.8 * tangent
            elif cam.look == "out":
                look = normal + 0.8 * tangent
            elif cam.look == "along":
                look = unit(tangent, np.roll(normal, 1))
        origin = A @ local + t
        target = A @ (local + unit(look, [0.3, -0.2, 1.0])) + t
    forward = unit(target - origin, [1.0, 0.0, 0.0])
    up = unit(cam.up, [0.0, 0.0, 1.0])
    if np.linalg.norm(np.cross(up, forward)) < 0.1:
        up = unit(np.cross(forward, [0.3, 0.9, 0.1]), [0.0, 1.0, 0.0])
    return origin, target, up, radius


# ---------------------------------------------------------------------- data

def make_data(case: Case) -> np.ndarray:
    """Grid values in [0, 1] (float32, (nz, ny, nx)) of the case's kind, with its
    non-finite voxels."""
    rng = np.random.default_rng(case.seed)
    shape = case.shape
    axes = [(np.arange(n) + 0.5) / n * 2 - 1 for n in shape]
    Z, Y, X = np.meshgrid(*axes, indexing="ij")
    kind = case.data
    if kind == "noise":
        d = rng.uniform(0.0, 1.0, shape)
    elif kind == "sparse noise":
        d = rng.uniform(0.0, 1.0, shape)
        d = np.where(d > 0.85, d, 0.0)
    elif kind == "voxels":
        d = np.zeros(shape)
        count = int(rng.integers(1, 12))
        d[tuple(rng.integers(0, n, count) for n in shape)] = rng.uniform(0.3, 1.0, count)
    elif kind == "blobs":
        d = np.zeros(shape)
        for _ in range(int(rng.integers(1, 5))):
            c, r = rng.uniform(-0.8, 0.8, 3), rng.uniform(0.1, 0.45)
            r2 = ((X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2) / (r * r)
            d = np.maximum(d, np.where(r2 < 1.0, rng.uniform(0.3, 1.0) * (1.0 - r2), 0.0))
    elif kind == "sheet":
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d = np.where(np.abs(n[0] * X + n[1] * Y + n[2] * Z - rng.uniform(-0.5, 0.5))
                     < 1.0 / max(shape), 1.0, 0.0)
    elif kind == "shell":
        r = np.sqrt(X ** 2 + Y ** 2 + Z ** 2)
        d = np.where(np.abs(r - 0.7) < 0.04, 1.0, 0.0)
    elif kind == "constant":
        d = np.full(shape, rng.uniform(0.0, 1.0))
    elif kind == "ramp":
        g = rng.normal(size=3)
        d = np.clip(0.5 + 0.5 * (g[0] * X + g[1] * Y + g[2] * Z), 0.0, 1.0)
    else:
        raise ValueError(kind)
    d = d.astype(np.float32)
    if case.nonfinite:
        flat = d.reshape(-1)
        where = rng.choice(flat.size, size=len(case.nonfinite), replace=False)
        flat[where] = [{"nan": np.nan, "inf": np.inf, "-inf": -np.inf}[k] for k in case.nonfinite]
    return d


def sanitized(values: np.ndarray) -> np.ndarray:
    """The non-finite policy (docs/volumes.md), independently in numpy: NaN and -inf
    read as the smallest finite value of the volume, +inf as the largest."""
    v = np.asarray(values)
    finite = v[np.isfinite(v)]
    out = np.where(v == np.inf, finite.max(), v)
    return np.where(np.isfinite(out), out, finite.min()).astype(v.dtype)


def f32(x):
    return np.asarray(x, np.float32).astype(np.float64)


# ---------------------------------------------------------------------- the scene

@dataclass
class Built:
    """A case as Mitsuba scenes (skip on and off) and as float64 reference objects."""

    case: Case
    scenes: dict
    box: np.ndarray              # box to_world (float32 values)
    grid: np.ndarray             # grid to_world (float32 values)
    data: np.ndarray             # sanitized voxels, float64, (nz, ny, nx)
    field: object                # ReferenceField
    medium: object               # mitvol.reference medium
    step: float
    background: np.ndarray
    colour_max: np.ndarray       # per channel, the largest emitted colour


def build(case: Case) -> Built:
    from mitvol.io.scene_dict import classified_volume
    from mitvol.transfer import Piecewise

    box32 = box_matrix(case.box)
    grid32 = grid_matrix(box32)
    raw = make_data(case)
    clean = sanitized(raw).astype(np.float64)
    extent = float(np.mean(edge_lengths(box32)))
    step = step_size(box32, case.shape)
    bg = f32(case.background)

    if case.medium == "heterogeneous":
        scale = float(np.float32(case.optical_depth / extent))
        medium = R.GridMedium(clean, box32, scale, grid_to_world=grid32)
        field = GridField(clean, grid32, scale)
        colour_max = np.zeros(3)

        def interior(skip):
            return {"type": "cube", "to_world": ST(box32), "bsdf": {"type": "null"},
                    "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
                                 "sigma_t": {"type": "gridvolume", "to_world": ST(grid32),
                                             "grid": mi.VolumeGrid(np.ascontiguousarray(raw[..., None]))}}}
    else:
        offset, span = case.value_map
        values = (offset + span * raw.astype(np.float64)).astype(np.float32)     # ±inf, NaN stay
        clean = sanitized(values).astype(np.float64)
        if case.value_range is None:
            lo, hi = float(clean.min()), float(clean.max())
            if not lo < hi:
                hi = lo + 1.0                        # the medium widens an empty range so
            user = None
        else:
            lo, hi = (float(np.float32(offset + span * f)) for f in case.value_range)
            user = (lo, hi)
        tf = case.tf
        ox, oy, cx = f32(tf.opacity_x), f32(tf.opacity_y), f32(tf.colour_x)
        cy = f32(tf.colour_y).reshape(-1, 3)
        scale = float(np.float32(case.optical_depth / extent / max(float(oy.max()), 1e-3)))
        rtf = R.TransferFunction(ox, oy, cx, cy)
        medium = R.ClassifiedMedium(clean, box32, rtf, (lo, hi), scale, grid_to_world=grid32)
        field = ClassifiedField(clean, grid32, (lo, hi), scale, ox, oy, cx, cy)
        colour_max = cy.max(axis=0)

        def interior(skip):
            transfer = Piecewise(colour=[(float(x), tuple(map(float, c))) for x, c in zip(cx, cy)],
                                 opacity=[(float(x), float(y)) for x, y in zip(ox, oy)])
            return classified_volume(values, transfer, ST(box32), user, scale)

    origin, target, up, radius = camera_matrix(case.camera, box32)
    distance = float(np.linalg.norm(origin - box32[:3, 3])) + radius
    scenes = {}
    for skip in (False, True):
        scenes[skip] = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "raymarch", "jitter": False, "skip_empty": skip,
                           "step_size": step, "opacity_threshold": case.threshold},
            "sensor": {"type": "perspective", "fov": case.camera.fov,
                       # a near plane far below float32's resolution of the origin: every
                       # ray starts at the camera (on the face plane for face cameras)
                       "near_clip": 1e-9 * radius, "far_clip": 1e3 * distance,
                       "to_world": ST().look_at(origin.tolist(), target.tolist(), up.tolist()),
                       "film": {"type": "hdrfilm", "width": FILM, "height": FILM,
                                "rfilter": {"type": "box"}},
                       "sampler": {"type": "stratified", "sample_count": 1, "jitter": False}},
            "box": interior(skip),
            "env": {"type": "constant", "radiance": {"type": "rgb", "value": bg.tolist()}}})
    return Built(case, scenes, box32, grid32, clean, field, medium, step, bg, colour_max)


def sensor_rays(scene):
    """The rays of the scene's sensor through the pixel centres (what a stratified
    sampler without jitter at 1 spp renders), float32 values as float64, image order;
    unit directions (re-normalised in float64)."""
    sensor = scene.sensors()[0]
    col, row = np.meshgrid(np.arange(FILM), np.arange(FILM))
    pos = np.stack([(col + 0.5) / FILM, (row + 0.5) / FILM], -1).reshape(-1, 2).astype(np.float32)
    ray, _ = sensor.sample_ray_differential(0.0, 0.0, mi.Point2f(pos[:, 0], pos[:, 1]),
                                            mi.Point2f(0.5, 0.5))
    o = np.array(ray.o, np.float64).T
    d = np.array(ray.d, np.float64).T
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


# ---------------------------------------------------------------------- float64 fields

def _lattice_rows(grid32, shape):
    """World → lattice coordinates ``g = n·u − ½``: rows of the linear part (per axis x, y, z)
    and the inverse's translation."""
    inv = np.linalg.inv(grid32)
    res = np.array(shape[::-1], np.float64)
    return res[:, None] * inv[:3, :3], inv[:3, 3]


def _max_step(data):
    """Per axis (x, y, z): the largest difference between neighbouring voxels."""
    out = []
    for axis in (2, 1, 0):
        out.append(float(np.abs(np.diff(data, axis=axis)).max()) if data.shape[axis] > 1 else 0.0)
    return np.array(out)


class GridField:
    """σ = scale·f(p) of a Mitsuba ``heterogeneous`` medium, and its value bounds."""

    def __init__(self, data, grid32, scale):
        self.data, self.grid, self.scale = data, grid32, scale
        self.rows, self.t_local = _lattice_rows(grid32, data.shape)
        self.steps = _max_step(data)
        self.vmax = float(np.abs(data).max())
        self.sigma_max = scale * float(data.max())

    def value_error(self, dp, pmax):
        """A bound of how far float32 moves a looked-up value: position error ``dp``
        (world, per ray) through the lattice map, plus the lookup's own rounding."""
        n = np.array(self.data.shape[::-1], np.float64)
        row_norm = np.linalg.norm(self.rows, axis=1)
        # g = n·(G⁻¹p + b) − ½ in float32: the position's error through the map, and a
        # few ulps of each term of the product (texel coordinates included)
        dg = (row_norm[None, :] * dp[:, None]
              + 4 * EPS32 * (np.abs(self.rows).sum(axis=1)[None, :] * pmax[:, None]
                             + (np.abs(n * self.t_local) + n)[None, :]))
        return (dg * self.steps[None, :]).sum(axis=1) + 4 * EPS32 * self.vmax

    def __call__(self, p, dv):
        v = R.grid_interpolate(self.data, self.grid, p)
        sig = self.scale * v
        lo = self.scale * np.maximum(v - dv, 0.0)
        hi = self.scale * (v + dv)
        zero = np.zeros(p.shape[:-1] + (3,))
        return sig, lo, hi, zero, zero, zero


def _pl_range(x, y, a, b):
    """Min and max of the piecewise-linear (clamped) function through (x, y) over [a, b]:
    at the ends or at a control point inside (both values of a step)."""
    fa, fb = np.interp(a, x, y), np.interp(b, x, y)
    lo, hi = np.minimum(fa, fb), np.maximum(fa, fb)
    for xk, yk in zip(x, y):
        inside = (a <= xk) & (xk <= b)
        lo = np.where(inside, np.minimum(lo, yk), lo)
        hi = np.where(inside, np.maximum(hi, yk), hi)
    return lo, hi


class ClassifiedField(GridField):
    """σ = scale·opacity(s), c = colour(s), s the data normalised to [0, 1] (clamped)."""

    def __init__(self, data, grid32, value_range, scale, ox, oy, cx, cy):
        super().__init__(data, grid32, scale)
        self.lo, self.hi = value_range
        self.ox, self.oy, self.cx, self.cy = ox, oy, cx, cy
        self.sigma_max = scale * float(oy.max())

    def value_error(self, dp, pmax):
        dv = super().value_error(dp, pmax)
        # u = (v - lo)·(1/(hi - lo)) in float32: a few ulps of |v| and |lo|
        return dv + 4 * EPS32 * (self.vmax + abs(self.lo) + abs(self.hi))

    def __call__(self, p, dv):
        width = self.hi - self.lo
        v = R.grid_interpolate(self.data, self.grid, p)
        s = np.clip((v - self.lo) / width, 0.0, 1.0)
        ds = dv / width + 4 * EPS32
        s_lo, s_hi = np.clip(s - ds, 0.0, 1.0), np.clip(s + ds, 0.0, 1.0)
        sig = self.scale * np.interp(s, self.ox, self.oy)
        lo, hi = _pl_range(self.ox, self.oy, s_lo, s_hi)
        col = np.stack([np.interp(s, self.cx, self.cy[:, k]) for k in range(3)], -1)
        ranges = [_pl_range(self.cx, self.cy[:, k], s_lo, s_hi) for k in range(3)]
        c_lo = np.stack([r[0] for r in ranges], -1)
        c_hi = np.stack([r[1] for r in ranges], -1)
        return sig, self.scale * lo, self.scale * hi, col, c_lo, c_hi


# ---------------------------------------------------------------------- the march in float64

@dataclass
class March:
    L: np.ndarray            # (n, 3) the midpoint scheme in float64
    bound: np.ndarray        # (n, 3) what float32 can change in it
    parts: dict              # its terms, (n, 3) each
    steps: np.ndarray        # (n,) steps marched
    hit: np.ndarray


def _local_chord(ol, dl, lo=-1.0, hi=1.0):
    """Float64 slab test in the box's local frame, between the planes ``lo`` and ``hi``
    per axis: ``(t_start, chord)`` for t ≥ 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - ol) / dl, (hi - ol) / dl
        near, far = np.fmin(ta, tb), np.fmax(ta, tb)
        t_enter = np.max(np.where(np.isnan(near), -np.inf, near), axis=1)
        t_exit = np.min(np.where(np.isnan(far), np.inf, far), axis=1)
    hit = (t_enter <= t_exit) & (t_exit > 0.0)
    start = np.maximum(t_enter, 0.0)
    return np.where(hit, start, 0.0), np.where(hit, t_exit - start, 0.0)


def chord_error(box32, o, d):
    """How far float32 can move each ray's start ``max(t_enter, 0)`` and its chord.

    The marcher's slab test runs in the box's local frame, on ``o`` and ``d`` mapped by
    the float32 inverse of ``to_world``: each component is off by a few ulps of the
    terms of its dot product. And the box it intersects is fitted to the cube's mesh,
    whose vertices are float32 world positions: each face may sit an ulp of the
    vertex coordinates away. These are moved by that much (the origin along every
    combination of axes and signs, the faces one at a time and all together, the
    direction per component) and the float64 slab test redone; the largest changes
    are returned (grazing rays, rays in a face plane and rays from an edge or corner
    amplify them: they are ill-conditioned).
    """
    inv = np.linalg.inv(box32)
    A, b = inv[:3, :3], inv[:3, 3]
    ol, dl = o @ A.T + b, d @ A.T
    e_o = 4 * EPS32 * (np.abs(o) @ np.abs(A).T + np.abs(b) + np.abs(ol))
    e_d = 4 * EPS32 * (np.abs(d) @ np.abs(A).T)
    corners = np.array(list(np.ndindex(2, 2, 2)), np.float64) * 2 - 1
    vertex = float(np.abs(corners @ box32[:3, :3].T + box32[:3, 3]).max())
    e_face = 2 * EPS32 * vertex * np.abs(A).sum(axis=1)                   # per local axis
    start, chord = _local_chord(ol, dl)
    d_start, d_chord = np.zeros(len(o)), np.zeros(len(o))

    def compare(ol2, dl2, lo=-1.0, hi=1.0):
        s2, c2 = _local_chord(ol2, dl2, lo, hi)
        np.maximum(d_start, np.abs(s2 - start), out=d_start)
        np.maximum(d_chord, np.abs(c2 - chord), out=d_chord)

    # The origin against the planes: every combination of axes and signs at once (a
    # ray from an edge or a corner enters only if it moves inwards along two or three)
    reach = e_o + e_face
    for signs in np.ndindex(3, 3, 3):
        compare(ol + (np.array(signs) - 1.0) * reach, dl)
    # Each face on its own (a chord between two faces of one axis), the box grown or
    # shrunk as a whole, and the direction per component
    for grow in (1.0, -1.0):
        compare(ol, dl, lo=-1.0 - grow * e_face, hi=1.0 + grow * e_face)
    for axis in range(3):
        for sign in (1.0, -1.0):
            shift = np.zeros(3)
            shift[axis] = sign
            compare(ol, dl + shift * e_d)
            compare(ol, dl, lo=-1.0 + shift * e_face)
            compare(ol, dl, hi=1.0 + shift * e_face)
    return d_start, d_chord


def midpoint_march(built: Built, o, d, threshold):
    """The march of docs/raymarch.md in float64: steps of ``h`` from ``max(t_enter, 0)``
    (the last one shorter, its true length), each sampled at its midpoint,
    ``α = 1 − e^{−σΔ}``, ``L += Tαc``, ``T *= 1 − α``, stopping after the step where
    ``1 − T ≥ threshold``; then ``L += T·L_bg``.

    ``bound`` is a first-order bound of what float32 can change in it, per ray and
    channel: every looked-up value may move by ``dv`` (positions off by round-off of
    the coordinates and of the chord, see GridField.value_error), so each step's σ and c
    lie in intervals, and ``|∂L/∂σ_k| ≤ Δ_k T_k M``, ``|∂L/∂c_k| = T_k α_k`` (``M``: the
    largest colour or background, ``T_k`` taken at the interval's low end); the chord's
    own error costs ``σ_max·M`` per unit length; float32 compositing loses at most a few
    ulps of ``M`` per step.
    """
    h = built.step
    field = built.field
    box32 = built.box
    t_enter, t_exit, hit = R.box_chord(o, d, box32)
    t0 = np.maximum(t_enter, 0.0)
    u_end = np.where(hit, t_exit - t0, 0.0)
    hit = hit & (u_end > 0.0)
    u_end = np.where(hit, u_end, 0.0)
    K = np.where(hit, np.ceil(u_end / h), 0).astype(np.int64)
    n = len(o)
    M = np.maximum(built.colour_max, built.background)                   # (3,)
    start_err, chord_err = chord_error(box32, o, d)
    # |p| of every sample of a ray: at most its origin's plus the distance marched
    pmax = np.abs(o).max(axis=1) + np.where(hit, t0 + u_end, 0.0)
    # p = o' + u·d with o' = o + t_enter·d, all in float32: a few ulps of |p| and of u, and
    # the start's own error, which moves every sample along the ray
    dp = 4 * EPS32 * (pmax + u_end) + start_err
    dv = field.value_error(dp, pmax)                                      # (n,)

    L = np.zeros((n, 3))
    bound = np.zeros((n, 3))
    T = np.ones(n)
    T_hi = np.ones(n)
    alive = hit.copy()
    stopped = np.zeros(n, bool)
    kmax = int(K.max(initial=0))
    chunk = 256
    for k0 in range(0, kmax, chunk):
        k = np.arange(k0, min(k0 + chunk, kmax))
        a = k[None, :] * h
        b = np.minimum((k[None, :] + 1) * h, u_end[:, None])
        valid = k[None, :] < K[:, None]
        length = np.where(valid, b - a, 0.0)
        tm = t0[:, None] + 0.5 * (a + b)
        rows = np.flatnonzero(alive)
        if rows.size == 0:
            break
        p = o[rows, None, :] + tm[rows, :, None] * d[rows, None, :]
        sig, s_lo, s_hi, c, c_lo, c_hi = field(p, dv[rows, None])
        ln = length[rows]
        for j in range(len(k)):
            live = alive[rows] & valid[rows, j]
            r = rows[live]
            if r.size == 0:
                continue
            Δ = ln[live, j]
            α = -np.expm1(-sig[live, j] * Δ)
            α_hi = -np.expm1(-s_hi[live, j] * Δ)
            L[r] += (T[r] * α)[:, None] * c[live, j]
            bound[r] += (Δ * T_hi[r] * (s_hi[live, j] - s_lo[live, j]))[:, None] * M
            bound[r] += (T_hi[r] * α_hi)[:, None] * (c_hi[live, j] - c_lo[live, j])
            T[r] *= 1.0 - α
            T_hi[r] *= np.exp(-s_lo[live, j] * Δ)
            done = 1.0 - T[r] >= threshold
            alive[r[done]] = False
            stopped[r[done]] = True
    L += T[:, None] * built.background
    parts = {"lookups": 2.0 * bound,                      # both ends of each interval, and room
             "chord": 2.0 * (field.sigma_max * chord_err)[:, None] * M,
             "compositing": 4 * EPS32 * (K + 8)[:, None] * M,
             "termination": np.where(stopped, 1.0 - threshold, 0.0)[:, None] * M * 1.01}
    return March(L, sum(parts.values()), parts, K, hit)


def reference(built: Built, o, d):
    return R.integrate(built.medium, o, d, built.background)


def on_face(built: Built, o) -> bool:
    """Whether a face camera's rays start exactly on its face plane as the marcher sees
    them (some origin, through the float32 inverse of the box's to_world, is exactly ±1)."""
    cam = built.case.camera
    if cam.kind != "face":
        return False
    inv = np.linalg.inv(built.box).astype(np.float32)
    local = o.astype(np.float32) @ inv[:3, :3].T + inv[:3, 3]
    return bool(np.any(np.abs(local[:, cam.axis]) == np.float32(1.0)))


def skipping(scene) -> str:
    """Whether the marcher of a scene with ``skip_empty`` found bricks to skip with
    (after its render): "active", "not offered" (the volume's grid was not found
    filling its box, or has no data) or "unknown" (internals renamed)."""
    volumes = getattr(scene.integrator(), "_volumes", None)
    if not volumes or not hasattr(volumes[0], "bricks"):
        return "unknown"
    return "active" if volumes[0].bricks is not None else "not offered"
