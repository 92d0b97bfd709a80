"""mitvol.volumes.placed.PlacedGrid: a grid whose placement is opaque looks up what
Mitsuba's gridvolume looks up at the same place, and grids of one shape at other places
(or of other shapes) launch the kernel the first one launched."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitvol  # noqa: F401  (sets the variant, registers the plugins)
from conftest import new_kernels
from mitvol.volumes.placed import PlacedGrid


def _placement(rng):
    """A random affine placement of the unit cube: rotated, sheared, off the origin."""
    m = np.eye(4)
    m[:3, :3] = rng.normal(size=(3, 3)) * 0.4 + np.diag([0.9, 0.7, 1.1])
    m[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return m


def _eval(volume, points):
    it = dr.zeros(mi.Interaction3f, len(points))
    it.p = mi.Point3f(*[mi.Float(np.ascontiguousarray(points[:, i], np.float32)) for i in range(3)])
    return np.array(volume.eval_1(it), np.float64)


@pytest.mark.parametrize("shape", [(1, 1, 1), (7, 5, 3), (13, 1, 11)])
def test_it_looks_up_what_gridvolume_looks_up(shape):
    rng = np.random.default_rng(sum(shape))
    data = rng.uniform(-2.0, 3.0, shape + (1,)).astype(np.float32)
    to_world = _placement(rng)
    grid = mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(data),
                         "to_world": mi.ScalarTransform4f(to_world.astype(np.float32))})
    placed = PlacedGrid(mi.TensorXf(data), to_world)
    # points in and around the box (beyond it both clamp to the edge voxels)
    unit = rng.uniform(-0.2, 1.2, (500, 3))
    points = unit @ to_world[:3, :3].T + to_world[:3, 3]
    np.testing.assert_allclose(_eval(placed, points), _eval(grid, points), rtol=0, atol=2e-5)
    assert tuple(placed.resolution()) == shape[::-1] and placed.channel_count() == 1
    bbox = placed.bbox()
    np.testing.assert_allclose(np.array(bbox.min), np.array(grid.bbox().min), atol=1e-6)
    np.testing.assert_allclose(np.array(bbox.max), np.array(grid.bbox().max), atol=1e-6)


def test_other_places_and_shapes_launch_the_first_kernel():
    rng = np.random.default_rng(5)
    points = rng.uniform(-1, 1, (64, 3))
    kernels = []
    for shape in [(6, 5, 4), (6, 5, 4), (3, 9, 2)]:
        placed = PlacedGrid(mi.TensorXf(rng.uniform(0, 1, shape + (1,)).astype(np.float32)), _placement(rng))
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            _eval(placed, points)
            kernels.append(len(new_kernels(dr.kernel_history())))
    assert kernels[1] == kernels[2] == 0, kernels


def test_bad_input_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"^placed grid: data has shape \(4, 4, 4\): expected \(z, y, x, 1\)$"):
        PlacedGrid(mi.TensorXf(np.zeros((4, 4, 4), np.float32)), np.eye(4))
    with pytest.raises(ValueError, match=r"^placed grid: to_world = .* is invalid: expected an invertible"):
        PlacedGrid(mi.TensorXf(np.zeros((4, 4, 4, 1), np.float32)), np.diag([1.0, 0.0, 1.0, 1.0]))
