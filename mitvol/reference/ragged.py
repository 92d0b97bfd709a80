"""Per-ray bookkeeping of ragged lists: each ray owns a varying number of items
(lattice pieces, sub-intervals, quadrature parts), stored flat and grouped by ray.

Index expansion (:func:`_ragged`), per-ray sums and per-ray exclusive prefix sums.
numpy only.
"""

from __future__ import annotations

import numpy as np


def _ragged(counts: np.ndarray):
    """For ragged rows of ``counts`` items: each item's row and index within its row."""
    counts = np.asarray(counts, np.int64)
    row = np.repeat(np.arange(len(counts)), counts)
    start = np.cumsum(counts) - counts
    return row, np.arange(row.size) - start[row]


def _per_ray_sum(ray, values, n):
    """Per ray (of ``n``), the sum of the values of its items."""
    out = np.zeros((n,) + values.shape[1:])
    np.add.at(out, ray, values)
    return out


def _exclusive_cumsum(ray, values, n):
    """Per ray, the sum of the values of the ray's earlier items (items grouped by ray,
    in order). Summed per ray, not over the whole batch, so that no ray's optical depth
    inherits the round-off of the sums of the rays before it."""
    counts = np.bincount(ray, minlength=n)
    row, col = _ragged(counts)
    assert np.array_equal(row, ray), "sub-intervals must be grouped by ray"
    width = int(counts.max(initial=0))
    padded = np.zeros((n, width + 1, values.shape[1]))
    padded[row, col + 1] = values
    return np.cumsum(padded, axis=1)[row, col]
