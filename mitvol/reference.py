r"""A float64 reference for the emission–absorption integral along given rays.

For a ray ``x(t) = o + t·d`` (unit ``d``) through a medium with extinction ``σ`` and
emitted colour ``c`` (per unit extinction),

    L = ∫₀ᴰ T(t) σ(t) c(t) dt + T(D) L_bg,        T(t) = exp(-τ(t)),  τ(t) = ∫₀ᵗ σ,

where ``[0, D]`` is the part of the ray inside the volume's box. This module
computes ``L``, ``T(D)`` and ``τ(D)`` with numpy alone (no Dr.Jit), independently
of mitvol's renderer, so that the renderer's error can be measured against it.

Media
-----
All media live in a box: the cube ``[-1, 1]³`` mapped to the world by an affine
``to_world`` (rotation, non-uniform scale, shear, translation). The chord
``[t_enter, t_exit]`` comes from a float64 slab test in the box's local frame.

* :class:`HomogeneousMedium`: constant ``σ`` (grey or per RGB channel) and ``c``;
  closed form ``T = exp(-σℓ)``, ``L = c(1 - T) + T·L_bg``.
* :class:`GridMedium`: ``σ = scale · f(p)`` with ``f`` the interpolant of
  Mitsuba's ``gridvolume``, constant ``c`` (0 for Mitsuba's absorbing media).
* :class:`ClassifiedMedium`: an intensity grid, normalised by a data range
  ``s = (f - lo)/(hi - lo)`` and classified by a piecewise-linear
  :class:`TransferFunction`: ``σ = scale · opacity(s)``, ``c = colour(s)``. ``s`` is
  not clamped (the TF clamps beyond its end points); with all control points in
  ``[0, 1]`` this equals mitvol's ``classified`` medium, which clamps ``s`` first.
* :class:`ImplicitMedium`: Python callables ``σ(p)``, ``c(p)`` for analytic fields.

The grid interpolant
--------------------
Mitsuba's ``gridvolume`` (a Dr.Jit ``Texture3f``, linear filter, clamp wrap mode)
maps a world point to grid coordinates ``u = to_local · p`` in ``[0, 1]³``; voxel
``i`` of ``n`` sits at ``u = (i + ½)/n`` (texel centres). With ``g = n·u - ½``,
``i₀ = ⌊g⌋`` and ``f = g - i₀``, the value is ``(1-f)·v[clamp(i₀)] + f·v[clamp(i₀+1)]``
per axis (trilinear), indices clamped to ``[0, n-1]``: beyond the outermost texel
centres the field is constant along that axis, also outside ``[0, 1]³``.
The grid's own ``to_world`` maps ``[0, 1]³`` to the world; by default
``box_to_world · translate(-1) · scale(2)`` (the grid fills the box). The march
is restricted to the box either way, as Mitsuba's ``volpath`` is (it leaves the
medium at the null-BSDF boundary).

Exact integration
-----------------
Along a ray, ``g(t)`` is affine in ``t``; the planes ``g_axis ∈ {0, …, n-1}``
(through texel centres) cut the chord into *lattice pieces*. On each piece the
interpolant is a product of three affine functions of ``t`` per corner: a cubic
polynomial. So is ``σ`` for a grid medium, and ``τ`` on the piece is its exact
antiderivative (no quadrature).

For classified media each piece is further split where ``s(t)`` crosses a control
point of the transfer function (the roots of the cubic ``s(t) - x_k``, found per
monotone stretch between the critical points, by bisection to round-off). On each
resulting sub-interval the TF is affine in ``s``, so ``σ`` and ``c`` are cubics in
``t`` and ``τ`` is again exact. The emission term of a sub-interval ``[a, b]`` is

    ΔL = T(a) ∫ₐᵇ exp(-(τ(t) - τ(a))) σ(t) c(t) dt,

a smooth (entire) integrand, integrated by Gauss–Legendre of order ``order``
(default 12). ``T(a)`` is carried exactly across sub-intervals as ``exp(-Σ τ)`` of
the preceding exact optical depths. Gauss's error on ``e^{-λt}`` over a stretch
of optical depth ``λh`` is about ``(λh)^{2q}(q!)^4 / ((2q+1)((2q)!)^3)``, round-off
for ``λh ≤ 1`` and ``q = 12``, so a sub-interval whose optical depth can exceed
``tau_max`` (bounded above by its Bernstein coefficients) is split into equal
parts first. Emission is integrated only while ``T ≥ 1e-20`` in some channel
(sub-intervals entered below it are skipped, one that crosses it is cut there):
what is left out is below ``1e-20 · max c``.

Implicit media have no lattice: the chord is cut into ``panels`` equal pieces, on
each ``σ`` and ``c`` are sampled at the Gauss nodes, and ``τ`` at the nodes comes
from the exact antiderivative of the interpolating polynomial (spectral
integration). The error falls spectrally with the number of panels for smooth
fields, and only algebraically where they have kinks.

Cost
----
numpy throughout, in batches of ``chunk`` rays (memory grows with it: about 230 MB
at the default 256). 128×128 rays through a 64³ grid, on two shared Xeon cores:
about 0.4–0.7 s for a grid medium, 2–5.5 s classified by a five-point TF
(Marschner–Lobb data), 8–10 s for uniform noise through the same TF (every voxel
crosses TF points) with the box filling the view.

Cameras
-------
:func:`perspective_rays` gives the rays of Mitsuba's ``perspective`` sensor for film
positions in ``[0, 1]²``, computed from the camera parameters (field of view and
its axis, ``to_world`` or :func:`look_at`, film size, near clip), and
:func:`pixel_rays` those through pixel centres (or any sub-pixel offsets) in
image order ``(row, column)``. To compare a Mitsuba render with the reference
pixel by pixel, render with one sample per pixel placed at the centre
(``stratified`` sampler, ``jitter`` false, ``sample_count`` 1) and a ``box``
reconstruction filter; for an image averaged over pixels (e.g. ``volpath`` at many
spp), average the reference over sub-pixel offsets instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "TransferFunction", "HomogeneousMedium", "GridMedium", "ClassifiedMedium", "ImplicitMedium",
    "EAResult", "integrate", "box_chord", "grid_interpolate", "default_grid_to_world",
    "look_at", "x_fov", "perspective_rays", "pixel_rays", "gauss_pixel_offsets", "translate", "scale",
]

#: Emission is integrated only where some channel's transmittance is at least this.
NEGLIGIBLE_T = 1e-20
#: Most equal parts a sub-interval is split into for the emission quadrature.
MAX_PARTS = 4096


# ============================================================ validation helpers

def _fail(name, value, expected):
    raise ValueError(f"mitvol.reference: {name} = {value!r} is invalid: expected {expected}")


def _affine(m, name: str) -> np.ndarray:
    """A 4×4 invertible affine matrix as float64 (from anything numpy can read,
    e.g. ``np.array(mi.ScalarTransform4f(...).matrix)``)."""
    m = np.asarray(getattr(m, "matrix", m), np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        _fail(name, m.shape if m.shape != (4, 4) else "non-finite entries", "a finite 4×4 matrix")
    if np.abs(m[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-12:
        _fail(name, m[3].tolist(), "an affine matrix (last row 0, 0, 0, 1)")
    det = np.linalg.det(m[:3, :3])
    scale = np.abs(m[:3, :3]).max()
    if not abs(det) > 1e-12 * scale ** 3:
        _fail(f"det({name})", det, "an invertible matrix")
    return m


def _rays(origins, directions):
    """Flattened float64 ``(N, 3)`` origins and unit directions, and the leading shape."""
    o = np.asarray(origins, np.float64)
    d = np.asarray(directions, np.float64)
    if o.shape[-1:] != (3,):
        _fail("origins.shape", o.shape, "(..., 3)")
    if d.shape != o.shape:
        _fail("directions.shape", d.shape, f"the shape of origins, {o.shape}")
    lead = o.shape[:-1]
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        _fail("origins/directions", "non-finite entries", "finite values")
    norm = np.linalg.norm(d, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-6)
    if bad.size:
        _fail(f"|directions[{bad[0]}]|", float(norm[bad[0]]),
              "unit vectors (within 1e-6; distances are measured along d): normalise them")
    return o, d, lead


def _background(background, n: int) -> np.ndarray:
    bg = np.asarray(background, np.float64)
    if bg.ndim == 0 or bg.shape == (1,):
        return np.full((n, 3), float(bg.reshape(-1)[0]))
    if bg.shape == (3,):
        return np.broadcast_to(bg, (n, 3))
    bg = bg.reshape(-1, 3) if bg.shape[-1:] == (3,) else bg
    if bg.shape != (n, 3):
        _fail("background.shape", np.shape(background), f"a scalar, (3,) or (..., 3) with {n} rays")
    return bg


def _rgb(value, name: str) -> np.ndarray:
    c = np.asarray(value, np.float64)
    if c.ndim == 0:
        c = np.full(3, float(c))
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        _fail(name, value, "a finite scalar or RGB triple")
    return c


def _grid(data, name: str, channels=(1, 3)) -> np.ndarray:
    """Grid data as float64 ``(Z, Y, X, C)`` (Mitsuba's tensor layout)."""
    a = np.asarray(data, np.float64)
    if a.ndim == 3:
        a = a[..., None]
    if a.ndim != 4 or a.shape[3] not in channels or min(a.shape[:3]) < 1:
        _fail(f"{name}.shape", np.shape(data), f"(Z, Y, X) or (Z, Y, X, C) with C in {channels}")
    if not np.all(np.isfinite(a)):
        _fail(name, "non-finite entries", "finite values")
    return a


# ============================================================ geometry

def translate(v) -> np.ndarray:
    """The 4×4 translation by ``v`` (a scalar or 3-vector)."""
    m = np.eye(4)
    m[:3, 3] = v
    return m


def scale(v) -> np.ndarray:
    """The 4×4 scale by ``v`` (a scalar or 3-vector)."""
    return np.diag([*np.broadcast_to(np.asarray(v, np.float64), (3,)), 1.0])


def default_grid_to_world(box_to_world) -> np.ndarray:
    """The grid ``to_world`` that fills the box: ``[0, 1]³ → [-1, 1]³ → world``."""
    return _affine(box_to_world, "to_world") @ translate(-1.0) @ scale(2.0)


def box_chord(origins, directions, to_world):
    """Float64 slab test of rays against the box ``to_world · [-1, 1]³``.

    Returns ``(t_enter, t_exit, hit)`` per ray, distances along the (world, unit)
    directions; ``t_enter < 0`` when the origin is inside. Rays are intersected in the
    box's local frame, where the direction is not re-normalised so that ``t`` stays a
    world distance. A zero local direction component gives ``±inf`` per slab, and an
    origin exactly on a face plane ``0·inf = NaN``, which ``fmin``/``fmax`` ignore.
    """
    o, d, lead = _rays(origins, directions)
    inv = np.linalg.inv(_affine(to_world, "to_world"))
    ol = o @ inv[:3, :3].T + inv[:3, 3]
    dl = d @ inv[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (-1.0 - ol) / dl
        tb = (1.0 - ol) / dl
        lo = np.fmin(ta, tb)
        hi = np.fmax(ta, tb)
        # An axis along which the ray is parallel and inside the slab gives (-inf, inf),
        # outside it (+inf, +inf) or (-inf, -inf): both handled by max/min below.
        t_enter = np.max(np.where(np.isnan(lo), -np.inf, lo), axis=1)
        t_exit = np.min(np.where(np.isnan(hi), np.inf, hi), axis=1)
    hit = (t_enter <= t_exit) & (t_exit > 0.0)
    return t_enter.reshape(lead), t_exit.reshape(lead), hit.reshape(lead)


def _grid_frame(grid_to_world, res_xyz):
    """World → lattice coordinates ``g = n·u - ½`` as a 3×4 affine map."""
    inv = np.linalg.inv(_affine(grid_to_world, "grid_to_world"))[:3]
    frame = np.asarray(res_xyz, np.float64)[:, None] * inv
    frame[:, 3] -= 0.5
    return frame


def grid_interpolate(data, grid_to_world, points) -> np.ndarray:
    """Mitsuba ``gridvolume``'s interpolant at world ``points`` (``(..., 3)``).

    ``data`` is ``(Z, Y, X)`` or ``(Z, Y, X, C)``; returns ``(...)`` or ``(..., C)``
    (the shape of the data's channel axis). Trilinear on texel centres, edge-clamped.
    """
    squeeze = np.ndim(data) == 3
    a = _grid(data, "data", channels=range(1, 1 << 16))
    p = np.asarray(points, np.float64)
    lead = p.shape[:-1]
    p = p.reshape(-1, 3)
    res = np.array(a.shape[2::-1])                                   # (nx, ny, nz)
    frame = _grid_frame(grid_to_world, res)
    g = p @ frame[:, :3].T + frame[:, 3]
    i0 = np.floor(g).astype(np.int64)
    f = g - i0
    out = np.zeros((len(p), a.shape[3]))
    for corner in range(8):
        bits = [(corner >> k) & 1 for k in range(3)]
        idx = [np.clip(i0[:, k] + bits[k], 0, res[k] - 1) for k in range(3)]
        w = np.prod([f[:, k] if bits[k] else 1.0 - f[:, k] for k in range(3)], axis=0)
        out += w[:, None] * a[idx[2], idx[1], idx[0]]
    out = out.reshape(*lead, a.shape[3])
    return out[..., 0] if squeeze else out


# ============================================================ polynomials
# Coefficient arrays hold the power basis on the last axis: p(x) = Σ c[..., k] xᵏ,
# with x ∈ [0, 1] the local parameter of a piece (well conditioned there).

def _polymul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (a.shape[-1] + b.shape[-1] - 1,))
    for i in range(a.shape[-1]):
        for j in range(b.shape[-1]):
            out[..., i + j] += a[..., i] * b[..., j]
    return out


def _polyval(c: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Horner; ``x`` broadcasts against ``c[..., 0]``."""
    out = c[..., -1] * np.ones_like(x)
    for k in range(c.shape[-1] - 2, -1, -1):
        out = out * x + c[..., k]
    return out


def _polyint(c: np.ndarray) -> np.ndarray:
    """The antiderivative vanishing at 0."""
    k = np.arange(1, c.shape[-1] + 1, dtype=np.float64)
    return np.concatenate([np.zeros(c.shape[:-1] + (1,)), c / k], axis=-1)


def _polyshift(c: np.ndarray, a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Coefficients of ``y ↦ p(a + w·y)`` (``a``, ``w`` broadcast against ``c[..., 0]``)."""
    out = np.zeros(c.shape)
    n = c.shape[-1]
    for k in range(n):
        for j in range(k + 1):
            out[..., j] += math.comb(k, j) * c[..., k] * a ** (k - j) * w ** j
    return out


def _bernstein_max(c: np.ndarray) -> np.ndarray:
    """An upper bound of a cubic on [0, 1]: its largest Bernstein coefficient."""
    c0, c1, c2, c3 = (c[..., k] for k in range(4))
    return np.maximum.reduce([c0, c0 + c1 / 3.0, c0 + (2.0 * c1 + c2) / 3.0, c0 + c1 + c2 + c3])


def _gauss(order: int):
    """Gauss–Legendre nodes and weights on [0, 1]."""
    z, w = np.polynomial.legendre.leggauss(order)
    return 0.5 * (z + 1.0), 0.5 * w


def _spectral_integration(order: int) -> np.ndarray:
    """``S[i, j] = ∫₀^{x_i} ℓ_j``: the antiderivative at the Gauss nodes of the polynomial
    interpolating values at the same nodes (Lagrange basis ``ℓ_j``), on [0, 1]."""
    z, w = np.polynomial.legendre.leggauss(order)
    leg = np.polynomial.legendre
    # ℓ_j = Σ_k (2k+1)/2 · w_j P_k(z_j) · P_k: Gauss quadrature is exact for P_k ℓ_j.
    vander = leg.legvander(z, order - 1)                          # V[i, k] = P_k(z_i)
    coeff = (np.arange(order) + 0.5)[:, None] * vander.T * w[None, :]
    integ = np.stack([leg.legval(z, leg.legint(np.eye(order)[k], lbnd=-1.0)) for k in range(order)], axis=1)
    return 0.5 * integ @ coeff                                    # the 1/2 maps [-1, 1] to [0, 1]


def _ragged(counts: np.ndarray):
    """For ragged rows of ``counts`` items: each item's row and index within its row."""
    counts = np.asarray(counts, np.int64)
    row = np.repeat(np.arange(len(counts)), counts)
    start = np.cumsum(counts) - counts
    return row, np.arange(row.size) - start[row]


# ============================================================ transfer function

@dataclass(frozen=True)
class TransferFunction:
    """A piecewise-linear transfer function on normalised intensity ``s``.

    ``opacity_x``/``opacity_y``: control points of the opacity (``K`` positions,
    non-decreasing, and values ≥ 0); ``color_x``/``color_y``: of the colour (``M``
    positions, ``(M, 3)`` RGB values). Linear between control points and clamped to
    the end values outside them, as ``np.interp``. Two control points at the same
    position make a step.
    """

    opacity_x: np.ndarray
    opacity_y: np.ndarray
    color_x: np.ndarray
    color_y: np.ndarray

    def __post_init__(self):
        ox, oy = self._points("opacity", self.opacity_x, self.opacity_y, 1)
        cx, cy = self._points("color", self.color_x, self.color_y, 3)
        if np.any(oy < 0.0):
            _fail("opacity_y", oy.tolist(), "values >= 0")
        for name, value in (("opacity_x", ox), ("opacity_y", oy), ("color_x", cx), ("color_y", cy)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @staticmethod
    def _points(kind, x, y, width):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        if width == 3 and y.ndim == 1 and y.shape == (3,) and x.size == 1:
            y = y[None, :]
        if x.ndim != 1 or x.size < 1:
            _fail(f"{kind}_x.shape", x.shape, "(K,) with K >= 1")
        want = (x.size,) if width == 1 else (x.size, 3)
        if y.shape != want:
            _fail(f"{kind}_y.shape", y.shape, f"{want} (one value per position in {kind}_x)")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            _fail(f"{kind}_x/{kind}_y", "non-finite entries", "finite values")
        if np.any(np.diff(x) < 0.0):
            _fail(f"{kind}_x", x.tolist(), "non-decreasing positions")
        return x.copy(), y.copy()

    def opacity(self, s) -> np.ndarray:
        return np.interp(s, self.opacity_x, self.opacity_y)

    def color(self, s) -> np.ndarray:
        s = np.asarray(s, np.float64)
        return np.stack([np.interp(s, self.color_x, self.color_y[:, k]) for k in range(3)], axis=-1)

    def levels(self) -> np.ndarray:
        """All control-point positions, sorted and unique: where the TF may kink."""
        return np.unique(np.concatenate([self.opacity_x, self.color_x]))

    def segments(self):
        """Affine pieces between consecutive :meth:`levels` (and the two clamped ends):
        ``(a_op, b_op, a_c, b_c)`` with ``opacity(s) = a_op[j] + b_op[j]·s`` and
        ``colour(s) = a_c[j] + b_c[j]·s`` on segment ``j``, where ``j = 0`` lies below the
        first level and ``j = J`` above the last."""
        lv = self.levels()
        # Evaluate strictly inside each segment, where np.interp is unambiguous even at
        # steps (repeated positions); the clamped ends are constant.
        lo = np.concatenate([[lv[0] - 1.0], lv])
        hi = np.concatenate([lv, [lv[-1] + 1.0]])
        p = lo + (hi - lo) / 3.0
        q = lo + 2.0 * (hi - lo) / 3.0
        b_op = (self.opacity(q) - self.opacity(p)) / (q - p)
        b_c = (self.color(q) - self.color(p)) / (q - p)[:, None]
        b_op[[0, -1]] = 0.0
        b_c[[0, -1]] = 0.0
        a_op = self.opacity(p) - b_op * p
        a_c = self.color(p) - b_c * p[:, None]
        return a_op, b_op, a_c, b_c


# ============================================================ media

@dataclass(frozen=True)
class HomogeneousMedium:
    """Constant extinction ``sigma`` (scalar or RGB) and colour ``color`` in a box."""

    to_world: np.ndarray
    sigma: float | np.ndarray
    color: float | np.ndarray = 0.0

    def __post_init__(self):
        object.__setattr__(self, "to_world", _affine(self.to_world, "to_world"))
        sigma = np.asarray(self.sigma, np.float64)
        if sigma.shape not in ((), (1,), (3,)) or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            _fail("sigma", self.sigma, "a finite scalar or RGB triple >= 0")
        object.__setattr__(self, "sigma", np.broadcast_to(sigma.reshape(-1), (3,)).copy())
        object.__setattr__(self, "color", _rgb(self.color, "color"))


@dataclass(frozen=True)
class GridMedium:
    """Mitsuba's ``heterogeneous`` medium: ``σ = scale · gridvolume(p)``, constant colour.

    ``data``: ``(Z, Y, X)`` or ``(Z, Y, X, C)`` with ``C`` in {1, 3} (per-channel σ),
    values ≥ 0. ``to_world``: the box; ``grid_to_world``: the grid's own (default: it
    fills the box). ``color`` is the emitted colour (0: absorbing only, as Mitsuba's).
    """

    data: np.ndarray
    to_world: np.ndarray
    scale: float = 1.0
    color: float | np.ndarray = 0.0
    grid_to_world: np.ndarray | None = None

    def __post_init__(self):
        data = _grid(self.data, "data")
        if not (math.isfinite(self.scale) and self.scale >= 0.0):
            _fail("scale", self.scale, "a finite value >= 0")
        if np.any(data < 0.0):
            _fail("min(data)", float(data.min()), "values >= 0 (σ is an extinction)")
        _init_grid_frames(self)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "color", _rgb(self.color, "color"))


@dataclass(frozen=True)
class ClassifiedMedium:
    """An intensity grid classified by a transfer function.

    ``s = (gridvolume(p) - data_range[0]) / (data_range[1] - data_range[0])``,
    ``σ = scale · tf.opacity(s)``, ``c = tf.color(s)``. ``data`` is ``(Z, Y, X)`` (or with
    one channel), ``to_world`` the box, ``grid_to_world`` the grid's (default: fills the box).
    """

    data: np.ndarray
    to_world: np.ndarray
    tf: TransferFunction
    data_range: tuple[float, float] = (0.0, 1.0)
    scale: float = 1.0
    grid_to_world: np.ndarray | None = None

    def __post_init__(self):
        data = _grid(self.data, "data", channels=(1,))
        lo, hi = (float(v) for v in self.data_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            _fail("data_range", self.data_range, "finite (lo, hi) with hi > lo")
        if not (math.isfinite(self.scale) and self.scale >= 0.0):
            _fail("scale", self.scale, "a finite value >= 0")
        if not isinstance(self.tf, TransferFunction):
            _fail("tf", type(self.tf).__name__, "a mitvol.reference.TransferFunction")
        _init_grid_frames(self)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "data_range", (lo, hi))


@dataclass(frozen=True)
class ImplicitMedium:
    """Analytic fields in a box: ``sigma(p)`` → ``(M,)`` (or ``(M, 3)`` per channel) and
    optionally ``color(p)`` → ``(M, 3)``, for world points ``p`` of shape ``(M, 3)``.

    The chord is cut into ``panels`` equal pieces integrated spectrally (see the module
    docstring); raise ``panels`` until the result stops changing.
    """

    to_world: np.ndarray
    sigma: Callable[[np.ndarray], np.ndarray]
    color: Callable[[np.ndarray], np.ndarray] | None = None
    panels: int = 64

    def __post_init__(self):
        object.__setattr__(self, "to_world", _affine(self.to_world, "to_world"))
        if not callable(self.sigma):
            _fail("sigma", type(self.sigma).__name__, "a callable sigma(p)")
        if self.color is not None and not callable(self.color):
            _fail("color", type(self.color).__name__, "a callable color(p) or None")
        if not (isinstance(self.panels, (int, np.integer)) and self.panels >= 1):
            _fail("panels", self.panels, "an integer >= 1")


def _init_grid_frames(medium):
    box = _affine(medium.to_world, "to_world")
    grid = default_grid_to_world(box) if medium.grid_to_world is None else \
        _affine(medium.grid_to_world, "grid_to_world")
    object.__setattr__(medium, "to_world", box)
    object.__setattr__(medium, "grid_to_world", grid)


# ============================================================ the integral

@dataclass
class EAResult:
    """Per ray: radiance ``L`` (RGB), transmittance ``T`` and optical depth ``tau`` of the
    chord (RGB: per-channel media give three values, grey media three equal ones),
    and whether the ray crossed the box (``hit``). Shapes ``(..., 3)`` and ``(...)``
    with the rays' leading shape."""

    L: np.ndarray
    T: np.ndarray
    tau: np.ndarray
    hit: np.ndarray


def integrate(medium, origins, directions, background=0.0, t_max=None, *,
              order: int = 12, tau_max: float = 1.0, chunk: int = 256) -> EAResult:
    """The emission–absorption integral of ``medium`` along rays ``o + t·d``, ``t ≥ 0``.

    ``origins``, ``directions``: ``(..., 3)`` float64, unit directions. ``background``:
    ``L_bg``, a scalar, RGB or ``(..., 3)`` per ray. ``t_max``: where each ray ends
    (scalar or per ray; default ∞). ``order``: Gauss–Legendre points per emission
    sub-interval (and per panel of an implicit medium); ``tau_max``: the largest
    optical depth one quadrature interval may span; ``chunk``: rays per batch (memory).
    """
    o, d, lead = _rays(origins, directions)
    n = len(o)
    bg = _background(background, n)
    if not (isinstance(order, (int, np.integer)) and 1 <= order <= 64):
        _fail("order", order, "an integer in [1, 64]")
    if not (tau_max > 0.0 and math.isfinite(tau_max)):
        _fail("tau_max", tau_max, "a finite value > 0")
    if not (isinstance(chunk, (int, np.integer)) and chunk >= 1):
        _fail("chunk", chunk, "an integer >= 1")
    try:
        tmax = np.broadcast_to(np.asarray(np.inf if t_max is None else t_max, np.float64), lead).reshape(-1)
    except ValueError:
        _fail("t_max.shape", np.shape(t_max), f"a scalar or the rays' leading shape {lead}")
    if np.any(np.isnan(tmax)):
        _fail("t_max", "NaN", "values >= 0 or inf")

    t0, t1, hit = box_chord(o, d, medium.to_world)
    t0 = np.maximum(t0, 0.0)
    t1 = np.minimum(t1, tmax)
    hit = hit & (t1 > t0)
    t0 = np.where(hit, t0, 0.0)
    t1 = np.where(hit, t1, 0.0)

    if isinstance(medium, HomogeneousMedium):
        tau = medium.sigma[None, :] * (t1 - t0)[:, None]
        emitted = -np.expm1(-tau) * medium.color
    else:
        tau = np.zeros((n, 3))
        emitted = np.zeros((n, 3))
        solver = {GridMedium: _chunk_grid, ClassifiedMedium: _chunk_classified,
                  ImplicitMedium: _chunk_implicit}.get(type(medium))
        if solver is None:
            _fail("medium", type(medium).__name__,
                  "a HomogeneousMedium, GridMedium, ClassifiedMedium or ImplicitMedium")
        rows = np.flatnonzero(hit)
        for start in range(0, rows.size, chunk):
            r = rows[start:start + chunk]
            tau[r], emitted[r] = solver(medium, o[r], d[r], t0[r], t1[r], order, tau_max)
    T = np.exp(-tau)
    L = emitted + T * bg
    return EAResult(L.reshape(*lead, 3), T.reshape(*lead, 3), tau.reshape(*lead, 3), hit.reshape(lead))


# ------------------------------------------------------------ lattice pieces

def _lattice_pieces(o, d, t0, t1, grid_to_world, res):
    """Cut each chord ``[t0, t1]`` at the planes through texel centres.

    Returns ``(ray, ta, tb, g_a, g_d)``: per piece its ray, its ends, and the lattice
    coordinates ``g(t) = g_a + (t - ta)·g_d`` along it.
    """
    frame = _grid_frame(grid_to_world, res)
    g0 = o @ frame[:, :3].T + frame[:, 3]                     # lattice coords at t = 0
    gd = d @ frame[:, :3].T                                   # per unit t
    cuts = [t0[:, None], t1[:, None]]
    for k in range(3):
        ga = g0[:, k] + t0 * gd[:, k]
        gb = g0[:, k] + t1 * gd[:, k]
        lo = np.maximum(np.ceil(np.minimum(ga, gb)), 0.0)
        hi = np.minimum(np.floor(np.maximum(ga, gb)), res[k] - 1.0)
        count = np.where(gd[:, k] != 0.0, np.maximum(hi - lo + 1.0, 0.0), 0.0).astype(np.int64)
        width = int(count.max(initial=0))
        if width == 0:
            continue
        j = np.arange(width)[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (lo[:, None] + j - g0[:, k, None]) / gd[:, k, None]
        # Padding and round-off beyond the chord become zero-length pieces at its ends.
        cuts.append(np.clip(np.where(j < count[:, None], t, t1[:, None]), t0[:, None], t1[:, None]))
    cuts = np.sort(np.concatenate(cuts, axis=1), axis=1)
    ta, tb = cuts[:, :-1], cuts[:, 1:]
    ray, col = np.nonzero(tb > ta)
    ta, tb = ta[ray, col], tb[ray, col]
    return ray, ta, tb, g0[ray] + ta[:, None] * gd[ray], gd[ray]


def _piece_cubics(data, ray, ta, tb, ga, gd):
    """The interpolant on each piece as a cubic in ``x ∈ [0, 1]`` (``t = ta + x·h``):
    coefficients ``(P, C, 4)``."""
    res = np.array(data.shape[2::-1])
    h = tb - ta
    gm = ga + 0.5 * h[:, None] * gd                            # the cell is the midpoint's
    cell = np.floor(gm)
    f_a = ga - cell                                           # local coordinate at x = 0
    f_d = h[:, None] * gd                                     # its change over the piece
    i0 = np.clip(cell, 0, res - 1).astype(np.int64)
    i1 = np.clip(cell + 1, 0, res - 1).astype(np.int64)
    # Weights of the lower and upper corner along each axis, linear in x. At clamped
    # cells i0 == i1 and the two weights sum to 1: the factor is constant, as it must be.
    w = [np.stack([np.stack([1.0 - f_a[:, k], -f_d[:, k]], -1), np.stack([f_a[:, k], f_d[:, k]], -1)])
         for k in range(3)]                                   # w[k][corner] : (P, 2)
    idx = [(i0[:, k], i1[:, k]) for k in range(3)]
    s = 0.0
    for cz in (0, 1):
        sz = 0.0
        for cy in (0, 1):
            sy = 0.0
            for cx in (0, 1):
                v = data[idx[2][cz], idx[1][cy], idx[0][cx]]   # (P, C)
                sy = sy + v[:, :, None] * w[0][cx][:, None, :]
            sz = sz + _polymul(sy, w[1][cy][:, None, :])
        s = s + _polymul(sz, w[2][cz][:, None, :])
    return s


# ------------------------------------------------------------ splitting at TF levels

def _monotone_breaks(c):
    """Critical points of cubics ``c`` (``(P, 4)``) strictly inside (0, 1), NaN if none:
    ``(P, 2)``. Roots of ``c1 + 2c2 x + 3c3 x²`` by the cancellation-free quadratic formula."""
    a, b, cc = 3.0 * c[:, 3], 2.0 * c[:, 2], c[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4.0 * a * cc
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (b + np.copysign(sq, b))
        r1 = np.where(a != 0.0, q / a, np.nan)
        r2 = np.where(q != 0.0, cc / q, np.nan)
        r_lin = np.where(b != 0.0, -cc / b, np.nan)            # derivative linear (a = 0)
        r1 = np.where(a == 0.0, r_lin, r1)
        r2 = np.where(a == 0.0, np.nan, r2)
        roots = np.stack([r1, r2], axis=1)
        roots[(disc < 0.0)[:, None] & np.ones((1, 2), bool)] = np.nan
    roots[~((roots > 0.0) & (roots < 1.0))] = np.nan
    return roots


def _level_crossings(c, levels, iterations=60):
    """Where cubics ``c`` (``(P, 4)`` on [0, 1]) cross the ``levels``: ``(piece, x)``."""
    crit = np.sort(_monotone_breaks(c), axis=1)              # NaNs last
    ends = np.concatenate([np.zeros((len(c), 1)), crit, np.ones((len(c), 1))], axis=1)
    # Missing critical points repeat the last real break, giving empty stretches.
    ends = np.fmax.accumulate(np.where(np.isnan(ends), -np.inf, ends), axis=1)
    xa, xb = ends[:, :-1].ravel(), ends[:, 1:].ravel()
    piece = np.repeat(np.arange(len(c)), ends.shape[1] - 1)
    keep = xb > xa
    xa, xb, piece = xa[keep], xb[keep], piece[keep]
    sa, sb = _polyval(c[piece], xa), _polyval(c[piece], xb)
    lo_s, hi_s = np.minimum(sa, sb), np.maximum(sa, sb)
    # Levels strictly between the stretch's end values: on a monotone stretch each is
    # crossed once (a level touched only at an end is not a crossing).
    k_lo = np.searchsorted(levels, lo_s, side="right")
    k_hi = np.searchsorted(levels, hi_s, side="left")
    stretch, j = _ragged(np.maximum(k_hi - k_lo, 0))
    if stretch.size == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    level = levels[k_lo[stretch] + j]
    coef = c[piece[stretch]]
    lo, hi = xa[stretch].copy(), xb[stretch].copy()
    rising = (sb > sa)[stretch]
    for _ in range(iterations):                              # bisection: halves to round-off
        mid = 0.5 * (lo + hi)
        above = _polyval(coef, mid) > level
        right = above == rising                              # the root lies left of mid
        hi = np.where(right, mid, hi)
        lo = np.where(right, lo, mid)
    return piece[stretch], 0.5 * (lo + hi)


def _split_pieces(c, levels):
    """Sub-intervals ``(piece, xa, xb)`` of the pieces, cut at the level crossings, in order."""
    n = len(c)
    piece_x, x = _level_crossings(c, levels)
    pid = np.concatenate([np.arange(n), np.arange(n), piece_x])
    xs = np.concatenate([np.zeros(n), np.ones(n), x])
    order = np.lexsort((xs, pid))
    pid, xs = pid[order], xs[order]
    same = pid[1:] == pid[:-1]
    return pid[:-1][same], xs[:-1][same], xs[1:][same]


# ------------------------------------------------------------ per-chunk solvers

def _chunk_grid(medium, o, d, t0, t1, order, tau_max):
    res = np.array(medium.data.shape[2::-1])
    ray, ta, tb, ga, gd = _lattice_pieces(o, d, t0, t1, medium.grid_to_world, res)
    sigma = medium.scale * _piece_cubics(medium.data, ray, ta, tb, ga, gd)      # (P, K, 4)
    h = tb - ta
    tau_piece = np.maximum(h[:, None] * _polyint(sigma).sum(-1), 0.0)            # (P, K)
    tau = _per_ray_sum(ray, np.broadcast_to(tau_piece, (len(h), 3)), len(o))
    # Constant colour: ∫ T σ c = c (1 - T) exactly, per channel.
    return tau, -np.expm1(-tau) * medium.color


def _chunk_classified(medium, o, d, t0, t1, order, tau_max):
    res = np.array(medium.data.shape[2::-1])
    ray, ta, tb, ga, gd = _lattice_pieces(o, d, t0, t1, medium.grid_to_world, res)
    raw = _piece_cubics(medium.data, ray, ta, tb, ga, gd)[:, 0, :]               # (P, 4)
    lo, hi = medium.data_range
    s = raw / (hi - lo)
    s[:, 0] -= lo / (hi - lo)
    levels = medium.tf.levels()
    piece, xa, xb = _split_pieces(s, levels)
    s_sub = _polyshift(s[piece], xa, xb - xa)              # (S, 4)
    h = (tb - ta)[piece] * (xb - xa)
    seg = np.searchsorted(levels, _polyval(s_sub, 0.5), side="right")
    a_op, b_op, a_c, b_c = medium.tf.segments()
    sigma = medium.scale * (b_op[seg, None] * s_sub)
    sigma[:, 0] += medium.scale * a_op[seg]
    color = b_c[seg][:, :, None] * s_sub[:, None, :]                             # (S, 3, 4)
    color[:, :, 0] += a_c[seg]
    return _emission(ray[piece], h, sigma[:, None, :], color, len(o), order, tau_max)


def _chunk_implicit(medium, o, d, t0, t1, order, tau_max):
    n, m = len(o), medium.panels
    x, w = _gauss(order)
    S = _spectral_integration(order)
    h = (t1 - t0) / m                                                           # (R,)
    t = t0[:, None, None] + h[:, None, None] * (np.arange(m)[None, :, None] + x[None, None, :])
    p = o[:, None, None, :] + t[..., None] * d[:, None, None, :]               # (R, m, q, 3)
    sig = _channels(medium.sigma(p.reshape(-1, 3)), p.shape[0] * m * order, "sigma(p)")
    sig = sig.reshape(n, m, order, -1)                                          # K last
    tau_panel = h[:, None, None] * np.einsum("q,rmqk->rmk", w, sig)
    tau_before = np.cumsum(tau_panel, axis=1) - tau_panel                       # exclusive
    tau_node = tau_before[:, :, None, :] + h[:, None, None, None] * np.einsum("iq,rmqk->rmik", S, sig)
    tau = np.broadcast_to(tau_panel.sum(axis=1), (n, 3))
    if medium.color is None:
        return tau, np.zeros((n, 3))
    col = _channels(medium.color(p.reshape(-1, 3)), p.shape[0] * m * order, "color(p)", want=3)
    col = col.reshape(n, m, order, 3)
    integrand = np.exp(-tau_node) * sig * col
    return tau, h[:, None] * np.einsum("q,rmqk->rk", w, integrand)


def _channels(value, count, name, want=None):
    v = np.asarray(value, np.float64)
    v = v.reshape(count, -1) if v.size in (count, 3 * count) else v
    if v.shape not in ((count, 1), (count, 3)) or (want is not None and v.shape[1] != want):
        _fail(f"{name}.shape", np.shape(value), f"({count},) or ({count}, 3) for {count} points"
              if want is None else f"({count}, {want})")
    return v


def _per_ray_sum(ray, values, n):
    out = np.zeros((n,) + values.shape[1:])
    np.add.at(out, ray, values)
    return out


def _emission(ray, h, sigma, color, n, order, tau_max):
    """``τ`` and ``∫ T σ c`` per ray from ordered sub-intervals with cubic ``σ``
    (``(S, K, 4)``) and colour (``(S, 3, 4)``) in ``y ∈ [0, 1]``, lengths ``h``."""
    Q = _polyint(sigma)                                                        # (S, K, 5)
    tau_sub = np.maximum(h[:, None] * Q.sum(-1), 0.0)                          # (S, K)
    tau_sub = np.broadcast_to(tau_sub, (len(h), 3)).copy()
    tau_before = _exclusive_cumsum(ray, tau_sub, n)
    tau = _per_ray_sum(ray, tau_sub, n)
    cut = -math.log(NEGLIGIBLE_T)
    live = np.flatnonzero(tau_before.min(axis=1) < cut)
    # Only [0, y_end] of a sub-interval can matter: beyond it every channel's T < 1e-20.
    y_end = _depth_reached(Q[live], h[live], tau_before[live], cut)
    bound = h[live] * y_end * np.maximum(_bernstein_max(sigma[live]).max(axis=1), 0.0)
    parts = np.clip(np.ceil(bound / tau_max), 1, MAX_PARTS).astype(np.int64)
    sub, j = _ragged(parts)
    sub_id = live[sub]
    x, w = _gauss(order)
    y = y_end[sub][:, None] * (j[:, None] + x[None, :]) / parts[sub][:, None]   # (P, q)
    yy = y[:, None, :]
    T = np.exp(-(tau_before[sub_id][:, :, None] + h[sub_id, None, None] * _polyval(Q[sub_id][:, :, None, :], yy)))
    sig = _polyval(sigma[sub_id][:, :, None, :], yy)                            # (P, K, q)
    col = _polyval(color[sub_id][:, :, None, :], yy)                            # (P, 3, q)
    integrand = T * sig * col
    part_sum = (h[sub_id] * y_end[sub] / parts[sub])[:, None] * (integrand @ w)  # (P, 3)
    return tau, _per_ray_sum(ray[sub_id], part_sum, n)


def _depth_reached(Q, h, tau_before, cut, iterations=50):
    """Per sub-interval, the ``y ∈ (0, 1]`` where the optical depth of its least
    attenuated channel, ``τ_before + h·Q(y)``, reaches ``cut`` (1 if it does not).
    ``Q`` is increasing (σ ≥ 0), so bisection brackets it."""
    def depth(i, y):
        return (tau_before[i] + h[i, None] * _polyval(Q[i], y[:, None])).min(axis=1)
    y_end = np.ones(len(h))
    deep = np.flatnonzero(depth(slice(None), y_end) > cut)
    lo, hi = np.zeros(deep.size), np.ones(deep.size)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        over = depth(deep, mid) > cut
        hi = np.where(over, mid, hi)
        lo = np.where(over, lo, mid)
    y_end[deep] = hi
    return y_end


def _exclusive_cumsum(ray, values, n):
    """Per ray, the sum of the values of the ray's earlier items (items grouped by ray,
    in order). Summed per ray, not over the whole batch, so that no ray's optical depth
    inherits the round-off of the sums of the rays before it."""
    counts = np.bincount(ray, minlength=n)
    row, col = _ragged(counts)
    assert np.array_equal(row, ray), "sub-intervals must be grouped by ray"
    width = int(counts.max(initial=0))
    padded = np.zeros((n, width + 1, values.shape[1]))
    padded[row, col + 1] = values
    return np.cumsum(padded, axis=1)[row, col]


# ============================================================ cameras

def look_at(origin, target, up) -> np.ndarray:
    """Mitsuba's ``look_at`` camera-to-world matrix: columns (left, up', forward, origin)."""
    origin, target, up = (np.asarray(v, np.float64) for v in (origin, target, up))
    fwd = target - origin
    if not np.linalg.norm(fwd) > 0.0:
        _fail("target - origin", fwd.tolist(), "a non-zero vector")
    fwd = fwd / np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    if not np.linalg.norm(left) > 1e-12 * np.linalg.norm(up):
        _fail("up", up.tolist(), "a vector not parallel to target - origin")
    left /= np.linalg.norm(left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, np.cross(fwd, left), fwd, origin
    return m


def x_fov(fov: float, fov_axis: str, aspect: float) -> float:
    """The horizontal field of view (degrees) of Mitsuba's ``fov``/``fov_axis`` pair."""
    def from_y(f):
        return math.degrees(2.0 * math.atan(math.tan(0.5 * math.radians(f)) * aspect))
    if not (0.0 < fov < 180.0):
        _fail("fov", fov, "degrees in (0, 180)")
    if fov_axis == "x":
        return fov
    if fov_axis == "y":
        return from_y(fov)
    if fov_axis == "diagonal":
        return math.degrees(2.0 * math.atan(math.tan(0.5 * math.radians(fov)) * aspect
                                            / math.sqrt(1.0 + aspect * aspect)))
    if fov_axis == "smaller":
        return from_y(fov) if aspect > 1.0 else fov
    if fov_axis == "larger":
        return fov if aspect > 1.0 else from_y(fov)
    _fail("fov_axis", fov_axis, "one of 'x', 'y', 'diagonal', 'smaller', 'larger'")


def perspective_rays(positions, to_world, fov: float, size, fov_axis: str = "x",
                     near_clip: float = 1e-2):
    """Rays of Mitsuba's ``perspective`` sensor for film ``positions`` in [0, 1]²
    (``(..., 2)``, x right, y down; ``size = (width, height)`` of the film).

    The camera looks along its local +z; film x = 0 is local +x (Mitsuba's "left"),
    ``tan(x_fov/2)`` spans half the width and ``tan(x_fov/2)/aspect`` half the height.
    Like Mitsuba the origin is moved onto the near plane (``near_clip/d_z`` along the
    ray). Returns float64 ``(origins, directions)`` of shape ``(..., 3)``, unit directions.
    """
    pos = np.asarray(positions, np.float64)
    if pos.shape[-1:] != (2,):
        _fail("positions.shape", pos.shape, "(..., 2)")
    width, height = size
    if not (width >= 1 and height >= 1):
        _fail("size", size, "(width, height) >= 1")
    if not near_clip > 0.0:
        _fail("near_clip", near_clip, "a value > 0")
    aspect = width / height
    m = _affine(to_world, "to_world")
    tx = math.tan(0.5 * math.radians(x_fov(fov, fov_axis, aspect)))
    local = np.stack([tx * (1.0 - 2.0 * pos[..., 0]), tx / aspect * (1.0 - 2.0 * pos[..., 1]),
                      np.ones(pos.shape[:-1])], axis=-1)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    d = local @ m[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = m[:3, 3] + d * (near_clip / local[..., 2:3])
    return o, d


def pixel_rays(width: int, height: int, to_world, fov: float, fov_axis: str = "x",
               near_clip: float = 1e-2, offsets=None):
    """Rays through each pixel of a ``width × height`` film, in image order.

    ``offsets``: sub-pixel positions ``(S, 2)`` in [0, 1)² (default: the centre,
    ``(0.5, 0.5)``). Returns ``(origins, directions)`` of shape ``(height, width, 3)``,
    or ``(height, width, S, 3)`` when ``offsets`` is given.
    """
    if not (int(width) == width >= 1 and int(height) == height >= 1):
        _fail("width, height", (width, height), "integers >= 1")
    single = offsets is None
    off = np.array([[0.5, 0.5]]) if single else np.asarray(offsets, np.float64).reshape(-1, 2)
    col, row = np.meshgrid(np.arange(width), np.arange(height))
    pos = np.stack([(col[..., None] + off[:, 0]) / width, (row[..., None] + off[:, 1]) / height], axis=-1)
    o, d = perspective_rays(pos, to_world, fov, (width, height), fov_axis, near_clip)
    return (o[:, :, 0], d[:, :, 0]) if single else (o, d)


def gauss_pixel_offsets(n: int):
    """``n × n`` tensor Gauss–Legendre sub-pixel offsets ``(n², 2)`` and their weights
    ``(n²,)`` (summing to 1): ``Σ w·f(offset)`` is the pixel-area average of a smooth
    ``f``, what a box-filtered render at many samples per pixel converges to."""
    x, w = _gauss(n)
    X, Y = np.meshgrid(x, x)
    return np.stack([X.ravel(), Y.ravel()], axis=1), np.outer(w, w).ravel()
