"""The emission–absorption step: optical depth to opacity, front-to-back compositing.

Along a ray the radiance is

    L = ∫ T(t) σ(t) c(t) dt + T(D) L_bg,        T(t) = exp(-∫₀ᵗ σ),

with extinction ``σ`` and emitted colour ``c``. A step of length ``Δt`` over which
``σ`` and ``c`` are taken constant has optical depth ``τ = σ·Δt``, opacity
``α = 1 - exp(-τ)`` and updates ``L += T·α·c`` and ``T *= 1 - α``. This is exact for
piecewise-constant media; sampled at the midpoint of each step it is second order.
"""

from __future__ import annotations

import math

import drjit as dr

#: The largest per-sample opacity an alpha-unit transfer function may reach: ``α = 1``
#: would be an infinite extinction (``-ln(1 - α)``). This bound gives
#: ``σ·Δt₀ ≈ 16``, a transmittance of 1e-7 per sample: opaque to every pixel (two
#: float32 ulps below 1).
MAX_SAMPLE_OPACITY = 1.0 - 1e-7


def step_opacity(tau):
    """``α = 1 - exp(-τ)`` without the cancellation of float32 at small ``τ``.

    ``1 - exp(-τ)`` loses ``log2(1/τ)`` bits (a relative error of 1e-4 at
    ``τ = 1e-3``). Below ``τ = 0.5`` the Taylor series to ``τ⁸`` is used instead; its
    truncation error there is below 2e-8 relative, above it the subtraction loses
    less than two bits.
    """
    series = 1.0 / 40320.0
    for k in range(8, 1, -1):
        series = (1.0 / _factorial(k - 1)) - tau * series
    series = tau * series
    return dr.select(tau < 0.5, series, 1.0 - dr.exp(-tau))


def _factorial(k: int) -> float:
    return float(math.factorial(k))


def step_terms(T, sigma, c, dt):
    """What one step adds and passes on: its emission reaching the ray origin,
    ``T·α·c``, and its transmittance ``exp(-σ·Δt)``.

    ``sigma`` may be a spectrum (per-channel extinction); ``c`` is the emitted colour
    of the step, not premultiplied by opacity.
    """
    tau = sigma * dt
    return T * step_opacity(tau) * c, dr.exp(-tau)


def composite_step(L, T, sigma, c, dt):
    """One front-to-back step: returns the updated ``(L, T)``."""
    emitted, transmittance = step_terms(T, sigma, c, dt)
    return L + emitted, T * transmittance


def opacity_correction(alpha, dt, dt0):
    """A per-sample opacity ``α`` given at step ``Δt₀``, corrected to step ``Δt``:
    ``α' = 1 - (1 - α)^(Δt/Δt₀)``. Equivalent to treating
    ``σ = -ln(1 - α)/Δt₀`` as the extinction."""
    return 1.0 - dr.power(1.0 - alpha, dt / dt0)


def alpha_to_extinction(alpha, dt0):
    """The extinction ``σ = -ln(1 - α)/Δt₀`` of a per-sample opacity ``α`` at step ``Δt₀``
    (``α`` is clamped to :data:`MAX_SAMPLE_OPACITY` so that ``σ`` stays finite)."""
    return -dr.log(1.0 - dr.minimum(alpha, MAX_SAMPLE_OPACITY)) * (1.0 / dt0)
