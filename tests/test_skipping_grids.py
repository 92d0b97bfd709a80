"""Empty-space skipping on the grid sizes users bring: every size, not multiples of 8.

Skipping must not change a single bit of the image. Bricks are cut in voxels
(brick ``b`` spans voxels ``[8b, 8b + 8)``, the last one partial), so a grid of
57, 61, 178, 197, 233 or 189 voxels along an axis must skip exactly as one of 64.
"""

import mitsuba as mi
import numpy as np
import pytest

from mitvol.skipping import BRICK_SIZE, BrickGrid, dilated_brick_reduce
from mitvol.io.scene_dict import classified_volume
from raytools import T


def shell(shape, radius=0.7, width=0.04):
    """A thin spherical shell through the grid (z, y, x): occupied bricks everywhere
    around empty ones, so a misplaced brick cuts into it."""
    axes = [(np.arange(n) + 0.5) / n * 2 - 1 for n in shape]
    Z, Y, X = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt(X**2 + Y**2 + Z**2)
    return np.where(np.abs(r - radius) < width, 40.0, 0.0).astype(np.float32)


def _scene(interior, box, skip, res=40):
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raymarch", "jitter": False, "skip_empty": skip},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at([2.4, 1.7, 2.1], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}},   # one sample, one pixel: no scatter order
                   "sampler": {"type": "independent", "sample_count": 1}},
        "box": {"type": "cube", "to_world": box, "bsdf": {"type": "null"}, "interior": interior},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}}})


def _heterogeneous(data, box):
    return {"type": "heterogeneous", "albedo": 0.0,
            "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data[..., None]),
                        "to_world": box @ T().translate([-1, -1, -1]).scale(2)}}


def _pair(make_scene):
    images = []
    for skip in (False, True):
        scene = make_scene(skip)
        images.append(np.array(mi.render(scene, seed=3)))
        assert (scene.integrator()._volumes[0].bricks is not None) == skip
    return images


AXIS = (np.array([0.26, 0.93, 0.26]) / np.linalg.norm([0.26, 0.93, 0.26])).tolist()   # gridvolume needs a unit axis
BOX = T().rotate(AXIS, 25).scale([0.9, 0.6, 0.8])


@pytest.mark.parametrize("shape", [(57, 57, 57), (61, 61, 61), (23, 41, 9), (1, 17, 33), (3, 1, 2), (1, 1, 1)])
def test_heterogeneous_skipping_is_bit_identical_on_any_grid(shape):
    data = shell(shape) if min(shape) > 4 else np.random.default_rng(1).uniform(0, 5, shape).astype(np.float32)
    off, on = _pair(lambda skip: _scene(_heterogeneous(data, BOX), BOX, skip))
    assert off[..., :3].min() < 0.9                        # the volume is visible
    np.testing.assert_array_equal(on, off)


@pytest.mark.parametrize("classification", ["post", "pre"])
@pytest.mark.parametrize("shape", [(59, 53, 61), (178, 32, 47)])
def test_classified_skipping_is_bit_identical_on_any_grid(shape, classification):
    data = shell(shape)
    tf = {"type": "piecewise", "colour": "0 1 1 1", "opacity": "0 0, 0.5 0, 1 1"}
    volume = classified_volume(data, tf, to_world=BOX, scale=20.0, classification=classification)
    off, on = _pair(lambda skip: _scene(volume["interior"], BOX, skip))
    assert off[..., :3].min() < 0.9
    np.testing.assert_array_equal(on, off)


def test_teapot_sized_grid_skips_exactly():
    # The original renderer's teapot: 256 × 256 × 178 voxels (x, y, z).
    data = shell((178, 256, 256), width=0.02)
    box = T().scale([1.0, 1.0, 178 / 256])
    off, on = _pair(lambda skip: _scene(_heterogeneous(data, box), box, skip, res=32))
    assert off[..., :3].min() < 0.9
    np.testing.assert_array_equal(on, off)


@pytest.mark.parametrize("n", [1, 2, 7, 8, 9, 15, 17, 57, 61, 197])
def test_a_brick_holds_every_voxel_its_points_blend(n):
    # Brick coordinates against the trilinear footprint, along one axis, in float64:
    # a point at voxel coordinate x blends voxels ⌊x − ½⌋ and ⌊x − ½⌋ + 1 (clamped);
    # both must lie in the footprint [8b − 1, 8b + 8] that dilated_brick_reduce gives b.
    grid = BrickGrid(np.ones((1, 1, -(-n // BRICK_SIZE)), bool), (1, 1, n))
    x_local = np.linspace(-1, 1, 20001)
    brick = np.array(grid.brick_of(mi.Vector3f(x_local, 0.0, 0.0)).x)
    x = (x_local + 1) * 0.5 * n
    lo = np.clip(np.floor(x - 0.5), 0, n - 1)
    hi = np.clip(np.floor(x - 0.5) + 1, 0, n - 1)
    assert np.all(lo >= np.clip(BRICK_SIZE * brick - 1, 0, n - 1))
    assert np.all(hi <= np.clip(BRICK_SIZE * brick + BRICK_SIZE, 0, n - 1))


def test_brick_grid_refuses_occupancy_of_another_grid():
    occupied = dilated_brick_reduce(np.ones((9, 9, 9)), BRICK_SIZE) > 0
    with pytest.raises(ValueError, match="expected"):
        BrickGrid(occupied, (30, 9, 9))


def test_shipped_mri_skips_exactly():
    # The shipped MRI (197 × 233 × 189): brick-shaped patches of up to 0.29 before the fix.
    images = []
    for skip in ("false", "true"):
        scene = mi.load_file("scenes/mni152.xml", res=64)
        scene.integrator().skip_empty = skip == "true"   # structural: read when the scene is prepared
        images.append(np.array(mi.render(scene, seed=0)))
        assert (scene.integrator()._volumes[0].bricks is not None) == (skip == "true")
    off, on = images
    assert off.max() > 0.1                                 # the head is there
    np.testing.assert_array_equal(on, off)


@pytest.mark.parametrize("shape", [(1, 1, 1), (9, 1, 17), (8, 16, 24), (7, 8, 9)])
def test_dilated_reduce_on_awkward_shapes(shape):
    data = np.random.default_rng(2).uniform(size=shape)
    for reduce, pick in ((np.maximum, np.max), (np.minimum, np.min)):
        got = dilated_brick_reduce(data, BRICK_SIZE, reduce)
        want = np.empty([-(-n // BRICK_SIZE) for n in shape])
        for idx in np.ndindex(*want.shape):
            sl = tuple(slice(max(b * BRICK_SIZE - 1, 0), min((b + 1) * BRICK_SIZE + 1, n)) for b, n in zip(idx, shape))
            want[idx] = pick(data[sl])
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("offset, size", [(300.0, 1.0), (1000.0, 1.0), (1000.0, 1000.0)])
def test_a_box_far_from_the_origin_keeps_its_skipping(offset, size):
    # The check that the grid fills its box allowed 1e-4 of the data's size, which
    # float32 lookups at coordinates near 1000 exceed: skipping switched off there
    # (right images, slower). It now allows the few ulps the lookup's position may move.
    box = T().translate([offset, -0.5 * offset, 0.25 * offset]).rotate(AXIS, 25).scale(size)
    data = shell((23, 19, 17))
    images = []
    for skip in (False, True):
        sc = mi.load_dict({
            "type": "scene", "integrator": {"type": "raymarch", "jitter": False, "skip_empty": skip},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at((np.array([offset, -0.5 * offset, 0.25 * offset])
                                                + size * np.array([2.4, 1.7, 2.1])).tolist(),
                                               [offset, -0.5 * offset, 0.25 * offset], [0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}}},
            "box": {"type": "cube", "to_world": box, "bsdf": {"type": "null"}, "interior": _heterogeneous(data / size, box)},
            "env": {"type": "constant", "radiance": 1.0}})
        images.append(np.array(mi.render(sc, seed=0)))
        assert (sc.integrator()._volumes[0].bricks is not None) == skip
    np.testing.assert_array_equal(images[0], images[1])
    assert images[0].min() < 0.9
