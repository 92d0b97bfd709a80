"""The ``colourmap`` transfer function: a matplotlib colour map, by name."""

from __future__ import annotations

import difflib

import mitsuba as mi
import numpy as np

from .piecewise import PiecewiseTransfer
from .srgb import srgb_to_linear


#: The most control points a colour map is sampled to: 256 times the 256 entries of
#: matplotlib's maps, far finer than any difference an image can show. Beyond it the
#: construction itself takes seconds (10⁸ samples: about 24 s and 5 GB) for nothing.
MAX_SAMPLES = 65536


def sample_colour_map(name: str, samples: int | None = None, raw: bool = False,
                      plugin: str = "colourmap") -> tuple[np.ndarray, np.ndarray]:
    """``(positions, colours (n, 3))``: matplotlib's colour map ``name`` at ``n`` evenly
    spaced positions ``i/(n-1)``, linearised from sRGB unless ``raw``.

    ``samples`` defaults to the map's own number of entries (256 for ``viridis``), so
    that a listed colour map is reproduced entry for entry.
    """
    try:
        import matplotlib  # an edge: only when a colour map is built
    except ImportError:
        raise ImportError(f"{plugin}: colour maps come from matplotlib, which is not installed "
                          "(pip install 'mitvol[plots]')") from None

    try:
        cmap = matplotlib.colormaps[name]
    except KeyError:
        close = difflib.get_close_matches(name, list(matplotlib.colormaps), n=5)
        raise ValueError(f'{plugin}: name = "{name}" is not a matplotlib colour map'
                         + (f"; did you mean {', '.join(repr(c) for c in close)}?" if close else
                            "; see matplotlib.colormaps for the names")) from None
    n = cmap.N if samples is None else samples
    if not (isinstance(n, int) and not isinstance(n, bool) and 2 <= n <= MAX_SAMPLES):
        raise ValueError(f"{plugin}: samples = {n!r} is invalid: expected an integer from 2 to "
                         f"{MAX_SAMPLES}")
    positions = np.linspace(0.0, 1.0, n)
    colours = np.asarray(cmap(positions), np.float64)[:, :3]
    return positions, (colours if raw else srgb_to_linear(colours))


class ColourMapTransfer(PiecewiseTransfer):
    r"""
    .. _transfer-colourmap:

    Colour-map transfer function (:monosp:`colourmap`)
    --------------------------------------------------

    .. pluginparameters::

     * - name
       - |string|
       - A matplotlib colour map (``viridis``, ``magma``, ``coolwarm``, ``gray``;
         ``_r`` reverses it). (Default: ``viridis``)
     * - samples
       - |int|
       - Number of control points it is sampled to, evenly spaced in [0, 1]: 2 to
         65536. (Default: the map's own size, 256 for most)
     * - raw
       - |bool|
       - Use matplotlib's sRGB-encoded values as they are, instead of converting
         them to linear RGB. (Default: false, so that an sRGB image of an opaque
         region shows the colour map's own colours)
     * - opacity, opacity_unit, unit_distance
       - |string|, |string|, |float|
       - The opacity function (see :mod:`mitvol.transfer.opacity`). (Default: ``"0 0, 1 1"``)
       - |exposed| as ``opacity_positions``, ``opacity_values``, ``unit_distance``

    A convenience: the colour map is sampled once, at construction, to the control
    points of a :ref:`piecewise <transfer-piecewise>` transfer function, and then
    behaves exactly as one (its points are exposed as ``colour_positions`` and
    ``colour_values`` and may be edited between renders).

    .. tabs::

        .. code-tab:: xml

            <texture type="colourmap" name="transfer_function">
                <string name="name" value="magma"/>
                <string name="opacity" value="0 0, 0.25 0, 1 6"/>
            </texture>
    """

    def _colour_points(self, props):
        samples = props.get("samples", None)
        return sample_colour_map(props.get("name", "viridis"), samples, bool(props.get("raw", False)),
                                 self.plugin)

    def to_string(self):
        return (f"ColourMapTransfer[colour_positions={self.colour_positions}, "
                f"colour_values={self.colour_values}, opacity={self.opacity}]")


mi.register_texture("colourmap", lambda props: ColourMapTransfer(props))
