"""The opacity part of a transfer function: extinction per unit length of intensity.

Every transfer function holds one :class:`OpacityFunction`, a piecewise-linear
function of the normalised intensity ``u`` given by control points. Its values mean,
depending on ``opacity_unit``:

``extinction`` (default)
    ``σ(u)`` in inverse world units: the extinction coefficient of the emission–
    absorption model. A ray through a length ``ℓ`` of constant ``σ`` keeps
    ``T = exp(-σ·ℓ)`` of the light behind it, whatever the step size. This is the
    physical quantity, and the one Mitsuba's media use.
``alpha``
    ``α(u)`` in [0, 1]: the opacity of *one sample* taken at the step ``Δt₀ =
    unit_distance`` (the convention of many DVR tools, e.g. ParaView's
    ``ScalarOpacityUnitDistance``). It is interpolated as given and then converted to
    the extinction ``σ = -ln(1 - α)/Δt₀``, so that a step ``Δt`` gets the corrected
    opacity ``α' = 1 - (1 - α)^(Δt/Δt₀)`` (opacity correction): the image no longer
    changes with the step size, and at ``Δt = Δt₀`` each sample has opacity ``α``.
    ``α = 1`` (opaque) is clamped to ``MAX_SAMPLE_OPACITY`` (``1 - 1e-7``,
    :mod:`mitvol.compositing`) so that ``σ`` stays finite.

The medium multiplies the result by its ``scale``.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..compositing import MAX_SAMPLE_OPACITY, alpha_to_extinction
from .points import check_points, eval_piecewise, max_piecewise, parse_points

UNITS = ("extinction", "alpha")
DEFAULT_OPACITY = "0 0, 1 1"


class OpacityFunction:
    """``σ(u)``: a piecewise-linear opacity in extinction or per-sample alpha units.

    Built from the ``opacity``, ``opacity_unit`` and ``unit_distance`` properties of
    the transfer function that owns it (see the module docstring). ``opacity`` is a
    control-point string ``"u value, u value, …"`` or a single float (a constant).
    """

    def __init__(self, positions, values, unit: str = "extinction", unit_distance: float | None = None,
                 plugin: str = "opacity"):
        self.plugin = plugin
        if unit not in UNITS:
            raise ValueError(f'{plugin}: opacity_unit = "{unit}" is invalid: expected one of {UNITS}')
        if unit == "alpha":
            if unit_distance is None:
                raise ValueError(f'{plugin}: opacity_unit = "alpha" needs unit_distance: the step Δt₀ '
                                 "(world units) at which the per-sample opacities were chosen")
            self._check_unit_distance(unit_distance)
        self.unit = unit
        positions, values = check_points(positions, values, plugin, "opacity")
        self._check_values(values.ravel())
        self.positions = mi.Float(positions)
        self.values = mi.Float(values.ravel())
        self.unit_distance = mi.Float(1.0 if unit_distance is None else float(unit_distance))
        dr.make_opaque(self.positions, self.values, self.unit_distance)

    @classmethod
    def from_props(cls, props: mi.Properties, plugin: str) -> "OpacityFunction":
        opacity = props.get("opacity", DEFAULT_OPACITY)
        if isinstance(opacity, str):
            positions, values = parse_points(opacity, 1, plugin, "opacity")
        elif isinstance(opacity, (int, float)):
            positions, values = np.zeros(1), np.array([[float(opacity)]])
        else:
            raise ValueError(f"{plugin}: opacity = {opacity!r} is invalid: expected control points "
                             '"u value, u value, …" or a number')
        unit_distance = props.get("unit_distance", None)
        return cls(positions, values, props.get("opacity_unit", "extinction"),
                   None if unit_distance is None else float(unit_distance), plugin)

    # ------------------------------------------------------------------ checks

    def _check_unit_distance(self, dt0):
        if not (math.isfinite(dt0) and dt0 > 0.0):
            raise ValueError(f"{self.plugin}: unit_distance = {dt0} is invalid: expected a finite "
                             "step Δt₀ > 0 (world units)")

    def _check_values(self, values: np.ndarray):
        bad = ~((values >= 0.0) & (values <= 1.0)) if self.unit == "alpha" else ~(values >= 0.0)
        if np.any(bad):
            k = int(np.argmax(bad))
            expected = "an opacity in [0, 1]" if self.unit == "alpha" else "an extinction >= 0"
            raise ValueError(f"{self.plugin}: opacity value {k} = {values[k]} is invalid: expected "
                             f"{expected} (opacity_unit = \"{self.unit}\")")

    # ------------------------------------------------------------------ evaluation

    def eval(self, u):
        """Extinction ``σ(u)`` (inverse world units, before the medium's ``scale``)."""
        value = eval_piecewise(self.positions, self.values, u)
        if self.unit == "alpha":
            return alpha_to_extinction(value, self.unit_distance)
        return value

    def max_extinction(self, lo, hi):
        """An upper bound of ``σ(u)`` over ``u ∈ [lo, hi]`` (numpy, for majorants and
        empty-space skipping; ``lo``, ``hi`` floats or arrays of intervals)."""
        value = max_piecewise(np.array(self.positions), np.array(self.values), lo, hi)
        if self.unit == "alpha":
            # as alpha_to_extinction, in float64 (σ grows with α: the bound carries over)
            dt0 = float(dr.slice(self.unit_distance))
            value = -np.log1p(-np.minimum(value, MAX_SAMPLE_OPACITY)) / dt0
        return float(value) if np.ndim(value) == 0 else value

    # ------------------------------------------------------------------ parameters

    def traverse(self, cb):
        # Positions are differentiable: σ(u) is piecewise linear in them too. Not across a
        # jump (two points at one position), whose movement a sampled march cannot see.
        cb.put("opacity_positions", self.positions, mi.ParamFlags.Differentiable)
        cb.put("opacity_values", self.values, mi.ParamFlags.Differentiable)
        cb.put("unit_distance", self.unit_distance, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        positions = np.array(self.positions, np.float64)
        values = np.array(self.values, np.float64)
        if values.size != positions.size:
            raise ValueError(f"{self.plugin}: opacity_values has {values.size} entries for "
                             f"{positions.size} opacity_positions: expected one per position")
        check_points(positions, values, self.plugin, "opacity")
        self._check_values(values)
        self._check_unit_distance(float(dr.slice(self.unit_distance)))
        # Values written by params.update() are literals: opaque, or each new value
        # would compile a new kernel
        dr.make_opaque(self.positions, self.values, self.unit_distance)

    def __repr__(self):
        return (f"OpacityFunction[unit={self.unit}, positions={self.positions}, values={self.values}"
                + (f", unit_distance={self.unit_distance}]" if self.unit == "alpha" else "]"))
