"""Transfer functions: intensity to emitted colour and extinction.

A transfer function maps a normalised intensity ``u ∈ [0, 1]`` (the classified
medium normalises the data range onto it) to an emitted colour ``c(u)`` and an
extinction ``σ(u)`` (see :mod:`mitvol.transfer.base`). Three kinds, each a Mitsuba
texture plugin that a ``classified`` medium takes as its ``transfer_function``:

=================  =====================================  ====================
plugin             colour                                 Python
=================  =====================================  ====================
``threecolour``    low → mid → high, movable mid          :func:`ThreeColour`
``piecewise``      any number of (u, rgb) points          :func:`Piecewise`
``colourmap``      a matplotlib colour map, by name       :func:`ColourMap`
=================  =====================================  ====================

All share the opacity function of :mod:`mitvol.transfer.opacity`: piecewise-linear
control points ``(u, value)``, in extinction per unit length (default) or as
per-sample opacities at a reference step (``opacity_unit="alpha"``,
``unit_distance=Δt₀``), converted by opacity correction.

From Python::

    tf = mitvol.transfer.ThreeColour(low=(0, 0, 1), mid=(1, 1, 1), high=(1, 0, 0),
                                     mid_position=0.3, opacity=[(0, 0), (1, 5)])
    tf = mitvol.transfer.Piecewise(colour=[(0, (0, 0, 0)), (1, (1, 0.8, 0.6))],
                                   opacity=[(0, 0), (0.4, 0), (1, 10)])
    tf = mitvol.transfer.ColourMap("viridis", opacity=[(0, 0), (1, 4)])

Presets (:mod:`mitvol.transfer.presets`): named transfer functions in data units (CT in
Hounsfield units, MR), with the shading each implies, for the ``classified`` medium's
``preset`` or as dictionaries (``presets.build``).

Each returns the plugin object, which can be nested in a scene dictionary or
evaluated directly (``tf.eval_colour(u)``); a bad value raises ``ValueError``.
The plugin modules define their classes against the active variant and are
reloaded by :func:`mitvol.register` when it changes, so this package imports them
only when a function is called.
"""

from __future__ import annotations

import numpy as np

from . import presets  # noqa: F401  (numpy only: no variant needed)


def _opacity_items(opacity, opacity_unit, unit_distance, plugin) -> dict:
    from .points import format_points, points_from_array

    items = {"opacity_unit": opacity_unit}
    if unit_distance is not None:
        items["unit_distance"] = float(unit_distance)
    if opacity is None:
        pass
    elif isinstance(opacity, str):
        items["opacity"] = opacity
    elif np.ndim(opacity) == 0:
        items["opacity"] = float(opacity)
    else:
        items["opacity"] = format_points(*points_from_array(opacity, 1, plugin, "opacity"))
    return items


def _colour(value):
    import mitsuba as mi

    c = np.asarray(value, np.float64).ravel()
    if c.size == 1:
        c = np.repeat(c, 3)
    if c.size != 3:
        raise ValueError(f"colour = {value!r} is invalid: expected an RGB colour (three values)")
    return mi.ScalarColor3d(*c)


def _build(module: str, cls: str, plugin: str, items: dict):
    """The plugin object, constructed directly so that a bad value raises its own
    ``ValueError`` (Mitsuba's loader would wrap it in a ``RuntimeError``)."""
    import importlib

    import mitsuba as mi

    props = mi.Properties(plugin)
    for key, value in items.items():
        props[key] = value
    return getattr(importlib.import_module(module), cls)(props)


def ThreeColour(low=(0.0, 0.0, 1.0), mid=(1.0, 1.0, 1.0), high=(1.0, 0.0, 0.0), mid_position=0.5,
                opacity=None, opacity_unit="extinction", unit_distance=None):
    """A ``threecolour`` transfer function (:class:`~.three_colour.ThreeColourTransfer`).

    ``opacity``: control points ``[(u, value), …]``, a control-point string, a number
    (constant) or None (``"0 0, 1 1"``).
    """
    items = {"low": _colour(low), "mid": _colour(mid), "high": _colour(high),
             "mid_position": float(mid_position)}
    items.update(_opacity_items(opacity, opacity_unit, unit_distance, "threecolour"))
    return _build("mitvol.transfer.three_colour", "ThreeColourTransfer", "threecolour", items)


def Piecewise(colour, opacity=None, opacity_unit="extinction", unit_distance=None):
    """A ``piecewise`` transfer function (:class:`~.piecewise.PiecewiseTransfer`).

    ``colour``: control points ``[(u, (r, g, b)), …]`` or ``[(u, r, g, b), …]``, or a
    control-point string; ``opacity`` as for :func:`ThreeColour`.
    """
    from .points import format_points, points_from_array

    items = {"colour": colour if isinstance(colour, str) else
             format_points(*points_from_array(colour, 3, "piecewise", "colour"))}
    items.update(_opacity_items(opacity, opacity_unit, unit_distance, "piecewise"))
    return _build("mitvol.transfer.piecewise", "PiecewiseTransfer", "piecewise", items)


def ColourMap(name="viridis", samples=None, raw=False, opacity=None, opacity_unit="extinction",
              unit_distance=None):
    """A ``colourmap`` transfer function (:class:`~.colour_map.ColourMapTransfer`):
    matplotlib's colour map ``name`` sampled to ``samples`` control points."""
    items = {"name": str(name), "raw": bool(raw)}
    if samples is not None:
        items["samples"] = int(samples)
    items.update(_opacity_items(opacity, opacity_unit, unit_distance, "colourmap"))
    return _build("mitvol.transfer.colour_map", "ColourMapTransfer", "colourmap", items)
