"""The sRGB transfer curve (IEC 61966-2-1), undone.

Colours come sRGB-encoded from where users pick them (colour pickers, ``#rrggbb``),
from matplotlib's colour maps and from 3D Slicer's presets; mitvol renders in linear
RGB. Pure numpy: the presets and the viewer use it without Mitsuba's plugins.
"""

from __future__ import annotations

import numpy as np


def srgb_to_linear(c) -> np.ndarray:
    """Encoded sRGB values in [0, 1] (any shape) to linear RGB (float64)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
