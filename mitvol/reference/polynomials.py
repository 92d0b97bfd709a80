"""Polynomial arithmetic on coefficient arrays, vectorised over leading axes.

A coefficient array holds the power basis on its last axis, ``p(x) = Σ c[..., k] xᵏ``,
with ``x ∈ [0, 1]`` the local parameter of a piece (well conditioned there). Products,
Horner evaluation, antiderivatives, affine reparametrisation and a Bernstein upper
bound: what the exact integration of cubics along lattice pieces needs. numpy and
``math`` only.
"""

from __future__ import annotations

import math

import numpy as np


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
