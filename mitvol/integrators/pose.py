"""The volume's pose: a rigid motion of the box and its grid together, differentiable.

A scene's volume stays where its file and ``to_world`` put it (its *rest* frame); the
pose moves it about its box centre ``c`` by a rotation ``R(ω)`` (``ω`` a rotation
vector: axis times angle in radians) and a translation ``t``::

    x_world = R (x_rest − c) + c + t,        x_rest = Rᵀ (x_world − c − t) + c.

The marcher moves the *rays* instead of the volume: each ray is taken into the rest
frame before the slab test, so boxes, bricks, lookups and the step lattice stay as they
are. Distances along a ray are unchanged by a rigid motion, so surfaces found in the
world still truncate the march at the same ``t``.

Gradients (the replay of ``raymarch``): at every step the sample's rest point is
re-derived from its fixed world point with the pose attached (:meth:`Pose.reattach`),
so the derivative is that of the integrand at fixed points along the world ray. The
entry and exit of the box move with the pose too; their terms (the silhouette) are not
differentiated: exact where the medium is empty at the box's faces (a scan with a
margin of air), which registration needs anyway.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np


def rotation_matrix(ω) -> mi.Matrix3f:
    """Rodrigues' formula ``R = I + a [ω]× + b [ω]×²`` with ``a = sin θ / θ``,
    ``b = (1 − cos θ) / θ²``, ``θ = |ω|``; below ``θ² = 1e-4`` both by their Taylor
    series, so that ``R`` and its derivative are finite at ``ω = 0``."""
    θ2 = dr.squared_norm(ω)
    small = θ2 < 1e-4
    θ = dr.sqrt(dr.select(small, 1.0, θ2))           # never 0 under the root: finite derivative
    a = dr.select(small, 1.0 - θ2 * (1.0 / 6.0) + θ2 * θ2 * (1.0 / 120.0), dr.sin(θ) / θ)
    b = dr.select(small, 0.5 - θ2 * (1.0 / 24.0) + θ2 * θ2 * (1.0 / 720.0), (1.0 - dr.cos(θ)) / (θ * θ))
    K = mi.Matrix3f(0.0, -ω.z, ω.y,
                    ω.z, 0.0, -ω.x,
                    -ω.y, ω.x, 0.0)
    return dr.identity(mi.Matrix3f) + a * K + b * (K @ K)


def rotation_matrix_np(ω) -> np.ndarray:
    """float64 ``R(ω)`` (tests, the reference's placement of a posed volume)."""
    ω = np.asarray(ω, np.float64)
    θ = float(np.linalg.norm(ω))
    if θ == 0.0:
        return np.eye(3)
    k = ω / θ
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(θ) * K + (1.0 - math.cos(θ)) * K @ K


def pose_matrix(ω, t, centre) -> np.ndarray:
    """float64 4×4 world-from-rest matrix of the pose ``(ω, t)`` about ``centre``."""
    m = np.eye(4)
    m[:3, :3] = rotation_matrix_np(ω)
    c = np.asarray(centre, np.float64)
    m[:3, 3] = c + np.asarray(t, np.float64) - m[:3, :3] @ c
    return m


class Pose:
    """``pose_rotation`` (ω) and ``pose_translation`` (t) of ``raymarch``: Dr.Jit
    vectors of width 1, opaque, differentiable; ``centre`` is the volume's box centre,
    set per render from the scene."""

    NAMES = ("pose_rotation", "pose_translation")

    def __init__(self, rotation, translation):
        self.rotation = mi.Vector3f(rotation)
        self.translation = mi.Vector3f(translation)
        self.centre = mi.Point3f(0.0)
        self._check()

    @classmethod
    def from_props(cls, props) -> "Pose | None":
        given = [props.get(name, None) for name in cls.NAMES]
        if all(g is None for g in given):
            return None
        return cls(*[[0.0, 0.0, 0.0] if g is None else list(g) for g in given])

    def _check(self):
        # Opaque first: reading a literal (what params.update() writes) would compile a
        # kernel holding its value, a new one for every edit
        dr.make_opaque(self.rotation, self.translation)
        for name, value in zip(self.NAMES, (self.rotation, self.translation)):
            v = np.array(dr.detach(value), np.float64).ravel()
            if v.size != 3 or not np.all(np.isfinite(v)):
                raise ValueError(f"raymarch: {name} = {v.tolist()} is invalid: expected three finite values")

    def traverse(self, cb):
        cb.put("pose_rotation", self.rotation, mi.ParamFlags.Differentiable)
        cb.put("pose_translation", self.translation, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        self._check()

    def check_scene(self, volumes, clipping, shaded: bool, mode: str):
        """One box volume, unshaded, no world-space clipping planes: refused by name otherwise."""
        if len(volumes) != 1 or volumes[0].to_world is None:
            raise ValueError(f"raymarch: pose_rotation/pose_translation move one box volume: the scene has "
                             f"{len(volumes)} volume(s)" + ("" if len(volumes) != 1 else " that is not a box"))
        if shaded or mode == "iso":
            raise ValueError("raymarch: pose_rotation/pose_translation with a lit volume (shading or mode = "
                             '"iso") is not supported: expected an unshaded medium (the lights stay in the world '
                             "while the volume moves)")
        if clipping.planes:
            raise ValueError("raymarch: pose_rotation/pose_translation with clipping planes is not supported: "
                             "expected no clip_point_i/clip_normal_i (they are in world space; a crop box moves "
                             "with the volume)")
        centre = np.asarray(volumes[0].to_world, np.float64)[:3, 3]
        mi.set_property(self.centre, mi.Point3f(*(float(c) for c in centre)))
        dr.make_opaque(self.centre)

    def to_rest(self, ray: mi.Ray3f) -> mi.Ray3f:
        """``ray`` in the volume's rest frame (same ``t`` along it)."""
        R = rotation_matrix(self.rotation)
        Rt = R.T
        o = Rt @ (ray.o - self.centre - self.translation) + self.centre
        return mi.Ray3f(mi.Point3f(o), mi.Vector3f(Rt @ ray.d), ray.maxt, ray.time, ray.wavelengths)

    def reattach(self, p):
        """The rest point ``p`` with the pose's derivative attached: its world point
        (detached) taken back into the rest frame by the pose as a differentiable value."""
        with dr.suspend_grad():
            x = rotation_matrix(self.rotation) @ (p - self.centre) + self.centre + self.translation
        return mi.Point3f(rotation_matrix(self.rotation).T @ (x - self.centre - self.translation)
                          + self.centre)
