"""integration = "segments": the transfer function integrated exactly within each step
(the value linear between the step's ends, split at the TF's breakpoints), against
the float64 reference, which integrates the exact trilinear field."""

import mitsuba as mi
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mitvol import classified_volume
from mitvol import reference as R
from raytools import T, float32_rays, march, to_matrix
from conftest import traces_of

BOX = T().translate([0.1, -0.05, 0.2]).rotate([0, 0, 1], 20).scale([0.9, 0.7, 0.8])
SHAPE = (21, 27, 23)
VOXEL = 2 * 0.7 / 27                       # the smallest voxel's extent
# A spike of half-width 0.03 in normalised intensity picks out a thin band
OPACITY = ([0.0, 0.47, 0.5, 0.53, 1.0], [0.2, 0.2, 25.0, 0.2, 0.2])
COLOUR = ([0.0, 0.5, 1.0], [[0.1, 0.3, 1.0], [1.0, 0.9, 0.3], [1.0, 0.2, 0.1]])


def field(kind):
    axes = [(np.arange(n) + 0.5) / n * 2 - 1 for n in SHAPE]
    z, y, x = np.meshgrid(*axes, indexing="ij")
    if kind == "linear":
        return (0.5 + 0.2 * x - 0.15 * y + 0.1 * z).astype(np.float32)
    return (0.5 + 0.35 * np.sin(2.1 * x + 0.7) * np.cos(1.7 * y - 0.3) * np.cos(1.3 * z + 0.2)).astype(np.float32)


def tf_dict(opacity=OPACITY, colour=COLOUR):
    return {"type": "piecewise",
            "colour": ", ".join(f"{a} {' '.join(map(str, b))}" for a, b in zip(*colour)),
            "opacity": ", ".join(f"{a} {b}" for a, b in zip(*opacity))}


def rays(n=400):
    rng = np.random.default_rng(3)
    m = to_matrix(BOX)
    dirs = rng.normal(size=(n, 3))
    o = m[:3, 3] + 3 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    return float32_rays(o, rng.uniform(-0.8, 0.8, (n, 3)) @ m[:3, :3].T + m[:3, 3] - o)


def errors(data, integration, frac, opacity=OPACITY, colour=COLOUR):
    o, d = rays()
    ref = R.integrate(R.ClassifiedMedium(data, to_matrix(BOX), R.TransferFunction(*opacity, *colour),
                                         data_range=(0, 1)), o, d, background=1.0)
    sc = mi.load_dict({"type": "scene",
                       "integrator": {"type": "raymarch", "jitter": False, "opacity_threshold": 1.0,
                                      "step_size": frac * VOXEL, "integration": integration},
                       "box": classified_volume(data, tf_dict(opacity, colour), to_world=BOX, value_range=(0, 1)),
                       "env": {"type": "constant", "radiance": 1.0}})
    L, _ = march(sc, o, d)
    assert np.all(np.isfinite(L))
    return np.abs(L - ref.L).max(axis=1)


def test_a_field_linear_along_the_rays_is_integrated_exactly_away_from_the_faces():
    # Trilinear interpolation of a linear field is that field, except within half a
    # voxel of the faces (where the lookup clamps): there the value has a kink the
    # linear model of a step misses. Every other ray is exact to float32.
    seg = errors(field("linear"), "segments", 0.5)
    mid = errors(field("linear"), "midpoint", 0.5)
    assert np.median(seg) < 1e-5 < np.median(mid) / 10            # measured 3.1e-6 against 1.1e-4
    assert np.mean(seg < 1e-4) > 0.85 > 0.6 > np.mean(mid < 1e-4)    # measured 91 % against 49 %


@pytest.mark.parametrize("frac", [0.5, 0.25, 0.125])
def test_a_spike_transfer_function_is_more_accurate_than_the_midpoint_rule(frac):
    seg = errors(field("smooth"), "segments", frac)
    mid = errors(field("smooth"), "midpoint", frac)
    assert seg.max() < 0.7 * mid.max(), (seg.max(), mid.max())
    assert np.median(seg) < 0.5 * np.median(mid)


def test_convergence_order_of_the_linear_value_model():
    # Measured 1.6 (the midpoint rule: 2.1): the linear model of the value within a
    # step is second order inside a cell, but misses the kinks of the trilinear field
    # (docs/raymarch.md, "Exact segment integration")
    e = [errors(field("smooth"), "segments", f).max() for f in (0.25, 0.125, 0.0625)]
    order = np.log2(e[0] / e[2]) / 2
    assert order > 1.5, (e, order)


def test_a_field_flat_at_a_breakpoint():
    # Air in a CT scan: exact zeros over whole regions, and the transfer function's first
    # point at 0. A step there has both ends at the breakpoint; it once counted -1
    # breakpoints crossed (unsigned: four billion) and read the table out of bounds,
    # giving errors of 0.16 or non-finite pixels, a different image in every process.
    data = np.clip(field("smooth") - 0.4, 0.0, 1.0).astype(np.float32)
    assert np.mean(data == 0.0) > 0.1                 # 13 % of the voxels
    seg = errors(data, "segments", 0.5)
    assert seg.max() < 1e-4                     # measured 1.8e-5 (the midpoint rule: 2.0e-5)
    assert np.array_equal(seg, errors(data, "segments", 0.5))


def test_a_step_transfer_function_and_many_points():
    # Two control points at one intensity (a jump): 3.3x lower max error than the
    # midpoint rule (1.1e-2 against 3.7e-2). 30 smooth points: finite, and within 2x
    # of the midpoint rule, which wins there (2.4e-4 against 1.3e-4): with a smooth TF
    # the value model's error dominates
    step = ([0.0, 0.5, 0.5, 1.0], [0.1, 0.1, 6.0, 6.0])
    seg = errors(field("smooth"), "segments", 0.5, opacity=step)
    mid = errors(field("smooth"), "midpoint", 0.5, opacity=step)
    assert seg.max() < 0.5 * mid.max()
    many_x = np.linspace(0, 1, 30)
    many = (many_x.tolist(), (2.0 + 1.5 * np.sin(9 * many_x)).tolist())
    seg = errors(field("smooth"), "segments", 0.5, opacity=many)
    mid = errors(field("smooth"), "midpoint", 0.5, opacity=many)
    assert seg.max() < 2.5 * mid.max()


def test_refusals():
    data = field("smooth")
    with pytest.raises(Exception, match='integration = "simpson" is invalid'):
        mi.load_dict({"type": "raymarch", "integration": "simpson"})
    with pytest.raises(Exception, match='integrates mode = "composite"'):
        mi.load_dict({"type": "raymarch", "integration": "segments", "mode": "mip"})
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "integration": "segments"},
                       "box": classified_volume(data, tf_dict(), classification="pre")})
    with pytest.raises(Exception, match='needs classification = "post"'):
        sc.integrator().prepare_scene(sc)


def test_gradients_of_the_segment_rule_are_refused_by_name():
    # Not differentiable yet (docs/inverse.md): a gradient render says so instead of
    # returning zeros
    import drjit as dr
    sc = mi.load_dict({"type": "scene",
                       "integrator": {"type": "raymarch", "jitter": False, "integration": "segments"},
                       "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
                                  "to_world": T().look_at([0, -3, 0], [0, 0, 0], [0, 0, 1])},
                       "box": classified_volume(field("smooth"), tf_dict(), to_world=BOX, value_range=(0, 1)),
                       "env": {"type": "constant", "radiance": 1.0}})
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("opacity_values"))
    dr.enable_grad(params[key])
    params.update()
    image = mi.render(sc, params, spp=1)
    with pytest.raises(Exception) as refused:
        dr.backward(dr.mean(image))
    cause = refused.value
    while cause.__cause__ is not None:
        cause = cause.__cause__
    assert 'integration = "segments" is not differentiable' in str(cause)


def test_the_loop_is_traced_once_per_render(monkeypatch):
    """What the loop only reads stays out of its state, so Dr.Jit records it once: the
    step's end is traced once per render (twice before: Dr.Jit recorded the loop again
    to drop the 44 of its 57 variables that never change)."""
    import mitvol.integrators.segment_integration as segment_integration
    from blobscene import blob_data, blob_scene

    scene = blob_scene(blob_data(), integrator={"integration": "segments"})
    image = np.array(mi.render(scene))
    calls = traces_of(monkeypatch, segment_integration, "step_end")
    assert np.array_equal(np.array(mi.render(scene)), image)
    assert len(calls) == 1


def _crossings(positions, lo, hi):
    """``crossed_breakpoints`` in numpy: the indices of the positions strictly inside (lo, hi)."""
    return [i for i, b in enumerate(positions) if lo < b < hi]


# Breakpoints on a coarse float32 lattice, and step ends drawn from the same lattice or from
# the breakpoints themselves, so that ends fall exactly on breakpoints (flat steps included)
_grid = st.integers(0, 16).map(lambda k: float(np.float32(k / 16)))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(positions=st.lists(_grid, min_size=1, max_size=9).map(sorted), a=st.data())
@example(positions=[0.0, 0.25, 1.0], a=None)
def test_crossed_breakpoints_are_those_strictly_between_the_ends(positions, a):
    from mitvol.integrators.segment_integration import crossed_breakpoints

    if a is None:                                  # the flat step on a breakpoint that once wrapped round
        ends = [(0.0, 0.0), (0.25, 0.25), (0.0, 1.0)]
    else:
        end = st.one_of(_grid, st.sampled_from(positions))
        ends = a.draw(st.lists(st.tuples(end, end), min_size=1, max_size=16))
    lo = [min(e) for e in ends]
    hi = [max(e) for e in ends]
    first, count = crossed_breakpoints(mi.Float(positions), len(positions), mi.Float(lo), mi.Float(hi))
    first, count = np.array(first), np.array(count)
    for k in range(len(ends)):
        expected = _crossings(positions, lo[k], hi[k])
        assert count[k] <= len(positions), (positions, lo[k], hi[k], count[k])
        assert list(range(first[k], first[k] + count[k])) == expected, (positions, lo[k], hi[k])
