"""The slab test and the box behind a cube, against float64 geometry."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol.compositing import composite_step, step_opacity
from mitvol.geometry import cube_to_world, slab_intersect
from raytools import T, slab_chord, to_matrix


def _slab(o, d):
    hit, t0, t1 = slab_intersect(mi.Point3f(*[mi.Float(np.float32(c)) for c in o.T]),
                                 mi.Vector3f(*[mi.Float(np.float32(c)) for c in d.T]))
    return np.array(hit), np.array(t0), np.array(t1)


def test_slab_matches_float64_on_random_rays():
    rng = np.random.default_rng(1)
    o = rng.uniform(-4, 4, (5000, 3))
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit, t0, t1 = _slab(o, d)
    chord = slab_chord(np.eye(4), o, d)
    marched = np.where(hit, np.maximum(t1, 0) - np.maximum(t0, 0), 0.0)
    assert np.all((chord > 1e-5) <= hit)       # every real crossing is found
    # float32 distances of up to ~8 units: a few ulps
    np.testing.assert_allclose(marched, chord, atol=5e-6)


def test_slab_entry_is_max_of_minima_and_exit_min_of_maxima():
    # A ray crossing the x slab early and the y slab late: the original report's
    # min-of-entries would enter at t = 1 instead of t = 2.
    o = np.array([[-2.0, -3.0, 0.0]])
    d = np.array([[1.0, 1.0, 0.0]]) / np.sqrt(2)
    hit, t0, t1 = _slab(o, d)
    assert hit[0]
    np.testing.assert_allclose([t0[0], t1[0]], [2 * np.sqrt(2), 3 * np.sqrt(2)], rtol=1e-6)
    # Pointing away from the box: the exit is behind the origin, a miss.
    hit, _, _ = _slab(o, -d)
    assert not hit[0]


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_slab_rays_parallel_to_faces(axis):
    # Direction along one axis only: two zero components, origins inside, outside
    # and exactly on the face planes of the other two axes.
    d = np.zeros((5, 3))
    d[:, axis] = 1.0
    o = np.zeros((5, 3))
    o[:, axis] = -3.0
    other = [i for i in range(3) if i != axis]
    o[1, other[0]] = 0.5       # inside
    o[2, other[0]] = 1.5       # outside: a miss
    o[3, other[0]] = 1.0       # on the face plane (0·inf)
    o[4, other] = -1.0         # on an edge
    hit, t0, t1 = _slab(o, d)
    assert np.all(np.isfinite(t0[hit])) and np.all(np.isfinite(t1[hit]))
    assert hit[0] and hit[1] and not hit[2]
    np.testing.assert_allclose(t0[[0, 1]], 2.0)
    np.testing.assert_allclose(t1[[0, 1]], 4.0)
    # Boundary rays either miss or cross the full length: never NaN, never partial.
    for i in (3, 4):
        assert (not hit[i]) or (t0[i] == 2.0 and t1[i] == 4.0)


def test_slab_origin_inside_and_grazing():
    o = np.array([[0.2, -0.3, 0.1], [-2.0, 1.0, 1.0]])
    d = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])    # second: along an edge
    hit, t0, t1 = _slab(o, d)
    assert hit[0] and t0[0] < 0 and t1[0] == pytest.approx(0.9)
    assert (not hit[1]) or (t1[1] - t0[1] == pytest.approx(2.0))


@pytest.mark.parametrize("transform", [
    T(),
    T().translate([1.0, -2.0, 3.0]).scale([0.3, 2.0, 1.1]),
    T().rotate([1.0, 1.0, 0.0], 30).scale([0.7, 0.5, 0.6]),     # rotate() does not normalise its axis
    T().translate([1e3, 0.0, -1e3]).rotate([0.2, 0.9, 0.4], 71).scale([1e-3, 2e-3, 5e-4]),
])
def test_cube_to_world_recovers_the_transform(transform):
    cube = mi.load_dict({"type": "cube", "to_world": transform})
    m = cube_to_world(cube)
    expected = to_matrix(transform)
    # Mitsuba stores the vertices in float32 world coordinates: the box is known
    # to a few ulps of its largest coordinate, and so is the recovered transform.
    tol = 4 * 2.0**-24 * (np.abs(expected[:3, :3]).sum(1).max() + np.abs(expected[:3, 3]).max())
    np.testing.assert_allclose(m[:3, :], expected[:3, :], atol=tol)


def test_cube_to_world_refuses_other_shapes():
    assert cube_to_world(mi.load_dict({"type": "sphere"})) is None


def test_step_opacity_has_no_cancellation():
    tau = np.logspace(-9, 2, 200)
    alpha = np.array(step_opacity(mi.Float(tau.astype(np.float32))))
    exact = -np.expm1(-tau.astype(np.float32).astype(np.float64))
    np.testing.assert_allclose(alpha, exact, rtol=2e-7)


def test_composite_steps_of_constant_medium_equal_closed_form():
    # n equal steps through constant σ and colour c: L = c(1 - e^{-σD}), T = e^{-σD}
    sigma, c, D, n = 1.7, 0.6, 1.3, 50
    L, Tr = mi.Float(0.0), mi.Float(1.0)
    for _ in range(n):
        L, Tr = composite_step(L, Tr, mi.Float(sigma), mi.Float(c), D / n)
    # 50 float32 products: each step's exp is good to about an ulp
    assert float(Tr[0]) == pytest.approx(np.exp(-sigma * D), rel=50 * 2.0**-23)
    assert float(L[0]) == pytest.approx(c * -np.expm1(-sigma * D), rel=50 * 2.0**-23)
