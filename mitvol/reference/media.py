r"""The reference media: what fills the box, as plain float64 data.

* :class:`HomogeneousMedium`: constant ``σ`` (grey or per RGB channel) and ``c``;
  closed form ``T = exp(-σℓ)``, ``L = c(1 - T) + T·L_bg``.
* :class:`GridMedium`: ``σ = scale · f(p)`` with ``f`` the interpolant of
  Mitsuba's ``gridvolume`` (:mod:`.lattice`), constant ``c`` (0 for Mitsuba's
  absorbing media).
* :class:`ClassifiedMedium`: an intensity grid, normalised by a data range
  ``s = (f - lo)/(hi - lo)`` and classified by a piecewise-linear
  :class:`~.classification.TransferFunction`: ``σ = scale · opacity(s)``,
  ``c = colour(s)``. ``s`` is not clamped (the TF clamps beyond its end points); with
  all control points in ``[0, 1]`` this equals mitvol's ``classified`` medium, which
  clamps ``s`` first.
* :class:`ImplicitMedium`: Python callables ``σ(p)``, ``c(p)`` for analytic fields.

Each checks and normalises its fields on construction (frozen dataclasses). numpy
only: none of them wraps a Mitsuba or mitvol medium; the tests build the matching
scenes separately.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .checks import _affine, _fail, _grid, _rgb
from .classification import TransferFunction
from .geometry import default_grid_to_world


@dataclass(frozen=True)
class HomogeneousMedium:
    """Constant extinction ``sigma`` (scalar or RGB) and colour ``colour`` in a box."""

    to_world: np.ndarray
    sigma: float | np.ndarray
    colour: float | np.ndarray = 0.0

    def __post_init__(self):
        object.__setattr__(self, "to_world", _affine(self.to_world, "to_world"))
        sigma = np.asarray(self.sigma, np.float64)
        if sigma.shape not in ((), (1,), (3,)) or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            _fail("sigma", self.sigma, "a finite scalar or RGB triple >= 0")
        object.__setattr__(self, "sigma", np.broadcast_to(sigma.reshape(-1), (3,)).copy())
        object.__setattr__(self, "colour", _rgb(self.colour, "colour"))


@dataclass(frozen=True)
class GridMedium:
    """Mitsuba's ``heterogeneous`` medium: ``σ = scale · gridvolume(p)``, constant colour.

    ``data``: ``(Z, Y, X)`` or ``(Z, Y, X, C)`` with ``C`` in {1, 3} (per-channel σ),
    values ≥ 0. ``to_world``: the box; ``grid_to_world``: the grid's own (default: it
    fills the box). ``colour`` is the emitted colour (0: absorbing only, as Mitsuba's).
    """

    data: np.ndarray
    to_world: np.ndarray
    scale: float = 1.0
    colour: float | np.ndarray = 0.0
    grid_to_world: np.ndarray | None = None

    def __post_init__(self):
        data = _grid(self.data, "data")
        if not (math.isfinite(self.scale) and self.scale >= 0.0):
            _fail("scale", self.scale, "a finite value >= 0")
        if np.any(data < 0.0):
            _fail("min(data)", float(data.min()), "values >= 0 (σ is an extinction)")
        _init_grid_frames(self)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "colour", _rgb(self.colour, "colour"))


@dataclass(frozen=True)
class ClassifiedMedium:
    """An intensity grid classified by a transfer function.

    ``s = (gridvolume(p) - data_range[0]) / (data_range[1] - data_range[0])``,
    ``σ = scale · tf.opacity(s)``, ``c = tf.colour(s)``. ``data`` is ``(Z, Y, X)`` (or with
    one channel), ``to_world`` the box, ``grid_to_world`` the grid's (default: fills the box).
    """

    data: np.ndarray
    to_world: np.ndarray
    tf: TransferFunction
    data_range: tuple[float, float] = (0.0, 1.0)
    scale: float = 1.0
    grid_to_world: np.ndarray | None = None

    def __post_init__(self):
        data = _grid(self.data, "data", channels=(1,))
        lo, hi = (float(v) for v in self.data_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            _fail("data_range", self.data_range, "finite (lo, hi) with hi > lo")
        if not (math.isfinite(self.scale) and self.scale >= 0.0):
            _fail("scale", self.scale, "a finite value >= 0")
        if not isinstance(self.tf, TransferFunction):
            _fail("tf", type(self.tf).__name__, "a mitvol.reference.TransferFunction")
        _init_grid_frames(self)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "data_range", (lo, hi))


@dataclass(frozen=True)
class ImplicitMedium:
    """Analytic fields in a box: ``sigma(p)`` → ``(M,)`` (or ``(M, 3)`` per channel) and
    optionally ``colour(p)`` → ``(M, 3)``, for world points ``p`` of shape ``(M, 3)``.

    The chord is cut into ``panels`` equal pieces integrated spectrally (see the module
    docstring); raise ``panels`` until the result stops changing.
    """

    to_world: np.ndarray
    sigma: Callable[[np.ndarray], np.ndarray]
    colour: Callable[[np.ndarray], np.ndarray] | None = None
    panels: int = 64

    def __post_init__(self):
        object.__setattr__(self, "to_world", _affine(self.to_world, "to_world"))
        if not callable(self.sigma):
            _fail("sigma", type(self.sigma).__name__, "a callable sigma(p)")
        if self.colour is not None and not callable(self.colour):
            _fail("colour", type(self.colour).__name__, "a callable colour(p) or None")
        if not (isinstance(self.panels, (int, np.integer)) and self.panels >= 1):
            _fail("panels", self.panels, "an integer >= 1")


def _init_grid_frames(medium):
    """Check and set a grid medium's ``to_world`` and ``grid_to_world`` (default: fills the box)."""
    box = _affine(medium.to_world, "to_world")
    grid = default_grid_to_world(box) if medium.grid_to_world is None else \
        _affine(medium.grid_to_world, "grid_to_world")
    object.__setattr__(medium, "to_world", box)
    object.__setattr__(medium, "grid_to_world", grid)
