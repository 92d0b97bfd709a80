"""What the marcher needs of a scene's volumes: their boundaries, the segments a ray
spends inside them, where each step ends, and the media sampled there.

A *volume* is a shape with an ``interior`` medium: usually a ``cube`` (an oriented
box, intersected by the slab test in its local frame), else any closed shape
(intersected by Mitsuba). Along a ray each volume gives one segment
``[t_enter, t_exit]``; the march runs over their union, in ``u = t - t_begin``.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..geometry import box_edge_lengths, half_space_interval, slab_intersect, slab_intersect_box
from ..media import as_ea_medium


def distance_to_hit(ray: mi.Ray3f, si: mi.SurfaceInteraction3f):
    """Distance along ``ray`` to the tangent plane at ``si`` (an intersection found by
    another ray).

    Mitsuba's hit positions can be off by 1e-5 *within* the surface (they are
    rebuilt from surface parameters); the tangent plane is not, so the distance to
    it is accurate. Grazing hits fall back to the projection onto the ray.
    """
    cos = dr.dot(ray.d, si.n)
    along_normal = dr.dot(si.p - ray.o, si.n) / cos
    return dr.select(dr.abs(cos) > 1e-3, along_normal, dr.dot(si.p - ray.o, ray.d))


def is_null(shape) -> bool:
    """Whether ``shape`` is an invisible boundary (a ``null`` BSDF)."""
    bsdf = shape.bsdf()
    return bsdf is not None and mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null)


def colour_to_spectrum(c):
    """An RGB colour in the active variant's ``Spectrum``: itself in RGB variants,
    its luminance in monochrome ones."""
    if mi.is_rgb:
        return mi.Spectrum(c)
    return mi.Spectrum(mi.luminance(mi.Color3f(c)))


class Volume:
    """One medium-filled shape of the scene, with what the marcher needs to enter it
    and, where known, which parts of it are empty.

    ``medium`` is the shape's medium behind the emission–absorption interface
    (:mod:`mitvol.media.protocol`); ``bricks`` its empty-space bricks in the box's
    frame (None: every step is sampled); ``diagonal`` the longest chord a ray can
    take through it; ``default_step`` half its smallest voxel (inf without a grid).
    """

    def __init__(self, shape, medium, to_world: np.ndarray | None, boundary=None, skip: bool = False):
        self.shape = shape
        self.medium = medium
        self.to_world = to_world
        if to_world is not None:
            # Opaque so that moving the box re-uses the compiled kernel.
            self.to_local = mi.Transform4f(np.linalg.inv(to_world).astype(np.float32))
            dr.make_opaque(self.to_local)
            extent = box_edge_lengths(to_world)
            m = np.asarray(to_world, np.float64)[:3, :3]
            self.diagonal = max(float(np.linalg.norm(m @ np.array([sx, sy, 1.0]) * 2.0))
                                for sx in (-1.0, 1.0) for sy in (-1.0, 1.0))
        else:
            # Any other closed boundary: the shape's own intersection, in a scene of its own.
            self.boundary = boundary
            bb = shape.bbox()
            extent = np.array(bb.max - bb.min, np.float64).ravel()
            self.diagonal = float(np.linalg.norm(extent))
        self.bricks = medium.brick_grid(to_world) if skip and to_world is not None else None
        # Where the medium's grid fills the box, the medium may read its voxels itself
        self.to_grid = medium.grid_frame(to_world) if to_world is not None else None
        self.grey = medium.grey
        res = medium.voxel_resolution()
        self.default_step = (math.inf if res is None else
                             0.5 * float(np.min(extent / np.asarray(res, np.float64))))

    def interval(self, ray: mi.Ray3f, active: mi.Bool):
        """``(hit, t_enter, t_exit)`` of ``ray`` through the volume's boundary."""
        if self.to_world is not None:
            return slab_intersect(self.to_local @ ray.o, self.to_local @ ray.d)
        si = self.boundary.ray_intersect(ray, active)
        entering = dr.dot(si.n, ray.d) < 0.0
        # The exit is found from beyond the shape, looking back: a ray spawned on the
        # surface itself loses three digits (its origin sits on the root it must skip).
        # For a non-convex shape this spans first entry to last exit.
        far = si.t + 2.0 * self.diagonal
        back = mi.Ray3f(ray(far), -ray.d)
        si_back = self.boundary.ray_intersect(back, active & si.is_valid() & entering)
        t_enter = dr.select(entering, si.t, -math.inf)
        t_exit = dr.select(entering, distance_to_hit(ray, si_back), si.t)
        hit = si.is_valid() & (~entering | si_back.is_valid())
        return hit, t_enter, t_exit


def scene_volumes(scene, cube_to_world, boundaries: dict, wrappers: dict, skip: bool) -> list[Volume]:
    """The volumes of ``scene``: its shapes with an interior medium. ``boundaries``
    keeps a one-shape scene per non-box shape, ``wrappers`` the interface of each
    Mitsuba medium (with their caches), across renders."""
    volumes = []
    for shape in scene.shapes():
        medium = shape.interior_medium()
        if medium is None:
            continue
        ea = as_ea_medium(medium, wrappers, shape.id())
        if hasattr(ea, "prepare"):
            ea.prepare()
        to_world = cube_to_world(shape)
        boundary = None
        if to_world is None:
            if id(shape) not in boundaries:
                boundaries[id(shape)] = mi.load_dict({"type": "scene", "boundary": shape})
            boundary = boundaries[id(shape)]
        volumes.append(Volume(shape, ea, to_world, boundary, skip))
    return volumes


#: Clipping planes a scene may give (``clip_point_i``, ``clip_normal_i``), as 3D Slicer.
MAX_CLIP_PLANES = 6


def _unit_box(props, names, what):
    """``(lo, hi)`` in a volume's [0, 1]³ from two optional vector properties, or None."""
    given = [props.get(name, None) for name in names]
    if all(g is None for g in given):
        return None
    lo = [0.0, 0.0, 0.0] if given[0] is None else list(given[0])
    hi = [1.0, 1.0, 1.0] if given[1] is None else list(given[1])
    box = (mi.Vector3f(lo), mi.Vector3f(hi))
    _check_unit_box(box, what, names)
    return box


def _check_unit_box(box, what, names):
    lo, hi = (np.array(v, np.float64).ravel() for v in box)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(0.0 <= lo)
            and np.all(lo < hi) and np.all(hi <= 1.0)):
        raise ValueError(f"raymarch: {what} [{lo.tolist()}, {hi.tolist()}] is invalid: expected 0 <= {names[0]} "
                         f"< {names[1]} <= 1 on every axis (the volume's [0, 1]³)")


class Clipping:
    """A crop box in each volume's own ``[0, 1]³`` frame and clipping planes in the
    world (a plane keeps the side its normal points to), applied to every volume's
    segment; and the part of a volume a sort-last render owns (``own``: which steps it
    samples, on the whole volume's lattice). Values are Dr.Jit variables made opaque
    (edited without recompiling); which of them exist is structural."""

    def __init__(self, crop=None, planes=(), own=None):
        self.crop = crop                  # (lo, hi) as mi.Vector3f in [0, 1]³, or None
        self.planes = list(planes)        # [(point, normal)] as mi.Point3f / mi.Vector3f
        self.own = own                    # (lo, hi) as mi.Vector3f in [0, 1]³, or None
        self._check()

    @classmethod
    def from_props(cls, props) -> "Clipping":
        planes = []
        for i in range(MAX_CLIP_PLANES):
            point, normal = props.get(f"clip_point_{i}", None), props.get(f"clip_normal_{i}", None)
            if (point is None) != (normal is None):
                raise ValueError(f"raymarch: clip_point_{i} and clip_normal_{i} go together: "
                                 "expected both or neither")
            if point is not None:
                planes.append((mi.Point3f(list(point)), mi.Vector3f(list(normal))))
        return cls(_unit_box(props, ("crop_min", "crop_max"), "crop box"), planes,
                   _unit_box(props, ("own_min", "own_max"), "own box"))

    @property
    def active(self):
        """Itself where it cuts segments, else None (the march then traces nothing for it)."""
        return self if (self.crop is not None or self.planes) else None

    def _check(self):
        # Opaque first: reading a literal (what params.update() writes) would compile a
        # kernel holding its value, a new one for every edit
        values = list(self.crop or ()) + [x for plane in self.planes for x in plane] + list(self.own or ())
        if values:
            dr.make_opaque(*values)
        if self.crop is not None:
            _check_unit_box(self.crop, "crop box", ("crop_min", "crop_max"))
        for i, (point, normal) in enumerate(self.planes):
            n = np.array(normal, np.float64).ravel()
            if not (np.all(np.isfinite(n)) and np.linalg.norm(n) > 0.0
                    and np.all(np.isfinite(np.array(point, np.float64)))):
                raise ValueError(f"raymarch: clip plane {i} (point {np.array(point).ravel().tolist()}, normal "
                                 f"{n.tolist()}) is invalid: expected a finite point and a non-zero normal")

    def traverse(self, cb):
        if self.crop is not None:
            cb.put("crop_min", self.crop[0], mi.ParamFlags.NonDifferentiable)
            cb.put("crop_max", self.crop[1], mi.ParamFlags.NonDifferentiable)
        for i, (point, normal) in enumerate(self.planes):
            cb.put(f"clip_point_{i}", point, mi.ParamFlags.NonDifferentiable)
            cb.put(f"clip_normal_{i}", normal, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        self._check()

    def cuts_into(self, volumes) -> bool:
        """Whether, with the values held now, the crop box or a plane cuts into a volume
        (a box [0, 1]³ and planes that keep every box whole cut nothing: the viewer keeps
        such inert cuts so that editing them compiles nothing)."""
        if self.crop is not None:
            lo, hi = (np.array(v, np.float64).ravel() for v in self.crop)
            if np.any(lo > 0.0) or np.any(hi < 1.0):
                return True
        corners = np.array([[x, y, z, 1.0] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        for point, normal in self.planes:
            p, n = (np.array(v, np.float64).ravel() for v in (point, normal))
            for v in volumes:
                if v.to_world is None:
                    return True                   # a shape of its own: its extent is not checked here
                world = corners @ np.asarray(v.to_world, np.float64).T
                if np.any((world[:, :3] - p) @ n < 0.0):
                    return True
        return False

    #: The modes a part renders: composite, and the modes whose value over the whole
    #: ray is an associative reduction of the parts' (max, min, sum; additive: the sums
    #: of α·c and of α). Not attenuated_mip (a sample's attenuation integrates all in
    #: front of it) and iso (its crossings bracket samples that two parts may own).
    OWN_MODES = ("composite", "mip", "minip", "average", "additive")

    def check_scene(self, volumes, mode: str):
        if self.own is not None and (len(volumes) != 1 or volumes[0].to_world is None
                                     or mode not in self.OWN_MODES):
            raise ValueError(f'raymarch: own_min/own_max (sort-last parts) need one box volume and mode = '
                             f'{", ".join(self.OWN_MODES)}: the scene has {len(volumes)} volume(s), '
                             f'mode = "{mode}"')

    #: Where the own box only bounds the steps marched (which of them the part owns is
    #: :func:`owned`'s to say), it is widened by this share of the volume's box on every
    #: side: beyond the float32 rounding of the sample points of a box within 10⁴ of its
    #: size from the world's origin.
    OWN_MARGIN = 1e-3

    def own_steps(self, volume, o, d, Δt):
        """``(k_first, k_stop, hits)``: the steps ``k`` of the lattice ``u = k·Δt`` along
        ``o + u·d`` (the march's origin and direction) that may sample the owned part, from
        a step before the (widened) part's entry to a step past its exit."""
        lo, hi = self.own
        margin = 2.0 * self.OWN_MARGIN
        te, tx = slab_intersect_box(volume.to_local @ o, volume.to_local @ d,
                                    2.0 * lo - 1.0 - margin, 2.0 * hi - 1.0 + margin)
        k_first = dr.maximum(dr.floor(te / Δt) - 1.0, 0.0)
        k_stop = dr.ceil(tx / Δt) + 1.0
        return k_first, k_stop, (te <= tx) & (tx >= 0.0)

    def cut(self, volume, ray, t0, t1):
        """``[t0, t1]`` of ``ray`` through ``volume`` cut by the crop box and planes."""
        if self.crop is not None and volume.to_world is not None:
            lo, hi = self.crop
            # [0, 1]³ of the volume is [-1, 1]³ of its box
            te, tx = slab_intersect_box(volume.to_local @ ray.o, volume.to_local @ ray.d,
                                        2.0 * lo - 1.0, 2.0 * hi - 1.0)
            t0, t1 = dr.maximum(t0, te), dr.minimum(t1, tx)
        for point, normal in self.planes:
            t0, t1 = half_space_interval(ray.o, ray.d, point, normal, t0, t1)
        return t0, t1


def owned(volume, own, p):
    """Whether world points ``p`` lie in the part ``[lo, hi)`` of ``volume``'s own
    ``[0, 1]³`` that a render owns (``own = (lo, hi)``): half-open so that the parts of
    a partition own every sample exactly once, closed at the volume's faces (0 and 1)."""
    lo, hi = own
    q = (volume.to_local @ mi.Point3f(p)) * 0.5 + 0.5
    inside = ((q >= lo) | (lo <= 0.0)) & ((q < hi) | (hi >= 1.0))
    return inside.x & inside.y & inside.z


def segments(volumes, ray: mi.Ray3f, active: mi.Bool, t_surface, clipping: Clipping | None = None):
    """Each volume's ``[t_enter, t_exit]`` along ``ray`` clipped to ``[0, t_surface]``
    (``inf, inf`` where it is missed), in the frame of the march.

    Returns ``(march, t_begin, o, u0s, u1s, u_end)``: which rays enter a volume, the
    distance ``t_begin`` to the first entry, the point ``o`` there, each segment as
    ``[u0, u1)`` in ``u = t - t_begin``, and the end ``u_end`` of the last one.
    ``clipping`` (a :class:`Clipping`) cuts each segment first.
    """
    t0s, t1s = [], []
    for v in volumes:
        hit, t0, t1 = v.interval(ray, active)
        if clipping is not None:          # Python-side: a scene without clipping traces nothing
            t0, t1 = clipping.cut(v, ray, t0, t1)
        t0 = dr.maximum(t0, 0.0)
        t1 = dr.minimum(t1, t_surface)
        hit &= active & (t0 < t1)
        t0s.append(dr.select(hit, t0, math.inf))
        t1s.append(dr.select(hit, t1, math.inf))
    t_begin = t0s[0]
    t_end = dr.select(t1s[0] < math.inf, t1s[0], -math.inf)
    for t0, t1 in zip(t0s[1:], t1s[1:]):
        t_begin = dr.minimum(t_begin, t0)
        t_end = dr.maximum(t_end, dr.select(t1 < math.inf, t1, -math.inf))
    march = active & (t_begin < t_end)

    # The march runs in u = t - t_begin from an origin re-based at the first entry, so
    # that float32 keeps its precision for volumes far from the ray origin.
    t_begin = dr.select(march, t_begin, 0.0)
    u0s = [t0 - t_begin for t0 in t0s]
    u1s = [t1 - t_begin for t1 in t1s]
    u_end = dr.select(march, t_end - t_begin, 0.0)
    return march, t_begin, ray(t_begin), u0s, u1s, u_end


def step_end(u, u_seg, k, Δt, u_end, u0s, u1s):
    """Where the step that starts at ``u`` ends: a full step ``u_seg + (k + 1)·Δt``,
    cut at the next entry or exit of a volume (an *event*); across a gap between
    volumes, the next entry. Returns ``(u_b, u_event, in_any)``."""
    if len(u0s) == 1:
        # One volume spans the whole march [0, u_end): no other event, never a gap.
        u_event, in_any = u_end, mi.Bool(True)
    else:
        u_event = mi.Float(u_end)
        in_any = mi.Bool(False)
        for u0, u1 in zip(u0s, u1s):
            u_event = dr.minimum(u_event, dr.select(u0 > u, u0, dr.select(u1 > u, u1, math.inf)))
            in_any |= (u0 <= u) & (u < u1)
    u_b = dr.select(in_any, dr.minimum(u_seg + (k + 1.0) * Δt, u_event), u_event)
    u_b = dr.select(u_b > u, u_b, u_event)    # Δt below float32 resolution here
    return u_b, u_event, in_any


def _sample(volume, p, ctx, active, grey):
    σ, c = volume.medium.eval_ea(p, ctx.in_grid(volume.to_grid), active)
    return (mi.Float(σ) if grey else mi.Spectrum(σ)), colour_to_spectrum(c)


def sample_media(volumes, u0s, u1s, p, u, ctx, active, grey):
    """Extinction and colour at ``p`` of the volumes whose segment holds ``u``: the
    extinctions add, the colours mix weighted by extinction. With ``grey`` the
    extinction is one ``Float`` for all channels."""
    if len(volumes) == 1:
        σ, c = _sample(volumes[0], p, ctx, active, grey)
        return dr.select(active, σ, 0.0), c
    σ = mi.Float(0.0) if grey else mi.Spectrum(0.0)
    σc = mi.Spectrum(0.0)
    for v, u0, u1 in zip(volumes, u0s, u1s):
        inside = active & (u0 <= u) & (u < u1)
        σ_v, c_v = _sample(v, p, ctx, inside, grey)
        σ_v = dr.select(inside, σ_v, 0.0)
        σ += σ_v
        σc += σ_v * c_v
    return σ, dr.select(σ > 0.0, σc / σ, 0.0)
