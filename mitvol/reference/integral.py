r"""The emission–absorption integral along given rays: :func:`integrate`.

The chord of each ray through the medium's box (:func:`~.geometry.box_chord`, cut at
``t ≥ 0`` and ``t_max``) is integrated by the medium's solver:

* homogeneous: closed form;
* grid: exact ``τ`` over the lattice pieces, ``L = c(1 - T)`` (constant colour);
* classified: lattice pieces split at the transfer function's control points, exact
  ``τ``, emission by Gauss–Legendre (:func:`~.quadrature._emission`);
* implicit: spectral integration over ``panels`` equal panels.

Cost
----
numpy throughout, in batches of ``chunk`` rays (memory grows with it: about 230 MB
at the default 256). 128×128 rays through a 64³ grid, on two shared Xeon cores:
about 0.4–0.7 s for a grid medium, 2–5.5 s classified by a five-point TF
(Marschner–Lobb data), 8–10 s for uniform noise through the same TF (every voxel
crosses TF points) with the box filling the view.

numpy only: no Dr.Jit, no Mitsuba, no code shared with mitvol's renderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .checks import _background, _fail, _rays
from .classification import _split_pieces
from .geometry import box_chord
from .lattice import _lattice_cubics
from .media import ClassifiedMedium, GridMedium, HomogeneousMedium, ImplicitMedium
from .polynomials import _polyint, _polyshift, _polyval
from .quadrature import _emission, _gauss, _spectral_integration
from .ragged import _per_ray_sum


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
        emitted = -np.expm1(-tau) * medium.colour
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


def _chunk_grid(medium, o, d, t0, t1, order, tau_max):
    """``(τ, ∫ T σ c)`` per ray of a :class:`GridMedium` on chords ``[t0, t1]`` (``order``
    and ``tau_max`` unused: the solvers share one signature)."""
    ray, h, cubics = _lattice_cubics(medium.data, medium.grid_to_world, o, d, t0, t1)
    sigma = medium.scale * cubics                                               # (P, K, 4)
    tau_piece = np.maximum(h[:, None] * _polyint(sigma).sum(-1), 0.0)            # (P, K)
    tau = _per_ray_sum(ray, np.broadcast_to(tau_piece, (len(h), 3)), len(o))
    # Constant colour: ∫ T σ c = c (1 - T) exactly, per channel.
    return tau, -np.expm1(-tau) * medium.colour


def _chunk_classified(medium, o, d, t0, t1, order, tau_max):
    """``(τ, ∫ T σ c)`` per ray of a :class:`ClassifiedMedium` on chords ``[t0, t1]``."""
    ray, h_piece, cubics = _lattice_cubics(medium.data, medium.grid_to_world, o, d, t0, t1)
    raw = cubics[:, 0, :]                                                       # (P, 4)
    lo, hi = medium.data_range
    s = raw / (hi - lo)
    s[:, 0] -= lo / (hi - lo)
    levels = medium.tf.levels()
    piece, xa, xb = _split_pieces(s, levels)
    s_sub = _polyshift(s[piece], xa, xb - xa)              # (S, 4)
    h = h_piece[piece] * (xb - xa)
    seg = np.searchsorted(levels, _polyval(s_sub, 0.5), side="right")
    a_op, b_op, a_c, b_c = medium.tf.segments()
    sigma = medium.scale * (b_op[seg, None] * s_sub)
    sigma[:, 0] += medium.scale * a_op[seg]
    colour = b_c[seg][:, :, None] * s_sub[:, None, :]                             # (S, 3, 4)
    colour[:, :, 0] += a_c[seg]
    return _emission(ray[piece], h, sigma[:, None, :], colour, len(o), order, tau_max)


def _chunk_implicit(medium, o, d, t0, t1, order, tau_max):
    """``(τ, ∫ T σ c)`` per ray of an :class:`ImplicitMedium` on chords ``[t0, t1]``
    (``tau_max`` unused)."""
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
    if medium.colour is None:
        return tau, np.zeros((n, 3))
    col = _channels(medium.colour(p.reshape(-1, 3)), p.shape[0] * m * order, "colour(p)", want=3)
    col = col.reshape(n, m, order, 3)
    integrand = np.exp(-tau_node) * sig * col
    return tau, h[:, None] * np.einsum("q,rmqk->rk", w, integrand)


def _channels(value, count, name, want=None):
    """A user callable's ``count`` values as ``(count, 1)`` or ``(count, 3)`` (``want``
    channels if given), or refused."""
    v = np.asarray(value, np.float64)
    v = v.reshape(count, -1) if v.size in (count, 3 * count) else v
    if v.shape not in ((count, 1), (count, 3)) or (want is not None and v.shape[1] != want):
        _fail(f"{name}.shape", np.shape(value), f"({count},) or ({count}, 3) for {count} points"
              if want is None else f"({count}, {want})")
    return v
