r"""Quadrature: Gauss–Legendre rules, spectral integration, and the emission term.

Emission
--------
On a sub-interval ``[a, b]`` where ``σ`` and ``c`` are cubics (lattice pieces, split at
the transfer function's control points), ``τ`` is exact and the emission term is

    ΔL = T(a) ∫ₐᵇ exp(-(τ(t) - τ(a))) σ(t) c(t) dt,

a smooth (entire) integrand, integrated by Gauss–Legendre of order ``order``
(default 12) in :func:`_emission`. ``T(a)`` is carried exactly across sub-intervals as
``exp(-Σ τ)`` of the preceding exact optical depths. Gauss's error on ``e^{-λt}`` over a
stretch of optical depth ``λh`` is about ``(λh)^{2q}(q!)^4 / ((2q+1)((2q)!)^3)``,
round-off for ``λh ≤ 1`` and ``q = 12``, so a sub-interval whose optical depth can
exceed ``tau_max`` (bounded above by its Bernstein coefficients) is split into equal
parts first (at most :data:`MAX_PARTS`). Emission is integrated only while
``T ≥ NEGLIGIBLE_T = 1e-20`` in some channel (sub-intervals entered below it are
skipped, one that crosses it is cut there): what is left out is below
``1e-20 · max c``.

Spectral integration
--------------------
Implicit media have no lattice: the chord is cut into equal panels, on each ``σ`` and
``c`` are sampled at the Gauss nodes, and ``τ`` at the nodes comes from the exact
antiderivative of the interpolating polynomial (:func:`_spectral_integration`). The
error falls spectrally with the number of panels for smooth fields, and only
algebraically where they have kinks.

numpy and ``math`` only (nodes from ``numpy.polynomial.legendre``).
"""

from __future__ import annotations

import math

import numpy as np

from .polynomials import _bernstein_max, _polyint, _polyval
from .ragged import _exclusive_cumsum, _per_ray_sum, _ragged

#: Emission is integrated only where some channel's transmittance is at least this.
NEGLIGIBLE_T = 1e-20
#: Most equal parts a sub-interval is split into for the emission quadrature.
MAX_PARTS = 4096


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


def _emission(ray, h, sigma, colour, n, order, tau_max):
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
    col = _polyval(colour[sub_id][:, :, None, :], yy)                            # (P, 3, q)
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
