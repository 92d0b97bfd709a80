"""The emission–absorption step: optical depth to opacity, front-to-back compositing.

Along a ray the radiance is

    L = ∫ T(t) σ(t) c(t) dt + T(D) L_bg,        T(t) = exp(-∫₀ᵗ σ),

with extinction ``σ`` and emitted colour ``c``. A step of length ``Δt`` over which
``σ`` and ``c`` are taken constant has optical depth ``τ = σ·Δt``, opacity
``α = 1 - exp(-τ)`` and updates ``L += T·α·c`` and ``T *= 1 - α``. This is exact for
piecewise-constant media; sampled at the midpoint of each step it is second order.
"""

from __future__ import annotations

import drjit as dr


def step_opacity(tau):
    """``α = 1 - exp(-τ)`` without the cancellation of float32 at small ``τ``.

    Below ``τ = 1e-3`` the cubic Taylor series is accurate to float32 round-off,
    where ``1 - exp(-τ)`` would keep only a few significant bits.
    """
    series = tau * (1.0 - tau * (0.5 - tau * (1.0 / 6.0)))
    return dr.select(tau < 1e-3, series, 1.0 - dr.exp(-tau))


def composite_step(L, T, sigma, c, dt):
    """One front-to-back step: returns the updated ``(L, T)``.

    ``sigma`` may be a spectrum (per-channel extinction); ``c`` is the emitted colour
    of the step, not premultiplied by opacity.
    """
    tau = sigma * dt
    alpha = step_opacity(tau)
    return L + T * alpha * c, T * dr.exp(-tau)


def opacity_correction(alpha, dt, dt0):
    """A per-sample opacity ``α`` given at step ``Δt₀``, corrected to step ``Δt``:
    ``α' = 1 - (1 - α)^(Δt/Δt₀)``. Equivalent to treating
    ``σ = -ln(1 - α)/Δt₀`` as the extinction."""
    return 1.0 - dr.power(1.0 - alpha, dt / dt0)


def alpha_to_extinction(alpha, dt0):
    """The extinction ``σ = -ln(1 - α)/Δt₀`` of a per-sample opacity ``α`` at step ``Δt₀``
    (``α = 1`` is clamped to ``1 - 1e-7`` so that ``σ`` stays finite)."""
    return -dr.log(1.0 - dr.minimum(alpha, 1.0 - 1e-7)) / dt0
