"""Implicit volumes: analytic scalar fields with analytic gradients, as ``mi.Volume`` objects.

An implicit volume is defined in its own frame, the *box frame*: the cube ``[-1, 1]³``
that a mitvol volume box (a Mitsuba ``cube``) spans before its ``to_world``. Give the
volume the cube's ``to_world`` and its coordinates are the box's; leave it out and
they are world coordinates. Its value at a world point ``p`` is ``f(q)`` with
``q = to_local · p``, and its world gradient is ``∇_p f = Aᵀ ∇_q f`` with ``A`` the
linear part of ``to_local`` (a non-uniform ``to_world`` turns the sphere into an
ellipsoid, and the gradient follows it).

Why a ``mi.Volume`` subclass: Mitsuba calls a Python volume's ``eval``/``max`` from
C++ (``heterogeneous`` under ``volpath`` and ``raymarch``), and mitvol's media call
its ``eval_1``/``eval_gradient`` from Python. Mitsuba 3.9 has no
``register_volume``; a constructor registered through ``register_texture`` is found
by the XML parser for a ``<volume>`` tag (the parser checks the *object's* type
against the tag, not the registry's name) and by ``mi.load_dict``.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..io.props import matrix


def _finite(name, value, lo=None, plugin="implicit_sphere"):
    value = float(value)
    if not math.isfinite(value) or (lo is not None and value < lo):
        bound = "" if lo is None else f" >= {lo:g}"
        raise ValueError(f"{plugin}: {name} = {value} is invalid: expected a finite value{bound}")
    return value


def _box_to_unit_cube(to_world: np.ndarray) -> mi.ScalarTransform4f:
    """``to_world · translate(-1) · scale(2)``: Mitsuba's base ``Volume`` places the unit
    cube ``[0, 1]³`` with its ``to_world``; this makes its ``bbox()`` that of the box."""
    unit = np.diag([2.0, 2.0, 2.0, 1.0])
    unit[:3, 3] = -1.0
    return mi.ScalarTransform4f(np.ascontiguousarray(to_world @ unit, np.float32))


# ------------------------------------------------------------------ the sphere's field

def sphere_profile(q, center, radius, falloff):
    r"""Value fraction ``s ∈ [0, 1]`` of the sphere at box-frame points ``q``.

    With the signed distance ``d = |q - c| - R`` (negative inside), the value falls
    linearly over a band of width ``w`` inside the surface:

        s = clamp(-d / w, 0, 1)                 (w > 0)
        s = 1 if d <= 0 else 0                  (w = 0: the original renderer's
                                                 test (q - c)·(q - c) - R² <= 0)

    The support is the ball of radius ``R`` for any ``w``, so the silhouette does not
    depend on the falloff. The ramp is linear (not smoothstep) so that the gradient
    is ``1/w`` right up to the surface: a shaded opaque sphere gets its normal from
    its first sample.
    """
    d = dr.norm(q - center) - radius
    ramp = dr.clip(-d / dr.select(falloff > 0.0, falloff, 1.0), 0.0, 1.0)
    return dr.select(falloff > 0.0, ramp, dr.select(d <= 0.0, 1.0, 0.0))


def sphere_profile_gradient(q, center, radius, falloff):
    r"""``∇_q s`` of :func:`sphere_profile`: ``-(q - c)/(w |q - c|)`` inside the band
    ``-w < d < 0``, zero elsewhere (a step has no gradient but at its surface).
    At the centre, where the radial direction is undefined, it is zero."""
    offset = q - center
    dist = dr.norm(offset)
    d = dist - radius
    in_band = (falloff > 0.0) & (d < 0.0) & (d > -falloff) & (dist > 0.0)
    scale = -1.0 / (dr.select(in_band, falloff, 1.0) * dr.select(in_band, dist, 1.0))
    return dr.select(in_band, offset * scale, 0.0)


class ImplicitSphere(mi.Volume):
    r"""
    .. _volume-implicit_sphere:

    Implicit sphere (:monosp:`implicit_sphere`)
    -------------------------------------------

    .. pluginparameters::

     * - center
       - |point|
       - Centre ``c`` of the sphere in the box frame. (Default: (0, 0, 0))
     * - radius
       - |float|
       - Radius ``R`` in the box frame, >= 0. The field is 0 outside the ball.
         (Default: 0.8)
     * - value
       - |float|
       - Value inside the sphere: a density (as ``sigma_t`` of a ``heterogeneous``
         medium) or an intensity (for a classified medium). (Default: 1)
     * - falloff
       - |float|
       - Width ``w`` of the band inside the surface over which the value falls
         linearly from ``value`` (at depth ``w``) to 0 (at the surface), >= 0; 0 is
         a step. A band wider than ``R`` never reaches ``value``. (Default: 0)
     * - resolution
       - |int|
       - Nominal grid resolution reported by ``resolution()``: a marcher that takes
         half a voxel as its default step samples the box ``2·resolution`` times
         across. (Default: 64)
     * - to_world
       - |transform|
       - Maps the box frame (the cube ``[-1, 1]³``) to the world: the enclosing
         ``cube``'s own ``to_world``. ``bbox()`` is that box. (Default: identity)

    The field, with ``q = to_local · p`` and ``d = |q - c| - R``::

        v(p) = value · clamp(-d / w, 0, 1)        (w > 0; a step at d = 0 for w = 0)
        ∇v(p) = Aᵀ · value · (-(q - c) / (w |q - c|))   inside the band, 0 elsewhere

    with ``A`` the linear part of ``to_local``. The gradient points inwards (towards
    higher values): a shading normal is ``n = -∇v/|∇v|``. It is exact (no finite
    differences); in the interior plateau and outside the sphere it is zero, so a
    shaded sphere shows its shading in the band only.

    ``center``, ``radius``, ``value`` and ``falloff`` appear in ``mi.traverse`` and can
    change between renders without a new kernel; ``to_world`` is fixed at load time
    (Mitsuba's ``bbox()`` is computed from it once).

    .. tabs::

        .. code-tab:: xml

            <volume type="implicit_sphere" name="volume">
                <point name="center" x="0" y="0" z="0"/>
                <float name="radius" value="0.8"/>
                <float name="falloff" value="0.1"/>
            </volume>

        .. code-tab:: python

            mi.load_dict({"type": "implicit_sphere", "radius": 0.8, "falloff": 0.1})
    """

    #: ``eval_gradient`` is exact (mitvol's shading uses it instead of finite differences).
    analytic_gradient = True

    def __init__(self, props: mi.Properties):
        to_world = matrix(props)
        to_world = np.eye(4) if to_world is None else np.asarray(to_world, np.float64)
        if abs(np.linalg.det(to_world[:3, :3])) < 1e-30:
            raise ValueError(f"implicit_sphere: to_world = {to_world.tolist()} is invalid: "
                             "expected an invertible transform")
        base = mi.Properties(props.plugin_name())
        base["to_world"] = _box_to_unit_cube(to_world)
        super().__init__(base)
        self._id = props.id()

        center = props.get("center", [0.0, 0.0, 0.0])
        center = [_finite(f"center[{i}]", c) for i, c in enumerate(center)]
        self.center = mi.Point3f(center)
        self.radius = mi.Float(_finite("radius", props.get("radius", 0.8), 0.0))
        self.value = mi.Float(_finite("value", props.get("value", 1.0)))
        self.falloff = mi.Float(_finite("falloff", props.get("falloff", 0.0), 0.0))
        res = int(props.get("resolution", 64))
        if res < 1:
            raise ValueError(f"implicit_sphere: resolution = {res} is invalid: expected an integer >= 1")
        self._resolution = res

        self.to_world_matrix = to_world
        to_local = np.linalg.inv(to_world)
        self.to_local = mi.Transform4f(to_local.astype(np.float32))
        # ∇_p = Aᵀ ∇_q, A the linear part of to_local
        self.gradient_to_world = mi.Matrix3f(np.ascontiguousarray(to_local[:3, :3].T, np.float32))
        self._make_opaque()

    def _make_opaque(self):
        # Values written by params.update() are literals: opaque, or each new value
        # would compile a new kernel.
        dr.make_opaque(self.center, self.radius, self.value, self.falloff,
                       self.to_local, self.gradient_to_world)

    # ------------------------------------------------------------------ parameters

    def traverse(self, cb):
        cb.put("center", self.center, mi.ParamFlags.Differentiable)
        cb.put("radius", self.radius, mi.ParamFlags.Differentiable)
        cb.put("value", self.value, mi.ParamFlags.Differentiable)
        cb.put("falloff", self.falloff, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        for name in ("radius", "falloff"):
            if name in keys:
                _finite(name, dr.slice(getattr(self, name)), 0.0)
        if "value" in keys:
            _finite("value", dr.slice(self.value))
        if "center" in keys:
            for i, c in enumerate(np.array(self.center).ravel()):
                _finite(f"center[{i}]", c)
        self._make_opaque()

    # ------------------------------------------------------------------ evaluation

    def local(self, it: mi.Interaction3f):
        """Box-frame position of the world point ``it.p``."""
        return self.to_local @ mi.Point3f(it.p)

    def eval_1(self, it: mi.Interaction3f, active: mi.Bool = True) -> mi.Float:
        s = sphere_profile(self.local(it), self.center, self.radius, self.falloff)
        return dr.select(active, self.value * s, 0.0)

    def eval(self, it: mi.Interaction3f, active: mi.Bool = True):
        return mi.UnpolarizedSpectrum(self.eval_1(it, active))

    def eval_3(self, it: mi.Interaction3f, active: mi.Bool = True):
        return mi.Vector3f(self.eval_1(it, active))

    def eval_gradient(self, it: mi.Interaction3f, active: mi.Bool = True):
        """``(value, ∇value)`` at the world point ``it.p``; the gradient is a world
        vector (per unit world length)."""
        q = self.local(it)
        s = sphere_profile(q, self.center, self.radius, self.falloff)
        g_local = sphere_profile_gradient(q, self.center, self.radius, self.falloff)
        g = self.gradient_to_world @ (self.value * g_local)
        return (mi.UnpolarizedSpectrum(dr.select(active, self.value * s, 0.0)),
                dr.select(active, g, 0.0))

    def max(self) -> float:
        return max(float(dr.slice(self.value)), 0.0)

    def min(self) -> float:
        """The smallest value of the field (0 outside the sphere, or ``value`` if
        negative): the bottom of a classified medium's default intensity range."""
        return min(float(dr.slice(self.value)), 0.0)

    def max_per_channel(self):
        return [self.max()]

    def channel_count(self) -> int:
        return 1

    def resolution(self):
        return mi.ScalarVector3i(self._resolution, self._resolution, self._resolution)

    def id(self):
        return self._id

    def to_string(self):
        return (f"ImplicitSphere[center={np.array(self.center).ravel().tolist()}, "
                f"radius={float(dr.slice(self.radius))}, value={float(dr.slice(self.value))}, "
                f"falloff={float(dr.slice(self.falloff))}]")


mi.register_texture("implicit_sphere", lambda props: ImplicitSphere(props))
