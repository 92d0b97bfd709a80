"""Procedural demo volumes: known values, integrals, determinism, Mitsuba's texel convention."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol import io
from mitvol.volumes import procedural as pv


def test_marschner_lobb_known_values_and_orientation():
    ml = pv.marschner_lobb(41)
    assert ml.shape == (41, 41, 41) and ml.dtype == np.float32
    assert 0.0 <= ml.min() and ml.max() <= 1.0
    # Voxel 20 of 41 sits at exactly 0: rho(0,0,0) = (1 - 0 + 0.25*(1 + cos 12π)) / 2.5 = 0.6.
    assert ml[20, 20, 20] == pytest.approx(0.6, abs=1e-7)
    # "1 − sin(πz/2)": dense at the bottom (z = -1), thin at the top; a copy without
    # the "1 −" would be mirrored.
    assert ml[0].mean() > 0.75 and ml[-1].mean() < 0.25
    # At the centre of the top-z corner voxel, by hand.
    c = -1 + 1 / 41
    x, y, z = c, c, -c
    r = np.hypot(x, y)
    rho = (1 - np.sin(np.pi * z / 2) + 0.25 * (1 + np.cos(12 * np.pi * np.cos(np.pi * r / 2)))) / 2.5
    assert ml[-1, 0, 0] == pytest.approx(rho, abs=1e-6)


def test_gridvolume_returns_the_samples_at_texel_centres():
    """``as_volume`` places the grid on [-1, 1]³ so that Mitsuba, at the world
    position of texel (i, j, k) = (-1 + (2i+1)/n, ...), returns sample (i, j, k)."""
    data = pv.marschner_lobb(9)
    grid = mi.load_dict(io.gridvolume_dict(pv.as_volume(data)))
    k, j, i = np.meshgrid(np.arange(9), np.arange(9), np.arange(9), indexing="ij")
    it = dr.zeros(mi.Interaction3f, data.size)
    it.p = mi.Point3f(*(mi.Float((-1 + (2 * a.ravel() + 1) / 9).astype(np.float32)) for a in (i, j, k)))
    values = np.array(grid.eval_1(it))
    np.testing.assert_allclose(values, data.ravel(), atol=2e-6)


def test_sphere_volume_and_shell_area_survive_antialiasing():
    n = 64
    h3 = (2.0 / n) ** 3
    assert pv.sphere(n, 0.8).sum() * h3 == pytest.approx(4 / 3 * np.pi * 0.8 ** 3, rel=5e-3)
    # A shell thinner than a voxel (0.01 < 2/64) keeps its mass 4πR²w.
    assert pv.shell(n, 0.7, 0.01).sum() * h3 == pytest.approx(4 * np.pi * 0.7 ** 2 * 0.01, rel=2e-2)
    assert pv.shell(n, 0.7, 0.01).max() < 0.5               # no voxel is fully inside it


def test_axis_aligned_sheets_have_exact_coverage():
    n, w = 64, 0.01
    s = pv.sheets(n, count=3, thickness=w, normal=(0, 0, 1))
    column = s[:, 10, 20].astype(np.float64)
    assert column.sum() * (2.0 / n) == pytest.approx(3 * w, rel=1e-5)
    assert np.count_nonzero(column) <= 6                    # three sheets, at most two voxels each
    tilted = pv.sheets(n, count=3, thickness=w)
    assert tilted.max() > 0 and not np.array_equal(tilted, s)
    with pytest.raises(ValueError, match="count = 0 is invalid"):
        pv.sheets(n, count=0)


def test_ct_like_is_deterministic_sparse_and_bonsai_sized():
    a = pv.ct_like()
    assert a.shape == (256, 256, 256) and a.dtype == np.float32
    assert a.min() == 0.0 and a.max() <= 1.0
    empty = np.mean(a == 0.0)
    assert 0.9 < empty < 0.99
    np.testing.assert_array_equal(a, pv.ct_like())
    assert not np.array_equal(pv.ct_like(64, seed=1), pv.ct_like(64, seed=0))
    # Pot (0.9) at the bottom, leaves (<= 0.35) at the top, nothing above z = 0.95.
    z_of_max = np.argmax(a.max(axis=(1, 2)) > 0.85)
    assert z_of_max < 64
    assert a[-8:].max() == 0.0
