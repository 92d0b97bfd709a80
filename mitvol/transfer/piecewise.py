"""The ``piecewise`` transfer function: colour and opacity control points, VTK style."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .base import TransferFunction, check_colour
from .points import check_points, eval_piecewise, example_points, parse_points


class PiecewiseTransfer(TransferFunction):
    r"""
    .. _transfer-piecewise:

    Piecewise-linear transfer function (:monosp:`piecewise`)
    --------------------------------------------------------

    .. pluginparameters::

     * - colour
       - |string|
       - Colour control points ``"u r g b, u r g b, …"``: normalised intensity and
         linear RGB colour (≥ 0), positions non-decreasing. (Required)
       - |exposed| as ``colour_positions`` (``n``) and ``colour_values`` (``3n``, interleaved)
     * - opacity, opacity_unit, unit_distance
       - |string|, |string|, |float|
       - The opacity function, common to all transfer functions (see
         :class:`mitvol.transfer.opacity.OpacityFunction`). (Default: ``"0 0, 1 1"``)
       - |exposed| as ``opacity_positions``, ``opacity_values``, ``unit_distance``

    The form VTK's ``vtkColorTransferFunction`` and ``vtkPiecewiseFunction`` (and
    ParaView's colour and opacity editors) use: any number of colour points and,
    independently, any number of opacity points; both are interpolated linearly and
    clamped outside their first and last point. Two points at one position make a
    step (the right-hand point holds at the position). Unsorted points are an error.

    .. tabs::

        .. code-tab:: xml

            <texture type="piecewise" name="transfer_function">
                <string name="colour" value="0 0 0 0, 0.3 0.9 0.3 0.1, 1 1 1 0.8"/>
                <string name="opacity" value="0 0, 0.2 0, 0.4 2, 1 8"/>
            </texture>
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        positions, values = self._colour_points(props)
        self.colour_positions = mi.Float(positions)
        self.colour_values = mi.Float(values.ravel())
        dr.make_opaque(self.colour_positions, self.colour_values)

    def _colour_points(self, props):
        """``(positions, values (n, 3))`` from ``props``; the colour map overrides this."""
        if "colour" not in props:
            raise ValueError(f'{self.plugin}: missing "colour": expected control points '
                             f'"u r g b, …" (e.g. "{example_points(3)}")')
        positions, values = parse_points(props["colour"], 3, self.plugin, "colour")
        for k, c in enumerate(values):
            check_colour(self.plugin, f"colour value {k}", c)
        return positions, values

    def colour_breakpoints(self):
        return np.array(self.colour_positions, np.float64)

    def eval_colour(self, u, active=True):
        return eval_piecewise(self.colour_positions, self.colour_values, u, channels=3)

    def traverse(self, cb):
        super().traverse(cb)
        # As the opacity positions: differentiable except across a jump
        cb.put("colour_positions", self.colour_positions, mi.ParamFlags.Differentiable)
        cb.put("colour_values", self.colour_values, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        super().parameters_changed(keys)
        positions = np.array(self.colour_positions, np.float64)
        values = np.array(self.colour_values, np.float64)
        if values.size != 3 * positions.size:
            raise ValueError(
                f"{self.plugin}: colour_values has {values.size} entries for {positions.size} "
                f"colour_positions: expected {3 * positions.size} (r g b per point)")
        _, values = check_points(positions, values.reshape(-1, 3), self.plugin, "colour")
        for k, c in enumerate(values):
            check_colour(self.plugin, f"colour value {k}", c)
        dr.make_opaque(self.colour_positions, self.colour_values)

    def to_string(self):
        return (f"PiecewiseTransfer[colour_positions={self.colour_positions}, "
                f"colour_values={self.colour_values}, opacity={self.opacity}]")


mi.register_texture("piecewise", lambda props: PiecewiseTransfer(props))
