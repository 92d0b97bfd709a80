from __future__ import annotations  # Delayed parsing of type annotations

import math
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from mitsuba.ad.integrators.common import ADIntegrator, RBIntegrator

from .. import media as ea_media
from ..compositing import step_terms
from ..geometry import box_edge_lengths, cube_to_world, grid_follows_box, slab_intersect
from ..properties import refuse_unread
from ..shading.lights import SceneLights
from ..skipping import BRICK_SIZE, BrickGrid, dilated_brick_reduce

#: The most steps a ray may take along a volume's longest diagonal: a ``step_size``
#: that needs more is refused (a 1024³ volume at half a voxel takes about 3,500; a
#: step of 1e-9 would hang the render for hours, uninterruptibly inside one kernel).
MAX_STEPS_PER_DIAGONAL = 100_000

#: Properties ``raymarch`` takes. ``max_depth`` and ``rr_depth`` are read and
#: ignored (an emission–absorption march has no bounces), so that one scene file
#: sets them for ``volpath`` and still runs under ``raymarch``.
PROPERTIES = ("step_size", "opacity_threshold", "jitter", "skip_empty", "aovs", "hide_emitters",
              "max_depth", "rr_depth", "(a nested integrator)")

#: AOV types: the channel suffixes each one writes, as Mitsuba's ``aov`` integrator names them.
AOV_CHANNELS = {
    "depth": ("T",),             # distance from the ray origin to the entry of the first volume
    "opacity": ("A",),           # accumulated opacity 1 - T (mean over channels)
    "entry": ("X", "Y", "Z"),    # world position where the ray enters the first volume
    "exit": ("X", "Y", "Z"),     # world position where the march ends
    "steps": ("N",),             # number of marching steps taken
}


def parse_aovs(spec: str) -> list[tuple[str, str]]:
    """``"name:type,name:type"`` (the ``aov`` integrator's syntax) to ``[(name, type)]``."""
    out = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, sep, kind = item.partition(":")
        if not sep or not name or kind not in AOV_CHANNELS:
            raise ValueError(
                f'raymarch: aovs entry "{item}" is invalid: expected "name:type" with type '
                f"one of {sorted(AOV_CHANNELS)}")
        out.append((name, kind))
    return out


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


def sample_media(volumes, u0s, u1s, p, u, ctx, active, grey):
    """Extinction and colour at ``p`` of the volumes whose segment holds ``u``: the
    extinctions add, the colours mix weighted by extinction. With ``grey`` the
    extinction is one ``Float`` for all channels."""
    if len(volumes) == 1:
        σ, c = ea_media.eval_ea(volumes[0].medium, p, ctx, active, grey)
        return dr.select(active, σ, 0.0), c
    σ = mi.Float(0.0) if grey else mi.Spectrum(0.0)
    σc = mi.Spectrum(0.0)
    for v, u0, u1 in zip(volumes, u0s, u1s):
        inside = active & (u0 <= u) & (u < u1)
        σ_v, c_v = ea_media.eval_ea(v.medium, p, ctx, inside, grey)
        σ_v = dr.select(inside, σ_v, 0.0)
        σ += σ_v
        σc += σ_v * c_v
    return σ, dr.select(σ > 0.0, σc / σ, 0.0)


def _is_null(shape) -> bool:
    bsdf = shape.bsdf()
    return bsdf is not None and mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null)


class _Volume:
    """One medium-filled shape of the scene, with what the marcher needs to enter it
    and, where known, which parts of it are empty."""

    def __init__(self, shape, medium, to_world: np.ndarray | None, boundary=None, skip_cache=None):
        self.shape = shape
        self.medium = medium
        self.to_world = to_world
        self.bricks = None
        if to_world is not None:
            # Opaque so that moving the box re-uses the compiled kernel.
            self.to_local = mi.Transform4f(np.linalg.inv(to_world).astype(np.float32))
            dr.make_opaque(self.to_local)
            extent = box_edge_lengths(to_world)
            # The longest of the box's four diagonals: the longest chord a ray can take
            m = np.asarray(to_world, np.float64)[:3, :3]
            self.diagonal = max(float(np.linalg.norm(m @ np.array([sx, sy, 1.0]) * 2.0))
                                for sx in (-1.0, 1.0) for sy in (-1.0, 1.0))
            if skip_cache is not None:
                self.bricks = self._brick_grid(skip_cache)
        else:
            # Any other closed boundary: the shape's own intersection, in a scene of its own.
            self.boundary = boundary
            bb = shape.bbox()
            extent = np.array(bb.max - bb.min, np.float64).ravel()
            self.diagonal = 2.0 * float(np.linalg.norm(extent))
        self.grey = ea_media.grey_extinction(medium)
        res = ea_media.voxel_resolution(medium)
        self.default_step = (math.inf if res is None else
                             0.5 * float(np.min(extent / np.asarray(res, np.float64))))

    def _brick_grid(self, cache: dict):
        """Brick occupancy: the medium's own (mitvol media, which classify it), or,
        for a Mitsuba grid medium that fills the box, from its extinction data."""
        if hasattr(self.medium, "brick_grid"):
            # The box's frame, so that the medium offers bricks only where its grid fills it
            return self.medium.brick_grid(self.to_world)
        volume = ea_media.extinction_volume(self.medium)
        if volume is None:
            return None
        if ("fills", id(volume)) not in cache:
            # A grid volume's transform is not a parameter: checked once.
            cache["fills", id(volume)] = grid_follows_box(volume, self.to_world)
        if not cache["fills", id(volume)]:
            return None            # grid placed otherwise: march every step
        data = mi.traverse(volume)["data"]
        key = (id(volume), data.array.index)
        if key not in cache:
            values = np.array(data)
            sigma_max = values[..., 0] if values.shape[3] == 1 else values.max(axis=3)
            cache[key] = BrickGrid(dilated_brick_reduce(sigma_max, BRICK_SIZE) > 0.0, sigma_max.shape)
        return cache[key]

    def interval(self, ray: mi.Ray3f, active: mi.Bool):
        """``(hit, t_enter, t_exit)`` of ``ray`` through the volume's boundary."""
        if self.to_world is not None:
            return slab_intersect(self.to_local @ ray.o, self.to_local @ ray.d)
        si = self.boundary.ray_intersect(ray, active)
        entering = dr.dot(si.n, ray.d) < 0.0
        # The exit is found from beyond the shape, looking back: a ray spawned on the
        # surface itself loses three digits (its origin sits on the root it must skip).
        # For a non-convex shape this spans first entry to last exit.
        far = si.t + self.diagonal
        back = mi.Ray3f(ray(far), -ray.d)
        si_back = self.boundary.ray_intersect(back, active & si.is_valid() & entering)
        t_enter = dr.select(entering, si.t, -math.inf)
        t_exit = dr.select(entering, distance_to_hit(ray, si_back), si.t)
        hit = si.is_valid() & (~entering | si_back.is_valid())
        return hit, t_enter, t_exit


class RayMarchIntegrator(RBIntegrator):
    r"""
    .. _integrator-raymarch:

    Emission–absorption ray marcher (:monosp:`raymarch`)
    ----------------------------------------------------

    .. pluginparameters::

     * - step_size
       - |float|
       - Distance between samples along the ray, in world units. (Default: half the
         smallest voxel extent over the scene's grid volumes; one step per segment
         for homogeneous media, which is exact)
     * - opacity_threshold
       - |float|
       - Early ray termination: a ray stops once its accumulated opacity ``1 - T``
         reaches this value, in (0, 1]. (Default: 0.99)
     * - jitter
       - |bool|
       - Start each ray at a random offset within its first step, trading
         wood-grain artifacts for noise. Off: every step is sampled at its midpoint
         and the image is deterministic. (Default: true)
     * - skip_empty
       - |bool|
       - Empty-space skipping: jump over bricks of 8³ voxels where the extinction is
         zero (known for Mitsuba grid media that fill their cube, and for mitvol's
         media, which classify bricks by their transfer function). It does not
         change the image. (Default: true)
     * - aovs
       - |string|
       - Extra output channels, ``name:type`` separated by commas, with ``type`` one
         of ``depth``, ``opacity``, ``entry``, ``exit``, ``steps``. (Default: none)
     * - hide_emitters
       - |bool|
       - Hide the emitters seen directly behind (and through) the volumes: the
         background is black and, on a film with alpha (``pixel_format = rgba``),
         transparent. (Default: false)
     * - max_depth, rr_depth
       - |int|
       - Accepted and ignored (there are no bounces to count), so that a scene file
         written for ``volpath`` runs unchanged.
     * - (nested)
       - |integrator|
       - Renders what the ray reaches behind the volumes, attenuated by their
         transmittance. (Default: the emitters seen directly)

    Volumes are the scene's shapes with an ``interior`` medium, usually a ``cube``
    with a ``null`` BSDF. Mitsuba's own media are absorbing only; mitvol's media add
    emission. Along each ray, per step of length ``Δt`` with extinction ``σ`` and
    colour ``c`` sampled inside the step,

    .. math::

        α = 1 - e^{-σ Δt}, \qquad L \mathrel{+}= T α c, \qquad T \mathrel{*}= 1 - α,

    and finally ``L += T·L_bg``. Steps never straddle a volume's entry or exit, so
    the last step of each segment has its true length. ``L`` is premultiplied by
    the volumes' opacity; on a film with alpha the alpha is 1 where the ray ends on
    something opaque (a surface, a visible environment), else ``1 - mean(T)``, as
    Mitsuba's films and EXR files hold it.

    The default step is resolved at each render from the scene's grids, in place
    (a ``mi.traverse`` handle taken before the first render stays valid), and
    follows the grid's resolution when its data is replaced by one of another size,
    until ``step_size`` is set by the user. A step that would take more than
    ``MAX_STEPS_PER_DIAGONAL`` (100,000) steps along a volume's longest diagonal is
    refused, at the render and at ``params.update()``. Unknown properties are refused
    at load.

    .. tabs::

        .. code-tab:: xml

            <integrator type="raymarch">
                <float name="step_size" value="0.005"/>
                <boolean name="jitter" value="false"/>
            </integrator>
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)

        step = props.get("step_size", None)
        if step is not None:
            self._check_step(float(step))
        self.auto_step = step is None          # the default, resolved per render (see prepare_scene)
        self.step_size = mi.Float(0.0 if step is None else float(step))
        self._diagonals = None                 # (shape id, longest diagonal) of the volumes last seen

        threshold = float(props.get("opacity_threshold", 0.99))
        self._check_threshold(threshold)
        self.opacity_threshold = mi.Float(threshold)

        self.jitter = mi.Bool(bool(props.get("jitter", True)))
        self.aovs = parse_aovs(props.get("aovs", ""))
        self._count_steps = "steps" in [kind for _, kind in self.aovs]

        self.nested = None
        for key in props.keys():
            if props.type(key) != mi.Properties.Type.Object:   # reading a value marks it as read
                continue
            value = props[key]
            if not isinstance(value, mi.Integrator):
                raise ValueError(f'raymarch: nested object "{key}" ({value.class_name()}) is invalid: '
                                 "expected a nested integrator")
            if self.nested is not None:
                raise ValueError("raymarch: at most one nested integrator is allowed")
            self.nested = value

        self.skip_empty = bool(props.get("skip_empty", True))   # structural: set at load time
        refuse_unread(props, "raymarch", PROPERTIES)   # hide_emitters, max_depth, rr_depth: read by the base

        self._volumes = None
        self._with_alpha = False   # sample() appends the alpha (see _render_with_alpha)
        self._warned = set()
        self._boundaries = {}      # shape id -> one-shape scene for its own intersection
        self._brick_cache = {}     # (medium id, data version) -> BrickGrid of a Mitsuba grid
        self._finite_data = set()  # versions of Mitsuba grid data known to be finite
        dr.make_opaque(self.step_size, self.opacity_threshold, self.jitter)

    # ------------------------------------------------------------------ parameters

    @staticmethod
    def _check_step(step):
        if not (step > 0.0 and math.isfinite(step)):
            raise ValueError(f"raymarch: step_size = {step} is invalid: expected a finite value > 0")

    def _check_step_count(self, step):
        """Refuse a step that needs more than MAX_STEPS_PER_DIAGONAL steps along the
        longest diagonal of a volume last seen."""
        for name, diagonal in self._diagonals or ():
            if diagonal / step > MAX_STEPS_PER_DIAGONAL:
                raise ValueError(
                    f"raymarch: step_size = {step:.6g} is invalid: it takes {diagonal / step:.3g} steps "
                    f'along the diagonal ({diagonal:.6g}) of volume "{name}": expected at most '
                    f"{MAX_STEPS_PER_DIAGONAL} (step_size >= {diagonal / MAX_STEPS_PER_DIAGONAL:.3g})")

    @staticmethod
    def _check_threshold(value):
        if not (0.0 < value <= 1.0):
            raise ValueError(f"raymarch: opacity_threshold = {value} is invalid: expected a value in (0, 1]")

    def traverse(self, cb):
        super().traverse(cb)
        cb.put("step_size", self.step_size, mi.ParamFlags.NonDifferentiable)
        cb.put("opacity_threshold", self.opacity_threshold, mi.ParamFlags.NonDifferentiable)
        cb.put("jitter", self.jitter, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        if "step_size" in keys:
            step = float(dr.slice(self.step_size))
            self._check_step(step)
            self._check_step_count(step)
            self.auto_step = False
        if "opacity_threshold" in keys:
            self._check_threshold(float(dr.slice(self.opacity_threshold)))
        # Values written by params.update() are literals: make them opaque, or every
        # new value would compile a new kernel.
        dr.make_opaque(self.step_size, self.opacity_threshold, self.jitter)

    def aov_names(self):
        return [f"{name}.{c}" for name, kind in self.aovs for c in AOV_CHANNELS[kind]]

    # ------------------------------------------------------------------ scene set-up

    def prepare_scene(self, scene: mi.Scene):
        """Find the volumes of ``scene`` and resolve the default step (once per render)."""
        volumes = []
        for shape in scene.shapes():
            medium = shape.interior_medium()
            if medium is None:
                continue
            if ea_media.scatters(medium) and id(medium) not in self._warned:
                self._warned.add(id(medium))
                warnings.warn(f"raymarch: the medium of shape \"{shape.id()}\" has a non-zero albedo; "
                              "scattering is not modelled, it is rendered as absorbing only.")
            ea_media.replace_nonfinite(medium, self._finite_data)
            to_world = cube_to_world(shape)
            boundary = None
            if to_world is None:
                if id(shape) not in self._boundaries:
                    self._boundaries[id(shape)] = mi.load_dict({"type": "scene", "boundary": shape})
                boundary = self._boundaries[id(shape)]
            volumes.append(_Volume(shape, medium, to_world, boundary,
                                   self._brick_cache if self.skip_empty else None))
        if not volumes:
            raise ValueError("raymarch: the scene has no volume: expected a shape with an "
                             "interior medium (e.g. a cube with a null BSDF and an <medium name=\"interior\">)")
        self._diagonals = [(v.shape.id(), v.diagonal) for v in volumes]
        if self.auto_step:
            # Re-derived at every render (the grid may have been replaced by one of
            # another resolution), in place: mi.traverse() handed out this object
            default = min(v.default_step for v in volumes)
            if float(dr.slice(self.step_size)) != default:
                mi.set_property(self.step_size, mi.Float(default))
                dr.make_opaque(self.step_size)
        else:
            self._check_step_count(float(dr.slice(self.step_size)))

        # Only a scene with visible surfaces pays for the search of what truncates the march.
        self._has_surfaces = any(not _is_null(s) for s in scene.shapes())
        self._volumes = volumes
        self._lights = SceneLights(scene)    # Python-side: traced only by a medium that shades

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        self.prepare_scene(scene)
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        if not mi.has_flag(sensor.film().flags(), mi.FilmFlags.Alpha):
            return super().render(scene, sensor, seed, spp, develop, evaluate)
        return self._render_with_alpha(scene, sensor, seed, spp)

    def _render_with_alpha(self, scene, sensor, seed, spp):
        """``ADIntegrator.render`` with a fractional alpha: Mitsuba's splats the
        ``valid`` mask (0 or 1); a volume's alpha is its opacity, which ``sample()``
        appends as a last AOV while this runs."""
        film = sensor.film()
        with dr.suspend_grad():
            sampler, spp = self.prepare(sensor=sensor, seed=seed, spp=spp, aovs=self.aov_names())
            ray, weight, pos = self.sample_rays(scene, sensor, sampler)
            self._with_alpha = True
            try:
                L, valid, aovs, _ = self.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler,
                                                ray=ray, δL=None, state_in=None, active=mi.Bool(True))
            finally:
                self._with_alpha = False
            alpha = aovs.pop()
            block = film.create_block()
            block.set_coalesce(block.coalesce() and spp >= 4)
            ADIntegrator._splat_to_block(block, film, pos, value=L * weight, weight=1.0,
                                         alpha=dr.select(valid, alpha, 0.0), aovs=aovs,
                                         wavelengths=ray.wavelengths)
            film.put_block(block)
            return film.develop()

    # ------------------------------------------------------------------ light transport

    @dr.syntax
    def first_surface(self, scene: mi.Scene, ray: mi.Ray3f, active: mi.Bool):
        """The first intersection that is not a null (invisible) boundary, and its distance."""
        si = scene.ray_intersect(ray, active)
        passing = active & si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
        while dr.hint(passing, label="raymarch: find surface"):
            si[passing] = scene.ray_intersect(si.spawn_ray(ray.d), passing)
            passing &= si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
        t = dr.select(si.is_valid(), distance_to_hit(ray, si), math.inf)
        return si, t

    def background(self, scene, sampler, ray, si, active):
        """Radiance that reaches the ray's origin from behind the volumes (unattenuated),
        and whether what it comes from is opaque (for the alpha channel)."""
        if self.nested is not None:
            L, valid = self.nested.sample(scene, sampler, ray, None, active)[:2]
            return mi.Spectrum(L), mi.Bool(valid)
        env = scene.environment()
        seen = not self.hide_emitters          # Python-side: hidden emitters trace nothing
        opaque = mi.Bool(seen and env is not None)
        if si is not None:
            opaque |= si.is_valid()            # a surface is opaque, lit or not
            L = si.emitter(scene).eval(si, active) if seen else 0.0
            return mi.Spectrum(dr.select(active, L, 0.0)), opaque
        if env is None or not seen:
            return mi.Spectrum(0.0), opaque
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = -ray.d
        si.p = ray.o
        si.wavelengths = ray.wavelengths
        return env.eval(si, active), opaque

    def aov_values(self, entered, t_begin, p_entry, p_exit, T, n_steps):
        """The AOVs asked for, from the march's results (``T``: mean transmittance)."""
        values = {
            "depth": lambda: [dr.select(entered, t_begin, 0.0)],
            "opacity": lambda: [1.0 - T],
            "entry": lambda: list(dr.select(entered, p_entry, 0.0)),
            "exit": lambda: list(dr.select(entered, p_exit, 0.0)),
            "steps": lambda: [mi.Float(n_steps)],
        }
        return [x for _, kind in self.aovs for x in values[kind]()]

    @dr.syntax
    def sample(self,
               mode: dr.ADMode,
               scene: mi.Scene,
               sampler: mi.Sampler,
               ray: mi.Ray3f,
               δL: mi.Spectrum | None,
               state_in: mi.Spectrum | None,
               active: mi.Bool,
               **kwargs  # Absorbs unused arguments
    ) -> tuple[mi.Spectrum, mi.Bool, list[mi.Float], mi.Spectrum]:
        primal = mode == dr.ADMode.Primal
        if self._volumes is None:
            self.prepare_scene(scene)
        volumes = self._volumes

        ray = mi.Ray3f(ray)
        active = mi.Bool(active)

        # --------------------- What lies behind the volumes ----------------------

        si_bg, t_surface = None, math.inf
        if self._has_surfaces:
            si_bg, t_surface = self.first_surface(scene, ray, active)

        # -------- Segments: each volume's [t_enter, t_exit] clipped to [0, t_surface]

        t0s, t1s = [], []
        for v in volumes:
            hit, t0, t1 = v.interval(ray, active)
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

        # March in u = t - t_begin from an origin re-based at the first entry, so that
        # float32 keeps its precision for volumes far from the ray origin.
        t_begin = dr.select(march, t_begin, 0.0)
        o = ray(t_begin)
        u0s = [t0 - t_begin for t0 in t0s]
        u1s = [t1 - t_begin for t1 in t1s]
        u_end = dr.select(march, t_end - t_begin, 0.0)

        # --------------------- Configure loop state ----------------------

        Δt = self.step_size
        ξ = dr.select(self.jitter, sampler.next_1d(active), 0.5)   # Offset within each step
        L = mi.Spectrum(0.0 if primal else state_in)   # Primal: radiance so far; adjoint: still to come
        δL = mi.Spectrum(δL if δL is not None else 0.0)   # Differential radiance
        # Grey media (one extinction for all channels) composite one transmittance
        grey = all(v.grey for v in volumes)
        T = mi.Float(1.0) if grey else mi.Spectrum(1.0)   # Transmittance from the origin to u
        u = mi.Float(0.0)             # Start of the current step
        u_seg = mi.Float(0.0)         # Start of the current run of full steps
        k = mi.Float(0.0)             # Steps taken since u_seg
        count_steps = self._count_steps
        n_steps = mi.UInt32(0)
        threshold = self.opacity_threshold
        ctx = ea_media.EAContext(-ray.d, ray.wavelengths, scene, self._lights)

        # Empty-space skipping, where the scene's one volume knows its empty bricks.
        # Not in the differential phase: zero density still has a gradient.
        bricks = volumes[0].bricks if len(volumes) == 1 and primal else None
        o_local = volumes[0].to_local @ o if bricks is not None else None
        d_local = volumes[0].to_local @ ray.d if bricks is not None else None
        inv_d_local = 1.0 / d_local if bricks is not None else None
        inv_Δt = 1.0 / Δt

        while dr.hint(march, label="raymarch"):
            u_b, u_event, in_any = step_end(u, u_seg, k, Δt, u_end, u0s, u1s)

            Δ = u_b - u
            u_s = u + ξ * Δ                           # where this step is sampled

            # Sampled in empty space: this step and all that follow with their samples
            # in the empty cube of bricks around it see σ = 0. Jump to the first
            # sampled beyond it.
            skip = mi.Bool(False)
            if dr.hint(bricks is not None, mode="scalar"):
                p_local = o_local + u_s * d_local
                brick = bricks.brick_of(p_local)
                reach = bricks.empty_reach(brick, march)
                skip = march & in_any & (reach > 0.0)
                if skip:           # a symbolic branch: packets in occupied space pass it by
                    u_exit = u_s + bricks.exit_distance(brick, reach, p_local, inv_d_local)
                    k_next = dr.maximum(dr.ceil((u_exit - u_seg) * inv_Δt - ξ), k + 1.0)
                    u_b = dr.minimum(u_seg + k_next * Δt, u_event)
                    k = k_next - 1.0

            # Sample the media inside the step: its emission reaching the origin,
            # and its transmittance
            p = o + u_s * ray.d
            sampled = march & ~skip
            T_step = mi.Float(1.0) if grey else mi.Spectrum(1.0)
            if dr.hint(primal, mode="scalar"):
                if sampled:        # a symbolic branch: packets leaping through empty space pass it by
                    σ, c = sample_media(volumes, u0s, u1s, p, u, ctx, sampled, grey)
                    Le, T_step = step_terms(T, σ, c, Δ)
                    L += Le
            else:
                # Replay (radiative backpropagation): L holds what the rest of the ray
                # adds; the step's parameters act on its own emission and, through
                # its transmittance, on everything behind it.
                with dr.resume_grad():
                    σ, c = sample_media(volumes, u0s, u1s, p, u, ctx, sampled, grey)
                    Le, T_step = step_terms(T, σ, c, Δ)
                    L -= dr.detach(Le)
                    Lo = Le + L * T_step / dr.detach(T_step)
                    Lo = dr.select(march & dr.isfinite(Lo), Lo, 0.0)
                    if dr.hint(mode == dr.ADMode.Backward, mode="scalar"):
                        dr.backward_from(δL * Lo)
                    else:
                        δL += dr.forward_to(Lo)
            T *= dr.detach(T_step)

            # Update loop variables
            at_event = u_b >= u_event
            u_seg = dr.select(at_event, u_b, u_seg)
            k = dr.select(at_event, 0.0, k + 1.0)
            u = mi.Float(u_b)
            if dr.hint(count_steps, mode="scalar"):
                n_steps += 1

            # Stopping criterion: end of the last segment, or early ray termination
            march &= (u < u_end) & (1.0 - (T if grey else dr.max(T)) < threshold)

        T_mean = T if grey else dr.mean(T)
        aovs = self.aov_values(u_end > 0.0, t_begin, o, o + u * ray.d, T_mean, n_steps)
        if dr.hint(primal, mode="scalar"):
            L_bg, opaque = self.background(scene, sampler, ray, si_bg, active)
            L += T * L_bg
            if self._with_alpha:               # only while render() fills a film with alpha
                aovs.append(dr.select(opaque, 1.0, 1.0 - T_mean))
        return (
            L if primal else δL,    # Radiance or differential radiance
            active,                 # Ray validity flag
            aovs,                   # Auxiliary outputs
            L                       # State for the differential phase
        )

    def to_string(self):
        return (f"RayMarchIntegrator[step_size={self.step_size}, "
                f"opacity_threshold={self.opacity_threshold}, jitter={self.jitter}, "
                f"aovs={self.aovs}, nested={self.nested}]")


mi.register_integrator("raymarch", lambda props: RayMarchIntegrator(props))

del RBIntegrator    # ADIntegrator stays: _render_with_alpha splats through it
