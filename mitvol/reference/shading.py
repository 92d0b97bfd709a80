r"""Blinn–Phong shading of a classified medium, and its emission–absorption integral.

The model is the one ``docs/shading.md`` states for mitvol's ``blinn_phong`` shading,
written again from that definition (numpy only, no code of the renderer). At a point
``p`` of a ray with unit direction ``d``, with normalised intensity ``s(p)`` and
classified colour ``c = tf.colour(s)``:

* the gradient of the interpolant ``f`` (the data's ``gridvolume`` field) by central
  differences along the world axes, ``∂_i f ≈ (f(p + h_i e_i) - f(p - h_i e_i))/(2 h_i)``,
  with ``h_i`` half a voxel: half the world extent of the grid's bounding box along
  axis ``i`` over its resolution there (:func:`half_voxel`); ``∇s = ∇f/(hi - lo)``;
* the normal ``n = -∇s/|∇s|`` where ``|∇s| > gradient_threshold``; elsewhere the sample
  is not shaded and keeps ``c``;
* with ``v = -d``, ambient radiance ``L_a`` and directional lights ``(l_j, E_j)`` (``l_j``
  the unit direction towards the light, ``E_j`` its irradiance)::

      C = k_a·c·L_a + Σ_j [k_d·c·E_j·max(n·l_j, 0) + k_s·E_j·max(n·h_j, 0)^α·[n·l_j > 0]],
      h_j = (l_j + v)/|l_j + v|   (no highlight where l_j + v = 0).

The lights are not attenuated by the medium (local shading).

:func:`integrate_shaded` integrates ``L = ∫ T σ C dt + T(D) L_bg`` along rays: the chord
is cut at the lattice planes of the centre lookup and of the six stencil lookups
``p ± h_i e_i`` (so that every lookup, and so ``∇f``, is one cubic per piece), then where
``s`` crosses the transfer function's control points and where ``n·l_j`` changes sign
(the roots of the cubic ``-∇f·l_j``: the diffuse term's kink and the specular term's
switch). On each resulting sub-interval ``σ`` is a cubic (``τ`` exact) and ``C`` is
smooth but not polynomial (normalisation, powers), integrated by Gauss–Legendre of
order ``order`` on parts of optical depth at most ``tau_max``. Left inside a
sub-interval: ``max(n·h, 0)^α``, ``C^{⌈α⌉-1}`` where ``n·h`` changes sign, and the
threshold ``|∇s| = gradient_threshold`` (crossed on a set of measure zero for a field
without plateaus). Without the ``n·l`` cuts the quadrature error is a non-smooth function of the
parameters and finite differences of the result wander: on a derivative along the
grid's values (tests/test_gradients_fd.py) orders 12 and 24 differed by 1.8e-3
relative without them, by 1e-11 with them.

numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .checks import _background, _fail, _rays, _rgb
from .classification import _level_crossings
from .geometry import box_chord
from .integral import EAResult
from .lattice import _grid_frame, _lattice_pieces, _piece_cubics, grid_interpolate
from .media import ClassifiedMedium
from .polynomials import _bernstein_max, _polyint, _polyshift, _polyval
from .quadrature import _gauss
from .ragged import _exclusive_cumsum, _per_ray_sum, _ragged

#: Most equal parts a sub-interval is split into for the quadrature.
MAX_PARTS = 1024


@dataclass(frozen=True)
class BlinnPhong:
    """The coefficients of Blinn–Phong shading (the defaults of mitvol's plugin)."""

    k_a: float = 0.1
    k_d: float = 0.7
    k_s: float = 0.2
    shininess: float = 10.0
    gradient_threshold: float = 1e-3

    def __post_init__(self):
        for name in ("k_a", "k_d", "k_s", "shininess", "gradient_threshold"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                _fail(name, value, "a finite value >= 0")
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class DirectionalLight:
    """A light from infinitely far away: ``direction`` is where its light travels
    (Mitsuba's ``directional`` emitter), ``irradiance`` its RGB irradiance."""

    direction: np.ndarray
    irradiance: float | np.ndarray = 1.0

    def __post_init__(self):
        d = np.asarray(self.direction, np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0.0:
            _fail("direction", self.direction, "a finite non-zero 3-vector")
        object.__setattr__(self, "direction", d / np.linalg.norm(d))
        object.__setattr__(self, "irradiance", _rgb(self.irradiance, "irradiance"))

    @property
    def towards(self) -> np.ndarray:
        """The unit direction from a lit point towards the light."""
        return -self.direction


def half_voxel(data_shape, grid_to_world) -> np.ndarray:
    """Per world axis, half the extent of a voxel: half of the grid's world bounding box
    over its resolution (``data_shape`` is ``(Z, Y, X, ...)``)."""
    corners = np.array([[x, y, z, 1.0] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    world = corners @ np.asarray(grid_to_world, np.float64).T
    extent = world[:, :3].max(axis=0) - world[:, :3].min(axis=0)
    res = np.array(data_shape[2::-1], np.float64)
    return 0.5 * extent / np.maximum(res, 1.0)


def central_gradient(data, grid_to_world, points, h) -> np.ndarray:
    """``∇f`` of the interpolant by central differences of half-width ``h`` (per world
    axis) at world ``points`` (``(..., 3)``)."""
    a = np.asarray(data, np.float64)
    if a.ndim == 4:
        if a.shape[3] != 1:
            _fail("data.shape", a.shape, "one channel (an intensity)")
        a = a[..., 0]
    p = np.asarray(points, np.float64)
    g = np.zeros(p.shape)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h[i]
        g[..., i] = (grid_interpolate(a, grid_to_world, p + e)
                     - grid_interpolate(a, grid_to_world, p - e)) / (2.0 * h[i])
    return g


def blinn_phong(n, v, c, lights, ambient, shading: BlinnPhong) -> np.ndarray:
    """``C`` for unit normals ``n``, unit directions to the viewer ``v`` and colours ``c``
    (``(..., 3)`` each), lights ``[DirectionalLight]`` and ambient radiance (RGB)."""
    L_a = _rgb(ambient, "ambient")
    C = shading.k_a * c * L_a
    for light in lights:
        l = light.towards
        n_dot_l = n @ l
        C = C + shading.k_d * c * light.irradiance * np.maximum(n_dot_l, 0.0)[..., None]
        s = l + v
        norm = np.linalg.norm(s, axis=-1, keepdims=True)
        half = np.where(norm > 1e-6, s / np.where(norm > 1e-6, norm, 1.0), 0.0)
        n_dot_h = np.sum(n * half, axis=-1)
        lit = (n_dot_l > 0.0) & (n_dot_h > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            power = np.where(lit, np.minimum(np.where(lit, n_dot_h, 1.0), 1.0) ** shading.shininess, 0.0)
        C = C + shading.k_s * light.irradiance * power[..., None]
    return C


def shaded_colour(medium: ClassifiedMedium, shading: BlinnPhong, lights, ambient, points, view, h=None):
    """``(σ, C)`` at world ``points`` seen from unit directions ``view`` (towards the
    viewer), both ``(..., 3)``: the extinction and the shaded colour of the module's
    model (``c`` itself where the gradient is below the threshold)."""
    lo, hi = medium.data_range
    h = half_voxel(medium.data.shape, medium.grid_to_world) if h is None else np.asarray(h, np.float64)
    s = (grid_interpolate(medium.data, medium.grid_to_world, points)[..., 0] - lo) / (hi - lo)
    c = medium.tf.colour(s)
    grad = central_gradient(medium.data, medium.grid_to_world, points, h) / (hi - lo)
    norm = np.linalg.norm(grad, axis=-1)
    valid = norm > shading.gradient_threshold
    n = -grad / np.where(valid, norm, 1.0)[..., None]
    C = blinn_phong(n, view, c, lights, ambient, shading)
    return medium.scale * medium.tf.opacity(s), np.where(valid[..., None], C, c)


def _cut_pieces(o, d, t0, t1, frames_origins, grid_to_world, res):
    """The chords cut at the lattice planes seen from each origin shift: ``(ray, ta, tb)``
    in order along each ray."""
    rays, ts = [np.arange(len(o)), np.arange(len(o))], [t0, t1]
    for shift in frames_origins:
        ray, ta, tb, _, _ = _lattice_pieces(o + shift, d, t0, t1, grid_to_world, res)
        rays += [ray, ray]
        ts += [ta, tb]
    ray = np.concatenate(rays)
    t = np.concatenate(ts)
    order = np.lexsort((t, ray))
    ray, t = ray[order], t[order]
    same = (ray[1:] == ray[:-1]) & (t[1:] > t[:-1])
    return ray[:-1][same], t[:-1][same], t[1:][same]


def integrate_shaded(medium: ClassifiedMedium, shading: BlinnPhong, lights, ambient, origins, directions,
                     background=0.0, *, h=None, order: int = 12, tau_max: float = 0.5,
                     chunk: int = 128) -> EAResult:
    """The emission–absorption integral of a shaded classified medium along rays
    ``o + t·d`` (unit ``d``), ``t ≥ 0``: ``L``, ``T``, ``τ`` and ``hit`` as
    :func:`~.integral.integrate` returns them. ``lights``: a list of
    :class:`DirectionalLight`; ``ambient``: the ambient radiance (RGB, e.g. a constant
    environment's); ``h``: the central differences' half-widths per world axis
    (default :func:`half_voxel`)."""
    if not isinstance(medium, ClassifiedMedium):
        _fail("medium", type(medium).__name__, "a ClassifiedMedium")
    if not isinstance(shading, BlinnPhong):
        _fail("shading", type(shading).__name__, "a BlinnPhong")
    if not all(isinstance(light, DirectionalLight) for light in lights):
        _fail("lights", [type(x).__name__ for x in lights], "a list of DirectionalLight")
    if not (isinstance(order, (int, np.integer)) and 1 <= order <= 64):
        _fail("order", order, "an integer in [1, 64]")
    o, d, lead = _rays(origins, directions)
    n = len(o)
    bg = _background(background, n)
    h = half_voxel(medium.data.shape, medium.grid_to_world) if h is None else np.asarray(h, np.float64)
    t0, t1, hit = box_chord(o, d, medium.to_world)
    t0 = np.maximum(t0, 0.0)
    hit = hit & (t1 > t0)
    tau = np.zeros((n, 3))
    emitted = np.zeros((n, 3))
    rows = np.flatnonzero(hit)
    for start in range(0, rows.size, chunk):
        r = rows[start:start + chunk]
        tau[r], emitted[r] = _chunk_shaded(medium, shading, lights, ambient, h, o[r], d[r], t0[r], t1[r],
                                           order, tau_max)
    T = np.exp(-tau)
    L = emitted + T * bg
    return EAResult(L.reshape(*lead, 3), T.reshape(*lead, 3), tau.reshape(*lead, 3), hit.reshape(lead))


def _split_at_crossings(pairs, n_pieces):
    """Sub-intervals ``(piece, xa, xb)`` of ``n_pieces`` pieces on [0, 1], cut wherever a
    cubic of ``pairs`` (``[(coefficients (P, 4), levels)]``) crosses one of its levels."""
    pid, xs = [np.arange(n_pieces), np.arange(n_pieces)], [np.zeros(n_pieces), np.ones(n_pieces)]
    for cubics, levels in pairs:
        piece, x = _level_crossings(cubics, np.asarray(levels, np.float64))
        pid.append(piece)
        xs.append(x)
    pid, xs = np.concatenate(pid), np.concatenate(xs)
    order = np.lexsort((xs, pid))
    pid, xs = pid[order], xs[order]
    same = (pid[1:] == pid[:-1]) & (xs[1:] > xs[:-1])
    return pid[:-1][same], xs[:-1][same], xs[1:][same]


def _chunk_shaded(medium, shading, lights, ambient, h, o, d, t0, t1, order, tau_max):
    data = medium.data
    res = np.array(data.shape[2::-1])
    shifts = [np.zeros(3)] + [s * h[i] * np.eye(3)[i] for i in range(3) for s in (-1.0, 1.0)]
    ray, ta, tb = _cut_pieces(o, d, t0, t1, shifts, medium.grid_to_world, res)
    # On each piece every lookup (the centre's and the six of the stencil) is one cubic
    frame = _grid_frame(medium.grid_to_world, res)
    gd = d[ray] @ frame[:, :3].T
    pa = o[ray] + ta[:, None] * d[ray]
    lookups = [_piece_cubics(data, ta, tb, (pa + shift) @ frame[:, :3].T + frame[:, 3], gd)[:, 0, :]
               for shift in shifts]
    lo, hi = medium.data_range
    s = lookups[0] / (hi - lo)
    s[:, 0] -= lo / (hi - lo)
    # n·l has the sign of -∇f·l, a cubic too: its zeros are the diffuse term's kinks and
    # where the specular term switches off; cut there as at the transfer function's points
    grad = [(lookups[1 + 2 * i + 1] - lookups[1 + 2 * i]) / (2.0 * h[i]) for i in range(3)]
    pairs = [(s, medium.tf.levels())]
    pairs += [(-sum(light.towards[i] * grad[i] for i in range(3)), [0.0]) for light in lights]
    piece, xa, xb = _split_at_crossings(pairs, len(ray))
    levels = medium.tf.levels()
    s_sub = _polyshift(s[piece], xa, xb - xa)
    length = (tb - ta)[piece] * (xb - xa)
    start = ta[piece] + (tb - ta)[piece] * xa
    seg = np.searchsorted(levels, _polyval(s_sub, 0.5), side="right")
    a_op, b_op, _, _ = medium.tf.segments()
    sigma = medium.scale * (b_op[seg, None] * s_sub)
    sigma[:, 0] += medium.scale * a_op[seg]                                     # (S, 4)
    sub_ray = ray[piece]

    Q = _polyint(sigma)                                                         # (S, 5)
    tau_sub = np.maximum(length * Q.sum(-1), 0.0)
    tau_before = _exclusive_cumsum(sub_ray, tau_sub[:, None], len(o))[:, 0]
    tau = _per_ray_sum(sub_ray, tau_sub[:, None], len(o))[:, 0]
    bound = length * np.maximum(_bernstein_max(sigma), 0.0)
    parts = np.clip(np.ceil(bound / tau_max), 1, MAX_PARTS).astype(np.int64)
    sub, j = _ragged(parts)
    x, w = _gauss(order)
    y = (j[:, None] + x[None, :]) / parts[sub][:, None]                         # (P, q) in the sub-interval
    T = np.exp(-(tau_before[sub][:, None] + length[sub][:, None] * _polyval(Q[sub][:, None, :], y)))
    sig = _polyval(sigma[sub][:, None, :], y)                                   # (P, q)
    t = start[sub][:, None] + length[sub][:, None] * y
    r = sub_ray[sub]
    p = o[r][:, None, :] + t[..., None] * d[r][:, None, :]                      # (P, q, 3)
    view = np.broadcast_to(-d[r][:, None, :], p.shape)
    _, C = shaded_colour(medium, shading, lights, ambient, p, view, h)         # (P, q, 3)
    part_sum = (length[sub] / parts[sub])[:, None] * np.einsum("pq,pqk->pk", (T * sig) * w[None, :], C)
    return np.broadcast_to(tau[:, None], (len(o), 3)), _per_ray_sum(r, part_sum, len(o))
