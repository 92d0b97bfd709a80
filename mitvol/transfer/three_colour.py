"""The ``threecolour`` transfer function: low, mid and high colours, a movable mid."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .base import TransferFunction, check_colour, clamp_unit

DEFAULTS = {"low": (0.0, 0.0, 1.0), "mid": (1.0, 1.0, 1.0), "high": (1.0, 0.0, 0.0)}


def eval_three_colour(low, mid, high, m, u):
    """The three-colour ramp at ``u`` (clamped to [0, 1]; NaN counts as 0):

    ``c(u) = lerp(low, mid, u/m)`` for ``u < m`` and
    ``c(u) = lerp(mid, high, (u - m)/(1 - m))`` for ``u >= m``.

    ``c(0) = low``, ``c(m) = mid`` and ``c(1) = high`` exactly (``dr.lerp`` is exact at
    both ends). A degenerate mid position keeps ``c(m) = mid``: at ``m = 0`` the low
    colour is never reached, at ``m = 1`` the high colour is not. The divisors are
    guarded so that no lane divides by zero, selected or not.
    """
    u = clamp_unit(u)
    upper = u >= m
    # Reciprocals of the uniform mid position: computed once, not per sample. A
    # product with a reciprocal may miss 1 by an ulp, so u = 1 is pinned to the high
    # colour (unless m = 1, where it is the mid colour's).
    w_low = u * (1.0 / dr.select(m > 0.0, m, 1.0))
    w_high = dr.select((u >= 1.0) & (m < 1.0), 1.0, (u - m) * (1.0 / dr.select(m < 1.0, 1.0 - m, 1.0)))
    return dr.select(upper, dr.lerp(mid, high, w_high), dr.lerp(low, mid, w_low))


class ThreeColourTransfer(TransferFunction):
    r"""
    .. _transfer-threecolour:

    Three-colour transfer function (:monosp:`threecolour`)
    ------------------------------------------------------

    .. pluginparameters::

     * - low, mid, high
       - |rgb|
       - Colours (linear RGB, ≥ 0) at ``u = 0``, ``u = mid_position`` and ``u = 1``.
         (Default: blue ``0, 0, 1``, white ``1, 1, 1``, red ``1, 0, 0``)
       - |exposed|
     * - mid_position
       - |float|
       - Where the mid colour sits, in [0, 1]. At 0 the ramp runs mid → high over
         the whole range (the low colour is unused); at 1 it runs low → mid.
         (Default: 0.5)
       - |exposed|
     * - opacity, opacity_unit, unit_distance
       - |string|, |string|, |float|
       - The opacity function (see :mod:`mitvol.transfer.opacity`).
         (Default: ``"0 0, 1 1"``, extinction rising linearly with intensity)
       - |exposed| as ``opacity_positions``, ``opacity_values``, ``unit_distance``

    The colour of the original renderer: linear from ``low`` to ``mid`` below the mid
    position, linear from ``mid`` to ``high`` above it,

    .. math::

        c(u) = \begin{cases}
            \mathrm{lerp}(c_\text{low}, c_\text{mid}, u/m) & u < m \\
            \mathrm{lerp}(c_\text{mid}, c_\text{high}, (u - m)/(1 - m)) & u \ge m.
        \end{cases}

    .. tabs::

        .. code-tab:: xml

            <texture type="threecolour" name="transfer_function">
                <rgb name="low" value="0.05, 0.1, 0.6"/>
                <rgb name="mid" value="0.9, 0.9, 0.9"/>
                <rgb name="high" value="0.8, 0.1, 0.05"/>
                <float name="mid_position" value="0.3"/>
                <string name="opacity" value="0 0, 1 4"/>
            </texture>
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        for name, default in DEFAULTS.items():
            value = check_colour(self.plugin, name, props.get(name, default))
            setattr(self, name, mi.Color3f(*(float(x) for x in value)))
        m = props.get("mid_position", 0.5)
        self._check_mid(m)
        self.mid_position = mi.Float(float(m))
        dr.make_opaque(self.low, self.mid, self.high, self.mid_position)

    def _check_mid(self, m):
        if not (isinstance(m, (int, float)) and 0.0 <= m <= 1.0):
            raise ValueError(f"{self.plugin}: mid_position = {m} is invalid: expected a value in [0, 1]")

    def colour_breakpoints(self):
        return np.array([float(dr.slice(self.mid_position))])

    def eval_colour(self, u, active=True):
        return eval_three_colour(self.low, self.mid, self.high, self.mid_position, u)

    def traverse(self, cb):
        super().traverse(cb)
        for name in DEFAULTS:
            cb.put(name, getattr(self, name), mi.ParamFlags.Differentiable)
        # Differentiable: c(u) is continuous and piecewise smooth in m (for 0 < m < 1)
        cb.put("mid_position", self.mid_position, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        super().parameters_changed(keys)
        for name in DEFAULTS:
            value = getattr(self, name)
            if dr.width(value) != 1:
                raise ValueError(f"{self.plugin}: {name} has {dr.width(value)} entries: expected one colour")
            check_colour(self.plugin, name, np.array(value))
        if dr.width(self.mid_position) != 1:
            raise ValueError(f"{self.plugin}: mid_position has {dr.width(self.mid_position)} entries: "
                             "expected one value")
        self._check_mid(float(dr.slice(self.mid_position)))
        dr.make_opaque(self.low, self.mid, self.high, self.mid_position)

    def to_string(self):
        return (f"ThreeColourTransfer[low={self.low}, mid={self.mid}, high={self.high}, "
                f"mid_position={self.mid_position}, opacity={self.opacity}]")


mi.register_texture("threecolour", lambda props: ThreeColourTransfer(props))
