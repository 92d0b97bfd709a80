r"""Classification in float64: the piecewise-linear transfer function, and where a
ray's normalised intensity crosses its control points.

:class:`TransferFunction` maps normalised intensity ``s`` to opacity and colour,
linear between control points and clamped beyond the ends (as ``np.interp``). Between
consecutive control points it is affine in ``s`` (:meth:`TransferFunction.segments`).

On a lattice piece ``s(t)`` is a cubic; each piece is split where it crosses a control
point (:func:`_split_pieces`): the roots of ``s(t) - x_k``, found per monotone stretch
between the critical points, by bisection to round-off. On each resulting
sub-interval the transfer function is affine in ``s``, so ``σ`` and ``c`` are cubics in
``t`` and ``τ`` is exact.

numpy only: independent of mitvol's transfer-function plugins (:mod:`mitvol.transfer`),
which evaluate the same piecewise-linear maps with Dr.Jit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import _fail
from .polynomials import _polyval
from .ragged import _ragged


@dataclass(frozen=True)
class TransferFunction:
    """A piecewise-linear transfer function on normalised intensity ``s``.

    ``opacity_x``/``opacity_y``: control points of the opacity (``K`` positions,
    non-decreasing, and values ≥ 0); ``colour_x``/``colour_y``: of the colour (``M``
    positions, ``(M, 3)`` RGB values). Linear between control points and clamped to
    the end values outside them, as ``np.interp``. Two control points at the same
    position make a step.
    """

    opacity_x: np.ndarray
    opacity_y: np.ndarray
    colour_x: np.ndarray
    colour_y: np.ndarray

    def __post_init__(self):
        ox, oy = self._points("opacity", self.opacity_x, self.opacity_y, 1)
        cx, cy = self._points("colour", self.colour_x, self.colour_y, 3)
        if np.any(oy < 0.0):
            _fail("opacity_y", oy.tolist(), "values >= 0")
        for name, value in (("opacity_x", ox), ("opacity_y", oy), ("colour_x", cx), ("colour_y", cy)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @staticmethod
    def _points(kind, x, y, width):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        if width == 3 and y.ndim == 1 and y.shape == (3,) and x.size == 1:
            y = y[None, :]
        if x.ndim != 1 or x.size < 1:
            _fail(f"{kind}_x.shape", x.shape, "(K,) with K >= 1")
        want = (x.size,) if width == 1 else (x.size, 3)
        if y.shape != want:
            _fail(f"{kind}_y.shape", y.shape, f"{want} (one value per position in {kind}_x)")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            _fail(f"{kind}_x/{kind}_y", "non-finite entries", "finite values")
        if np.any(np.diff(x) < 0.0):
            _fail(f"{kind}_x", x.tolist(), "non-decreasing positions")
        return x.copy(), y.copy()

    def opacity(self, s) -> np.ndarray:
        return np.interp(s, self.opacity_x, self.opacity_y)

    def colour(self, s) -> np.ndarray:
        s = np.asarray(s, np.float64)
        return np.stack([np.interp(s, self.colour_x, self.colour_y[:, k]) for k in range(3)], axis=-1)

    def levels(self) -> np.ndarray:
        """All control-point positions, sorted and unique: where the TF may kink."""
        return np.unique(np.concatenate([self.opacity_x, self.colour_x]))

    def segments(self):
        """Affine pieces between consecutive :meth:`levels` (and the two clamped ends):
        ``(a_op, b_op, a_c, b_c)`` with ``opacity(s) = a_op[j] + b_op[j]·s`` and
        ``colour(s) = a_c[j] + b_c[j]·s`` on segment ``j``, where ``j = 0`` lies below the
        first level and ``j = J`` above the last."""
        lv = self.levels()
        # Evaluate strictly inside each segment, where np.interp is unambiguous even at
        # steps (repeated positions); the clamped ends are constant.
        lo = np.concatenate([[lv[0] - 1.0], lv])
        hi = np.concatenate([lv, [lv[-1] + 1.0]])
        p = lo + (hi - lo) / 3.0
        q = lo + 2.0 * (hi - lo) / 3.0
        b_op = (self.opacity(q) - self.opacity(p)) / (q - p)
        b_c = (self.colour(q) - self.colour(p)) / (q - p)[:, None]
        b_op[[0, -1]] = 0.0
        b_c[[0, -1]] = 0.0
        a_op = self.opacity(p) - b_op * p
        a_c = self.colour(p) - b_c * p[:, None]
        return a_op, b_op, a_c, b_c


def _monotone_breaks(c):
    """Critical points of cubics ``c`` (``(P, 4)``) strictly inside (0, 1), NaN if none:
    ``(P, 2)``. Roots of ``c1 + 2c2 x + 3c3 x²`` by the cancellation-free quadratic formula."""
    a, b, cc = 3.0 * c[:, 3], 2.0 * c[:, 2], c[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4.0 * a * cc
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (b + np.copysign(sq, b))
        r1 = np.where(a != 0.0, q / a, np.nan)
        r2 = np.where(q != 0.0, cc / q, np.nan)
        r_lin = np.where(b != 0.0, -cc / b, np.nan)            # derivative linear (a = 0)
        r1 = np.where(a == 0.0, r_lin, r1)
        r2 = np.where(a == 0.0, np.nan, r2)
        roots = np.stack([r1, r2], axis=1)
        roots[(disc < 0.0)[:, None] & np.ones((1, 2), bool)] = np.nan
    roots[~((roots > 0.0) & (roots < 1.0))] = np.nan
    return roots


def _level_crossings(c, levels, iterations=60):
    """Where cubics ``c`` (``(P, 4)`` on [0, 1]) cross the ``levels``: ``(piece, x)``."""
    crit = np.sort(_monotone_breaks(c), axis=1)              # NaNs last
    ends = np.concatenate([np.zeros((len(c), 1)), crit, np.ones((len(c), 1))], axis=1)
    # Missing critical points repeat the last real break, giving empty stretches.
    ends = np.fmax.accumulate(np.where(np.isnan(ends), -np.inf, ends), axis=1)
    xa, xb = ends[:, :-1].ravel(), ends[:, 1:].ravel()
    piece = np.repeat(np.arange(len(c)), ends.shape[1] - 1)
    keep = xb > xa
    xa, xb, piece = xa[keep], xb[keep], piece[keep]
    sa, sb = _polyval(c[piece], xa), _polyval(c[piece], xb)
    lo_s, hi_s = np.minimum(sa, sb), np.maximum(sa, sb)
    # Levels strictly between the stretch's end values: on a monotone stretch each is
    # crossed once (a level touched only at an end is not a crossing).
    k_lo = np.searchsorted(levels, lo_s, side="right")
    k_hi = np.searchsorted(levels, hi_s, side="left")
    stretch, j = _ragged(np.maximum(k_hi - k_lo, 0))
    if stretch.size == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    level = levels[k_lo[stretch] + j]
    coef = c[piece[stretch]]
    lo, hi = xa[stretch].copy(), xb[stretch].copy()
    rising = (sb > sa)[stretch]
    for _ in range(iterations):                              # bisection: halves to round-off
        mid = 0.5 * (lo + hi)
        above = _polyval(coef, mid) > level
        right = above == rising                              # the root lies left of mid
        hi = np.where(right, mid, hi)
        lo = np.where(right, lo, mid)
    return piece[stretch], 0.5 * (lo + hi)


def _split_pieces(c, levels):
    """Sub-intervals ``(piece, xa, xb)`` of the pieces, cut at the level crossings, in order."""
    n = len(c)
    piece_x, x = _level_crossings(c, levels)
    pid = np.concatenate([np.arange(n), np.arange(n), piece_x])
    xs = np.concatenate([np.zeros(n), np.ones(n), x])
    order = np.lexsort((xs, pid))
    pid, xs = pid[order], xs[order]
    same = pid[1:] == pid[:-1]
    return pid[:-1][same], xs[:-1][same], xs[1:][same]
