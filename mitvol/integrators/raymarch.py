from __future__ import annotations  # Delayed parsing of type annotations

import contextlib
import math
import time
import types

import drjit as dr
import mitsuba as mi
import numpy as np

from mitsuba.ad.integrators.common import ADIntegrator, RBIntegrator

from ..compositing import step_terms
from ..geometry import cube_to_world
from ..media import EAContext
from ..properties import refuse_unread
from ..shading.lights import SceneLights
from ..skipping import leap
from .aovs import AOV_CHANNELS, aov_names, aov_values, parse_aovs
from .segment_integration import check_segment_medium, march_segments
from . import pixels, probes
from .tolerance import FLOAT32_FLOOR, background_bound, choose, rays_start_outside
from .modes import ModeSettings, march_iso, march_projection, window_value
from .pose import Pose
from .segments import (Clipping, colour_to_spectrum, distance_to_hit, is_null, owned, sample_media, scene_volumes,
                       segments, step_end)

#: The most steps a ray may take along a volume's longest diagonal: a ``step_size``
#: that needs more is refused (a 1024³ volume at half a voxel takes about 3,500; a
#: step of 1e-9 would hang the render for hours, uninterruptibly inside one kernel).
MAX_STEPS_PER_DIAGONAL = 100_000

#: The primal composite march of one unshaded, post-classified volume is software-
#: pipelined (``RayMarchIntegrator.march_pipelined``): each loop iteration interpolates
#: the next step's value while it classifies and composites the step before. False: the
#: plain march (the same image bit for bit; kept for comparisons).
PIPELINE = True

#: Ways to integrate a composite step (see the ``integration`` parameter).
INTEGRATIONS = ("midpoint", "segments")

#: Properties ``raymarch`` takes. ``max_depth`` and ``rr_depth`` are read and
#: ignored (an emission–absorption march has no bounces), so that one scene file
#: sets them for ``volpath`` and still runs under ``raymarch``.
PROPERTIES = ("step_size", "opacity_threshold", "jitter", "skip_empty", "aovs", "hide_emitters",
              "mode", "window_min", "window_max", "attenuation", "iso_value", "iso_colour", "iso_opacity",
              "iso_value_1..3", "iso_colour_1..3", "iso_opacity_1..3",
              "crop_min", "crop_max", "clip_point_0..5", "clip_normal_0..5", "own_min", "own_max", "integration",
              "tolerance", "pose_rotation", "pose_translation",
              "max_depth", "rr_depth", "(a nested integrator)")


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
         reaches this value, in (0, 1]. Gradient renders (``render_forward``,
         ``render_backward``) march whole rays: the gradient is that of the image
         without termination, which the stopped image's own would miss by far in
         dense media. (Default: 0.99)
     * - tolerance
       - |float|
       - The largest error wanted in a pixel (absolute, linear RGB, at the pixel's
         centre, jitter off): ``step_size`` and ``opacity_threshold`` are then chosen,
         at each render, from the data and the transfer function so that the sum of
         their error bounds meets it (see :mod:`mitvol.integrators.tolerance`), the
         step lengthened where probe rays along the cameras' directions show the
         bound loose (:mod:`mitvol.integrators.probes`; cameras outside the volumes). Not
         with ``step_size`` or ``opacity_threshold`` (refused: set them by hand
         instead), nor with jitter; at least 1e-5. Composite mode, ``midpoint``,
         unshaded media whose grids fill their cubes, before an environment.
         (Default: none)
     * - jitter
       - |bool|
       - Start each ray at a random offset within its first step, trading
         wood-grain artifacts for noise. Off: every step is sampled at its midpoint
         and the image is deterministic. (Default: true)
     * - skip_empty
       - |bool|
       - Empty-space skipping: jump over bricks of 8³ voxels where the extinction is
         zero (known for Mitsuba grid media that fill their cube, and for mitvol's
         media, which classify bricks by their transfer function, with 4³ bricks
         where the volume is sparse: :func:`mitvol.skipping.choose_brick_size`). It
         does not change the image. (Default: true)
     * - aovs
       - |string|
       - Extra output channels, ``name:type`` separated by commas, with ``type`` one
         of ``depth``, ``opacity``, ``entry``, ``exit``, ``steps``. (Default: none)
     * - mode
       - |string|
       - ``composite`` (emission–absorption, below), or a projection: ``mip``,
         ``minip``, ``average``, ``attenuated_mip``, ``additive``, or ``iso`` (see
         :mod:`mitvol.integrators.modes` and ``docs/modes.md``). Structural: a new mode
         compiles its kernel once. (Default: composite)
     * - integration
       - |string|
       - ``composite`` mode: ``midpoint`` (each step sampled once) or ``segments``: the
         transfer function integrated exactly within each step, split where the value
         crosses its control points (see :mod:`mitvol.integrators.segment_integration`;
         one unshaded, post-classified volume; not differentiable yet). Structural.
         (Default: midpoint)
     * - window_min, window_max
       - |float|
       - Projection modes: the window of the projected value (the medium's value units:
         ``u`` of a ``classified`` medium, the extinction of Mitsuba's) mapped onto its
         colour map. (Default: the volume's value range)
     * - attenuation
       - |float|
       - ``attenuated_mip``: attenuation per voxel length of windowed value. (Default: 0.05)
     * - iso_value, iso_colour, iso_opacity
       - |float|, |rgb|, |float|
       - ``iso``: the level in the data's units (e.g. HU; normalised by the medium where it
         normalises), the surface's colour and opacity; ``iso_value_1`` … ``iso_value_3``
         (with ``iso_colour_i``, ``iso_opacity_i``) add surfaces, composited nearest
         first. (Default: -, white, 1)
     * - crop_min, crop_max
       - |vector|
       - A crop box in each volume's own ``[0, 1]³`` frame (3D Slicer's ROI): only the
         part of the volume inside it is rendered, in every mode. (Default: none)
     * - clip_point_i, clip_normal_i
       - |point|, |vector|
       - Up to six clipping planes (``i`` = 0…5) in world space; each keeps the side
         its normal points to. (Default: none)
     * - own_min, own_max
       - |vector|
       - Sort-last rendering of one volume in parts: this render takes only the steps
         whose sample lies in ``[own_min, own_max)`` of the volume's ``[0, 1]³``, on the
         step lattice of the whole volume (unlike a crop box, which restarts the steps at
         the cut), so that the parts of a partition, composited front to back
         (premultiplied ``L`` and the ``opacity`` AOV's transmittance), equal the whole.
         One volume; composite (set ``opacity_threshold`` to 1: early termination
         belongs to the whole ray), or mip, minip and average through ``project()`` (the
         parts' values reduce by max, min and sum). Only the steps from one before the
         part's entry to one past its exit are marched. (Default: all of it)
     * - pose_rotation, pose_translation
       - |vector|
       - A rigid motion of the scene's one volume, box and grid together, about its box
         centre: a rotation vector (axis times angle, radians) and a translation (world
         units), differentiable, edited without recompiling: 2D/3D registration
         (:mod:`mitvol.integrators.pose`). Unshaded media, no clipping planes; the
         silhouette's derivative is not taken. (Default: none)
     * - hide_emitters
       - |bool|
       - Hide the emitters seen directly behind (and through) the volumes: the
         background is black and, on a film with alpha (``pixel_format = rgba``),
         transparent. (Default: false)
     * - max_depth, rr_depth
       - |int|
       - Accepted and ignored (there are no bounces to count), so that a scene file
         written for ``volpath`` runs unchanged. ``samples_per_pass``, ``timeout``
         and ``block_size`` are read by Mitsuba's integrator base class and ignored,
         as by Mitsuba's own Python integrators (``prb``, ``prbvolpath``).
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

        tolerance = props.get("tolerance", None)
        self.tolerance = None if tolerance is None else mi.Float(self._check_tolerance(float(tolerance)))
        if tolerance is not None:
            for name, value in (("step_size", step), ("opacity_threshold", props.get("opacity_threshold", None))):
                if value is not None:
                    raise ValueError(f"raymarch: {name} = {value} and tolerance = {tolerance} are both given: "
                                     f"expected one of them (tolerance chooses {name})")
            if bool(props.get("jitter", False)):
                raise ValueError(f"raymarch: jitter = true with tolerance = {tolerance}: expected jitter = false "
                                 "(the tolerance bounds the error at pixel centres, jitter off)")
            self.auto_step = False
        self._tol = _ToleranceState()

        self.jitter = mi.Bool(bool(props.get("jitter", tolerance is None)))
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
        self.modes = ModeSettings(props)        # mode, window, iso-surfaces
        self.mode = self.modes.mode
        self.integration = str(props.get("integration", "midpoint"))
        if self.integration not in INTEGRATIONS:
            raise ValueError(f'raymarch: integration = "{self.integration}" is invalid: expected one of '
                             f'{", ".join(INTEGRATIONS)}')
        if self.integration == "segments" and self.mode != "composite":
            raise ValueError(f'raymarch: integration = "segments" integrates mode = "composite", not "{self.mode}"')
        self.cuts = Clipping.from_props(props)   # crop box, clipping planes, sort-last part
        self.pose = Pose.from_props(props)       # None: the volume stays where the scene puts it
        if self.tolerance is not None and (self.mode != "composite" or self.integration != "midpoint"):
            raise ValueError(f'raymarch: tolerance = {tolerance} chooses the step of mode = "composite", '
                             f'integration = "midpoint": found mode = "{self.mode}", integration = '
                             f'"{self.integration}"')
        refuse_unread(props, "raymarch", PROPERTIES)   # hide_emitters, max_depth, rr_depth: read by the base

        self._volumes = None
        self._with_alpha = False   # sample() appends the alpha (see render)
        self._whole_rays = False   # gradient passes: no early termination (see render_backward)
        self._boundaries = {}      # shape id -> one-shape scene for its own intersection
        self._media = {}           # medium id -> Mitsuba medium behind the EA interface (with its caches)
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
                    f'along the diagonal ({diagonal:.6g}) of volume {name!r}: expected at most '
                    f"{MAX_STEPS_PER_DIAGONAL} (step_size >= {diagonal / MAX_STEPS_PER_DIAGONAL:.3g})")

    @staticmethod
    def _check_tolerance(value):
        if not (FLOAT32_FLOOR <= value < 1.0):
            raise ValueError(f"raymarch: tolerance = {value} is invalid: expected a value in [{FLOAT32_FLOOR:g}, 1) "
                             "(below it float32 round-off on long rays exceeds it)")
        return value

    @staticmethod
    def _check_threshold(value):
        if not (0.0 < value <= 1.0):
            raise ValueError(f"raymarch: opacity_threshold = {value} is invalid: expected a value in (0, 1]")

    def traverse(self, cb):
        super().traverse(cb)
        cb.put("step_size", self.step_size, mi.ParamFlags.NonDifferentiable)
        cb.put("opacity_threshold", self.opacity_threshold, mi.ParamFlags.NonDifferentiable)
        cb.put("jitter", self.jitter, mi.ParamFlags.NonDifferentiable)
        if self.tolerance is not None:
            cb.put("tolerance", self.tolerance, mi.ParamFlags.NonDifferentiable)
        self.modes.traverse(cb)
        self.cuts.traverse(cb)
        if self.pose is not None:
            self.pose.traverse(cb)

    def parameters_changed(self, keys):
        if self.tolerance is not None:
            tolerance = self._check_tolerance(float(dr.slice(self.tolerance)))
            for name in ("step_size", "opacity_threshold"):
                if name in keys:
                    raise ValueError(f"raymarch: {name} is chosen by tolerance = {tolerance:g}: expected no edit "
                                     "of it (edit tolerance, or load the scene without it to set it by hand)")
            if bool(dr.slice(self.jitter)):
                raise ValueError(f"raymarch: jitter = true with tolerance = {tolerance:g}: expected jitter = false")
            dr.make_opaque(self.tolerance)
        if "step_size" in keys:
            step = float(dr.slice(self.step_size))
            self._check_step(step)
            self._check_step_count(step)
            self.auto_step = False
        if "opacity_threshold" in keys:
            self._check_threshold(float(dr.slice(self.opacity_threshold)))
        self.modes.parameters_changed(keys)
        self.cuts.parameters_changed(keys)
        if self.pose is not None:
            self.pose.parameters_changed(keys)
        # Values written by params.update() are literals: make them opaque, or every
        # new value would compile a new kernel.
        dr.make_opaque(self.step_size, self.opacity_threshold, self.jitter)

    def aov_names(self):
        return aov_names(self.aovs)

    # ------------------------------------------------------------------ scene set-up

    def prepare_scene(self, scene: mi.Scene):
        """Find the volumes of ``scene`` and resolve the default step (once per render)."""
        volumes = scene_volumes(scene, cube_to_world, self._boundaries, self._media, self.skip_empty)
        if not volumes:
            raise ValueError("raymarch: the scene has no volume: expected a shape with an "
                             "interior medium (e.g. a cube with a null BSDF and an <medium name=\"interior\">)")
        self._diagonals = [(v.shape.id() or f"the {v.shape.class_name().lower()}", v.diagonal) for v in volumes]
        if self.auto_step:
            # Re-derived at every render (the grid may have been replaced by one of
            # another resolution), in place: mi.traverse() handed out this object
            _write_opaque(self.step_size, min(v.default_step for v in volumes))
        elif self.tolerance is None:           # tolerance: chosen and checked below
            self._check_step_count(float(dr.slice(self.step_size)))

        # Only a scene with visible surfaces pays for the search of what truncates the march.
        self._has_surfaces = any(not is_null(s) for s in scene.shapes())
        if self.tolerance is not None:
            self._apply_tolerance(scene, volumes)
        if self.integration == "segments":
            check_segment_medium(volumes)
        self.cuts.check_scene(volumes, self.mode)
        if self.pose is not None:
            self.pose.check_scene(volumes, self.cuts, _lit(volumes), self.mode)
        self._volumes = volumes
        self._lights = SceneLights(scene)    # Python-side: traced only by a medium that shades
        if self.mode != "composite":
            self.modes.prepare(volumes, self.skip_empty)
        if self.tolerance is not None:
            self._lengthen_by_probes(scene)

    def _apply_tolerance(self, scene, volumes):
        """Choose the step and the threshold for ``tolerance`` (:func:`.tolerance.choose`),
        in place: the kernel reads them as opaque values, so a new choice (a new
        tolerance, a transfer-function edit) compiles nothing."""
        tolerance = float(dr.slice(self.tolerance))
        if self._has_surfaces or self.nested is not None:
            raise ValueError(f"raymarch: tolerance = {tolerance:g} bounds volumes before an environment: the scene "
                             "has visible surfaces or a nested integrator (expected neither)")
        for v in volumes:
            if _lit([v]):
                raise ValueError(f"raymarch: tolerance = {tolerance:g} bounds unshaded media: volume "
                                 f"{v.shape.id()!r} has shading (expected none)")
        # Where rays may start or be cut inside a volume, the bound's end terms hold anywhere in it
        anywhere = (not rays_start_outside(scene, volumes) or self.cuts.cuts_into(volumes)
                    or self.cuts.own is not None or self.pose is not None)
        self._tol.choice = choose(volumes, tolerance, background_bound(scene, self.hide_emitters), self._tol.bounds,
                                  anywhere)
        # The step and the threshold are written once the probes have lengthened the
        # step (_lengthen_by_probes, which prepare_scene calls after this)
        try:
            self._check_step_count(self.choice.step)
        except ValueError as e:
            raise ValueError(f"raymarch: tolerance = {tolerance:g} is invalid for this scene: its step "
                             f"({self.choice.step:.3g}) is too small ({e})") from None

    @property
    def choice(self):
        """What ``tolerance`` chose at the last render (:class:`.tolerance.Choice`), or None."""
        return self._tol.choice

    def _lengthen_by_probes(self, scene):
        """Lengthen the bound's step where the probe rays show it loose
        (:mod:`.probes`): their table is measured once per what the choice depends on,
        and each render takes from it the directions its cameras look along. Not
        where rays may start inside a volume (the probes start outside)."""
        c = self.choice
        if math.isfinite(c.step) and not c.entry_anywhere:
            self._probe(scene, c)
        _write_opaque(self.step_size, c.step)
        _write_opaque(self.opacity_threshold, c.threshold)

    def _probe(self, scene, c):
        allowed = float(dr.slice(self.tolerance)) - c.reference_bound
        if c.key not in self._tol.probed:
            start = time.perf_counter()
            table = probes.measure(self._probe_radiance(scene), c.bound_step, c.max_step, c.reference_step, allowed)
            while len(self._tol.probed) >= PROBE_TABLES:     # each holds the reference render (0.9 MB)
                del self._tol.probed[next(iter(self._tol.probed))]
            self._tol.probed[c.key] = table, time.perf_counter() - start
        table, c.probe_s = self._tol.probed[c.key]
        taken = np.zeros(probes.DIRECTIONS, bool)
        for sensor in scene.sensors():
            taken |= probes.in_view(*probes.view_cone(sensor))
        # The bisections depend on the directions taken: cached per set of them (a
        # camera move that keeps it renders no probe)
        refined = (c.key, taken.tobytes())
        if refined not in self._tol.refined:
            if len(self._tol.refined) > 256:
                self._tol.refined.clear()
            self._tol.refined[refined] = probes.refine(self._probe_radiance(scene), table, c.bound_step, allowed,
                                                       taken)
        c.step, c.probed = self._tol.refined[refined]

    def _probe_radiance(self, scene):
        """``Δ ↦`` the probe rays' radiance at step ``Δ`` (numpy, rays × channels)."""
        bbox = scene.bbox()
        box = np.r_[np.array(bbox.min, np.float64).ravel(), np.array(bbox.max, np.float64).ravel()]

        def radiance(step, reference=False):
            # The reference terminates later than the image (its bound's share, see choose())
            _write_opaque(self.step_size, step)
            _write_opaque(self.opacity_threshold,
                          self.choice.reference_threshold if reference else self.choice.threshold)
            whole, self._whole_rays = self._whole_rays, False     # as the image: with termination
            try:
                with dr.suspend_grad():
                    ray, sampler = probes.probe_rays(box[:3], box[3:])      # traced anew: see there
                    L = self.sample(dr.ADMode.Primal, scene, sampler, ray, None, None, mi.Bool(True))[0]
            finally:
                self._whole_rays = whole
            return np.array(L, np.float64).T          # (rays, channels)
        return radiance

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        """``ADIntegrator.render`` with two changes: a film with alpha gets the volumes'
        opacity as its alpha (Mitsuba's splats the ``valid`` mask, 0 or 1; ``sample()``
        appends the opacity as a last AOV while this runs), and one ray per pixel
        writes the film's block directly (:mod:`.pixels`) instead of splatting it."""
        if not develop:
            raise ValueError("raymarch: develop = False is invalid: expected develop = True (an AD integrator "
                             "develops its film)")
        self.prepare_scene(scene)
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        film = sensor.film()
        with_alpha = mi.has_flag(film.flags(), mi.FilmFlags.Alpha)
        with dr.suspend_grad():
            sampler, spp = self.prepare(sensor=sensor, seed=seed, spp=spp, aovs=self.aov_names())
            ray, weight, pos = self.sample_rays(scene, sensor, sampler)
            self._with_alpha = with_alpha
            try:
                L, valid, aovs, _ = self.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler,
                                                ray=ray, δL=None, state_in=None, active=mi.Bool(True))
            finally:
                self._with_alpha = False
            alpha = dr.select(valid, aovs.pop() if with_alpha else 1.0, 0.0)
            if pixels.writes_directly(film, spp):
                block = pixels.block(film, pixels.channels(film, L * weight, alpha, aovs))
            else:
                block = film.create_block()
                block.set_coalesce(block.coalesce() and spp >= 4)      # as ADIntegrator.render
                ADIntegrator._splat_to_block(block, film, pos, value=L * weight, weight=1.0, alpha=alpha,
                                             aovs=aovs, wavelengths=ray.wavelengths)
            film.put_block(block)
            return film.develop()

    # Gradients of the image without early termination. A ray stopped at the step where
    # its opacity passes the threshold drops what lies behind; the stopped image's own
    # gradient counts the background it lets through (T_stop·L_bg, T_stop up to 1 - θ)
    # as if nothing behind would absorb it: on dense media 40 % off at θ = 0.99
    # (docs/inverse.md). The gradient passes (their primal replay and the adjoint one
    # alike) march whole rays instead; the image itself keeps the threshold.
    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        with self._marching_whole_rays():
            return super().render_forward(scene, params, sensor, seed, spp)

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        with self._marching_whole_rays():
            return super().render_backward(scene, params, grad_in, sensor, seed, spp)

    @contextlib.contextmanager
    def _marching_whole_rays(self):
        self._whole_rays = True
        try:
            yield
        finally:
            self._whole_rays = False

    # ------------------------------------------------------------------ light transport

    def begin(self, scene, ray, active):
        """What every march starts from: the volumes (set up at the first render traced
        without ``render()``), the ray and mask as copies, and the first visible surface
        ``si`` with its distance (None and inf in a scene without surfaces)."""
        if self._volumes is None:
            self.prepare_scene(scene)
        ray, active = mi.Ray3f(ray), mi.Bool(active)
        si_bg, t_surface = None, math.inf
        if self._has_surfaces:
            si_bg, t_surface = self.first_surface(scene, ray, active)
        return self._volumes, ray, active, si_bg, t_surface

    def aov_points(self, world_ray, o, d, t_begin, u):
        """The entry and exit points the AOVs show: ``o`` and ``o + u·d`` in the frame of
        the march, taken along the world's ray where a pose moved the march's frame."""
        if self.pose is not None:
            return world_ray(t_begin), world_ray(t_begin + u)
        return o, o + u * d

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

    @staticmethod
    def step_contribution(volumes, u0s, u1s, p, u, ctx, active, grey, T, Δ):
        """What the step of length ``Δ`` sampled at ``p`` adds, ``T·α·c``, and its
        transmittance ``1 - α`` (see :func:`mitvol.compositing.step_terms`)."""
        σ, c = sample_media(volumes, u0s, u1s, p, u, ctx, active, grey)
        return step_terms(T, σ, c, Δ)

    @staticmethod
    def replay_step(mode, Le, T_step, L, δL, march):
        """Radiative backpropagation of one step: ``L`` holds what the rest of the ray
        adds; the step's parameters act on its own emission ``Le`` and, through its
        transmittance ``T_step``, on all behind it. Returns the updated ``(L, δL)``."""
        L = L - dr.detach(Le)
        Lo = Le + L * T_step / dr.detach(T_step)
        Lo = dr.select(march & dr.isfinite(Lo), Lo, 0.0)
        if mode == dr.ADMode.Backward:
            dr.backward_from(δL * Lo)
        else:
            δL = δL + dr.forward_to(Lo)
        return L, δL

    @staticmethod
    def _step_plan(bricks, ray_local, u, u_seg, k, Δt, inv_Δt, ξ, u_end, u0s, u1s, march):
        """One step's extent, sample point and leap, and the loop state after it (before
        termination): ``(u_s, Δ, skip, u_b, u_seg, k)``."""
        u_b, u_event, in_any = step_end(u, u_seg, k, Δt, u_end, u0s, u1s)
        Δ = u_b - u
        u_s = u + ξ * Δ
        skip = mi.Bool(False)
        if bricks is not None:
            skip, u_b, k = leap(bricks, ray_local, u_s, u_seg, k, Δt, inv_Δt, ξ, u_b, u_event, march, in_any)
        at_event = u_b >= u_event
        u_seg = dr.select(at_event, u_b, u_seg)
        k = dr.select(at_event, 0.0, k + 1.0)
        return u_s, Δ, skip, u_b, u_seg, k

    @dr.syntax
    def march(self, mode, volumes, o, d, ξ, Δt, inv_Δt, u0s, u1s, u_end, ctx, bricks, ray_local, threshold, grey,
              count_steps, k_stop, march, L, δL, T, u, u_seg, k, n_steps):
        """The march of any media, primal or the differential phase of radiative
        backpropagation (``mode``): each step planned, sampled and composited in turn.
        Returns ``(L, δL, T, u, n_steps)``. Its loop state is what changes (``δL`` only
        where forward mode accumulates it), so that Dr.Jit records the loop once."""
        primal = mode == dr.ADMode.Primal
        # What the loop only reads, behind one namespace (not traversed): @dr.syntax makes
        # every name the loop reads loop state (the integrator too, whose opaque step,
        # threshold and jitter Dr.Jit traverses), and Dr.Jit then recorded the loop twice
        # to drop the 34 of its 42 variables that never change
        fixed = types.SimpleNamespace(plan=self._step_plan, contribution=self.step_contribution,
                                      replay=self.replay_step, pose=self.pose, own=self.cuts.own, mode=mode,
                                      volumes=volumes, o=o, d=d, ξ=ξ, Δt=Δt, inv_Δt=inv_Δt, u0s=u0s, u1s=u1s,
                                      u_end=u_end, ctx=ctx, bricks=bricks, ray_local=ray_local, threshold=threshold,
                                      k_stop=k_stop, δL=δL)
        counted = n_steps if count_steps else None      # loop state only where the AOV counts
        accumulated = mode == dr.ADMode.Forward         # δL: loop state only where it accumulates
        δL = δL if accumulated else None
        while dr.hint(march, label="raymarch"):

            # ----------- Step end: a full step, cut at the next event, or a leap
            # over empty bricks to the next step sampled beyond (and the lattice's
            # place after it, u_seg and k)

            u_s, Δ, skip, u_b, u_seg, k = fixed.plan(fixed.bricks, fixed.ray_local, u, u_seg, k, fixed.Δt,
                                                     fixed.inv_Δt, fixed.ξ, fixed.u_end, fixed.u0s, fixed.u1s, march)

            # ----------- Sample the media: the step's emission and transmittance

            p = fixed.o + u_s * fixed.d
            sampled = march & ~skip
            if dr.hint(fixed.own is not None, mode="scalar"):
                sampled &= owned(fixed.volumes[0], fixed.own, p)   # sort-last: this part's steps only
            T_step = mi.Float(1.0) if grey else mi.Spectrum(1.0)
            if dr.hint(primal, mode="scalar"):
                if sampled:        # a symbolic branch: packets leaping through empty space pass it by
                    Le, T_step = fixed.contribution(fixed.volumes, fixed.u0s, fixed.u1s, p, u, fixed.ctx, sampled,
                                                    grey, T, Δ)
                    L += Le

            # ----------- Differential phase (radiative backpropagation) ---------

            else:
                with dr.resume_grad():
                    if dr.hint(fixed.pose is not None, mode="scalar"):
                        p = fixed.pose.reattach(p)     # the sample's point as a function of the pose
                    Le, T_step = fixed.contribution(fixed.volumes, fixed.u0s, fixed.u1s, p, u, fixed.ctx, sampled,
                                                    grey, T, Δ)
                    if dr.hint(accumulated, mode="scalar"):
                        L, δL = fixed.replay(fixed.mode, Le, T_step, L, δL, march)
                    else:                     # backward: δL only weights what propagates
                        L, _ = fixed.replay(fixed.mode, Le, T_step, L, fixed.δL, march)

            # ----------- Update loop variables ----------------------------------

            T *= dr.detach(T_step)
            u = mi.Float(u_b)
            if dr.hint(count_steps, mode="scalar"):
                counted += 1

            # ----------- Stop: end of the last segment, or early ray termination

            march &= (u < fixed.u_end) & (1.0 - (T if grey else dr.max(T)) < fixed.threshold)
            if dr.hint(fixed.k_stop is not None, mode="scalar"):
                march &= k < fixed.k_stop
        return L, (δL if accumulated else fixed.δL), T, u, (counted if count_steps else n_steps)

    @dr.syntax
    def march_pipelined(self, volume, o, d, ξ, Δt, inv_Δt, u_end, ctx, bricks, ray_local,
                        threshold, count_steps, march, L, T, u, u_seg, k, n_steps):
        """The primal composite march of one grey volume whose medium splits its sample
        (``splits_ea``), software-pipelined: each iteration plans the next step and
        interpolates its value while it classifies and composites the step before (the
        first step is planned and read before the loop). Every step's arithmetic is
        the plain march's, so the image and the AOVs are too, bit for bit."""
        medium = volume.medium
        ctx = ctx.in_grid(volume.to_grid)
        u0s, u1s = [mi.Float(0.0)], [u_end]
        # ----------- Step 0 planned and its value read before the loop
        u_s, Δ, skip, u_next, u_seg_next, k_next = self._step_plan(
            bricks, ray_local, u, u_seg, k, Δt, inv_Δt, ξ, u_end, u0s, u1s, march)
        sampled = march & ~skip
        v = medium.ea_value(o + u_s * d, ctx, sampled)
        # What the loop only reads, behind one namespace (not traversed): @dr.syntax makes
        # every name the loop reads loop state, and Dr.Jit then recorded the loop twice to
        # drop the 56 of its 69 variables that never change
        fixed = types.SimpleNamespace(plan=self._step_plan, medium=medium, ctx=ctx, o=o, d=d, ξ=ξ, Δt=Δt,
                                      inv_Δt=inv_Δt, u_end=u_end, bricks=bricks, ray_local=ray_local,
                                      threshold=threshold, u0s=u0s, u1s=u1s)
        counted = n_steps if count_steps else None      # loop state only where the AOV counts
        while dr.hint(march, label="raymarch"):
            u = mi.Float(u_next)                      # where step n ends (the exit AOV's, at the last)
            # ----------- Plan step n + 1 (where step n does not end the segment)
            ahead = march & (u < fixed.u_end)
            u_s1, Δ1, skip1, u_next, u_seg_next, k_next = fixed.plan(
                fixed.bricks, fixed.ray_local, u_next, u_seg_next, k_next, fixed.Δt, fixed.inv_Δt, fixed.ξ,
                fixed.u_end, fixed.u0s, fixed.u1s, ahead)
            sampled1 = ahead & ~skip1
            v1 = mi.Float(0.0)
            T_step = mi.Float(1.0)
            if sampled | sampled1:
                # ------- Step n + 1's value, and step n classified and composited
                v1 = fixed.medium.ea_value(fixed.o + u_s1 * fixed.d, fixed.ctx, sampled1)
                σ, c = fixed.medium.eval_ea_from(fixed.o + u_s * fixed.d, v, fixed.ctx, sampled)
                Le, T_s = step_terms(T, dr.select(sampled, mi.Float(σ), 0.0), colour_to_spectrum(c), Δ)
                L = dr.select(sampled, L + Le, L)
                T_step = dr.select(sampled, T_s, T_step)
            T *= T_step
            if dr.hint(count_steps, mode="scalar"):
                counted += 1
            march &= (u < fixed.u_end) & (1.0 - T < fixed.threshold)
            sampled, Δ, u_s, v = sampled1 & march, Δ1, u_s1, v1
        return L, T, u, (counted if count_steps else n_steps)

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
        if dr.hint(self.mode != "composite" or self.integration != "midpoint", mode="scalar"):
            if dr.hint(not primal, mode="scalar"):
                raise ValueError(f'raymarch: mode = "{self.mode}", integration = "{self.integration}" is not '
                                 'differentiable: gradients need mode = "composite", integration = "midpoint"')
            return self.sample_mode(scene, sampler, ray, active)
        # --------------------- What lies behind the volumes ----------------------

        volumes, ray, active, si_bg, t_surface = self.begin(scene, ray, active)

        # -------- Segments: each volume's [t_enter, t_exit] clipped to [0, t_surface]

        # A posed volume is marched along the ray taken into its rest frame (same t)
        world_ray, ray = ray, (self.pose.to_rest(ray) if self.pose is not None else ray)
        # Marched in u = t - t_begin from the origin o re-based at the first entry
        march, t_begin, o, u0s, u1s, u_end = segments(volumes, ray, active, t_surface, self.cuts.active)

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
        threshold = mi.Float(1.0) if self._whole_rays else self.opacity_threshold
        ctx = EAContext(-ray.d, ray.wavelengths, scene, self._lights)

        # Empty-space skipping, where the scene's one volume knows its empty bricks.
        # Not in the differential phase: zero density still has a gradient.
        bricks = volumes[0].bricks if len(volumes) == 1 and primal else None
        ray_local = bricks.local_ray(volumes[0].to_local, o, ray.d) if bricks is not None else None
        inv_Δt = 1.0 / Δt

        # Sort-last: march only the lattice's steps around the owned part (the others own nothing)
        k_stop = None
        if dr.hint(self.cuts.own is not None, mode="scalar"):
            k, k_stop, owns = self.cuts.own_steps(volumes[0], o, ray.d, Δt)
            u = dr.minimum(k * Δt, u_end)             # where the whole lattice's step k starts
            march &= owns

        pipelined = (PIPELINE and primal and k_stop is None and grey and len(volumes) == 1
                     and getattr(volumes[0].medium, "splits_ea", lambda: False)())
        if dr.hint(pipelined, mode="scalar"):
            L, T, u, n_steps = self.march_pipelined(volumes[0], o, ray.d, ξ, Δt, inv_Δt, u_end, ctx, bricks,
                                                    ray_local, threshold, count_steps, march, L, T, u, u_seg, k,
                                                    n_steps)
        else:
            L, δL, T, u, n_steps = self.march(mode, volumes, o, ray.d, ξ, Δt, inv_Δt, u0s, u1s, u_end, ctx, bricks,
                                              ray_local, threshold, grey, count_steps, k_stop, march, L, δL, T, u,
                                              u_seg, k, n_steps)

        # --------------------- Background and outputs ----------------------

        T_mean = T if grey else dr.mean(T)
        entry, exit = self.aov_points(world_ray, o, ray.d, t_begin, u)
        aovs = aov_values(self.aovs, u_end > 0.0, t_begin, entry, exit, T_mean, n_steps)
        if dr.hint(primal, mode="scalar"):
            L_bg, opaque = self.background(scene, sampler, world_ray, si_bg, active)
            L += T * L_bg
            if self._with_alpha:               # only while render() fills a film with alpha
                aovs.append(dr.select(opaque, 1.0, 1.0 - T_mean))
        return (
            L if primal else δL,    # Radiance or differential radiance
            active,                 # Ray validity flag
            aovs,                   # Auxiliary outputs
            L                       # State for the differential phase
        )

    def sample_mode(self, scene, sampler, ray, active):
        """A projection or iso-surface mode (:mod:`mitvol.integrators.modes`)."""
        volumes, ray, active, si_bg, t_surface = self.begin(scene, ray, active)
        volume = volumes[0]
        ξ = dr.select(self.jitter, sampler.next_1d(active), 0.5)
        L_bg, opaque = self.background(scene, sampler, ray, si_bg, active)
        world_ray = ray
        if self.pose is not None:
            ray = self.pose.to_rest(ray)           # the rest frame's ray (same t): depths stay the world's
        ctx = EAContext(-ray.d, ray.wavelengths, scene, self._lights)
        if self.integration == "segments":
            L_v, T, o, u_end, t_begin, u = march_segments(volume, ray, self.step_size, t_surface, active,
                                                          self.opacity_threshold, self.cuts.active)
            L = L_v + T * L_bg
            alpha = dr.select(opaque, 1.0, 1.0 - T)
            entry, exit = self.aov_points(world_ray, o, ray.d, t_begin, u)
            aovs = aov_values(self.aovs, u_end > 0.0, t_begin, entry, exit, T, mi.UInt32(0))
            if self._with_alpha:
                aovs.append(alpha)
            return L, active, aovs, L
        if self.mode == "iso":
            L_iso, T, t_hit, hit = march_iso(volume, ray, ξ, self.step_size, t_surface, active, self.modes.iso, ctx,
                                             self.opacity_threshold, self.cuts.active)
            L = L_iso + T * L_bg
            alpha = dr.select(opaque, 1.0, 1.0 - T)
            depth = dr.select(hit, t_hit, 0.0)
        else:
            m = self.modes
            value, L_sum, A, entered = march_projection(
                self.mode, volume, ray, ξ, self.step_size, t_surface, active, ctx, m.bricks,
                m.window_min, m.window_max, m.attenuation, m.voxel, self.cuts.active)
            w = window_value(value, m.window_min, m.window_max)
            if self.mode == "additive":
                a = dr.minimum(A, 1.0)
                L = L_sum + (1.0 - a) * L_bg
            else:
                a = dr.select(entered, 1.0, 0.0)
                L = dr.select(entered, colour_to_spectrum(volume.medium.value_colour(w, entered)), L_bg)
            alpha = dr.select(opaque, 1.0, a)
            depth = mi.Float(0.0)
        aovs = [depth if kind == "depth" else (alpha if kind == "opacity" else mi.Float(0.0))
                for _, kind in self.aovs for _ in AOV_CHANNELS[kind]]
        if self._with_alpha:
            aovs.append(alpha)
        return L, active, aovs, L

    def project(self, scene, sampler, ray, active=True):
        """A sort-last part's share of a projection (``mode`` mip, minip, average or
        additive, with ``own_min``/``own_max``): ``(m, entered)``, ``m`` the maximum or
        minimum of the samples it owns, or their ``Σ s·Δ`` over the whole chord's length,
        before the window; the parts' ``m`` reduce (max, min, sum) to the whole ray's,
        which ``sample`` windows and colours. ``additive``: ``(L, A)``, the part's sums of
        ``α·c`` and of ``α`` over its samples (the parts' add up to the whole ray's, which
        ``sample`` shows as ``L + (1 − min(A, 1))·L_bg``). ``ξ`` is drawn as ``sample``
        draws it."""
        if self.mode not in ("mip", "minip", "average", "additive") or self.cuts.own is None:
            raise ValueError(f'raymarch: project() renders a part (own_min/own_max) of mode = mip, minip, '
                             f'average or additive: the integrator has mode = "{self.mode}"'
                             f'{"" if self.cuts.own is not None else " and no own box"}')
        volumes, ray, active, _, t_surface = self.begin(scene, ray, active)
        ξ = dr.select(self.jitter, sampler.next_1d(active), 0.5)
        ctx = EAContext(-ray.d, ray.wavelengths, scene, self._lights)
        m = self.modes
        value, L, A, entered = march_projection(
            self.mode, volumes[0], ray, ξ, self.step_size, t_surface, active, ctx, None,
            m.window_min, m.window_max, m.attenuation, m.voxel, self.cuts.active, own=self.cuts)
        if self.mode == "additive":
            return L, A
        return value, entered

    def to_string(self):
        return (f"RayMarchIntegrator[step_size={self.step_size}, "
                f"opacity_threshold={self.opacity_threshold}, jitter={self.jitter}, "
                f"aovs={self.aovs}, nested={self.nested}]")


def _write_opaque(target: mi.Float, value: float) -> None:
    """Write ``value`` into the scalar parameter ``target`` in place (``mi.traverse``
    handles stay live), opaque (a new value compiles nothing), and only where its
    float32 differs (an unchanged value allocates no new variable)."""
    if float(dr.slice(target)) != float(np.float32(value)):
        mi.set_property(target, mi.Float(value))
        dr.make_opaque(target)


#: The probes' tables kept (the latest: a viewer's edits back and forth find theirs).
PROBE_TABLES = 8


class _ToleranceState:
    """What ``tolerance`` keeps between renders: the choice, the data side of the bound
    per volume, the probes' tables. A plain object, not attributes of the
    integrator: Dr.Jit traverses those while it traces ``sample()`` (dataclasses, dicts
    and tuples included), and with these caches among them tracing took 1.5 ms longer
    per frame (measured: 2.8 against 1.3 ms on a 64³ grid)."""

    def __init__(self):
        self.choice = None
        self.bounds = {}
        self.probed = {}
        self.refined = {}


def _lit(volumes) -> bool:
    """Whether a volume's medium shades (its samples depend on the lights)."""
    return any(getattr(v.medium, "shading", None) is not None for v in volumes)


mi.register_integrator("raymarch", lambda props: RayMarchIntegrator(props))

del RBIntegrator    # ADIntegrator stays: render splats through it
