"""Empty-space skipping: the brick reduction against brute force, and images with
and without skipping equal to float32 round-off."""

import mitsuba as mi
import numpy as np
import pytest

from mitvol.skipping import dilated_brick_reduce
from raytools import T


def test_dilated_brick_reduce_matches_brute_force():
    rng = np.random.default_rng(0)
    data = rng.uniform(size=(21, 17, 12))
    for brick in (3, 4, 8):
        for reduce, pick in ((np.maximum, np.max), (np.minimum, np.min)):
            got = dilated_brick_reduce(data, brick, reduce)
            nb = [-(-n // brick) for n in data.shape]
            want = np.empty(nb)
            for idx in np.ndindex(*nb):
                # voxels [b·brick - 1, (b + 1)·brick] reach into brick b under trilinear lookups
                sl = tuple(slice(max(b * brick - 1, 0), min((b + 1) * brick + 1, n))
                           for b, n in zip(idx, data.shape))
                want[idx] = pick(data[sl])
            np.testing.assert_array_equal(got, want)


def _sparse_grid(n, seed, kind):
    rng = np.random.default_rng(seed)
    x = (np.arange(n) + 0.5) / n * 2 - 1
    Z, Y, X = np.meshgrid(x, x, x, indexing="ij")
    if kind == "blobs":
        d = np.zeros((n, n, n))
        for c in rng.uniform(-0.6, 0.6, (5, 3)):
            r2 = ((np.stack([X, Y, Z], -1) - c) ** 2).sum(-1)
            d += np.where(r2 < 0.15**2, 30 * (1 - r2 / 0.15**2), 0)
    elif kind == "sheet":                  # one voxel thick, tilted: thin features across bricks
        d = np.where(np.abs(X + 0.3 * Y - 0.1 * Z) < 1.0 / n, 60.0, 0.0)
    else:                                  # isolated single voxels
        d = np.zeros((n, n, n))
        d[tuple(rng.integers(0, n, (3, 12)))] = 200.0
    return d.astype(np.float32)


@pytest.mark.parametrize("kind", ["blobs", "sheet", "voxels"])
@pytest.mark.parametrize("jitter", [False, True])
def test_skipping_does_not_change_the_image(kind, jitter):
    grid = mi.VolumeGrid(_sparse_grid(40, 1, kind)[..., None])
    axis = np.array([0.2, 1.0, 0.3]) / np.linalg.norm([0.2, 1.0, 0.3])   # gridvolume needs a unit axis
    box = T().rotate(axis.tolist(), 25).scale([0.9, 0.6, 0.8])
    images = []
    for skip in (False, True):
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "raymarch", "jitter": jitter, "skip_empty": skip, "aovs": "n:steps"},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at([2.5, 1.5, 2.0], [0, 0, 0], [0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 48, "height": 48},
                       "sampler": {"type": "independent", "sample_count": 2}},
            "box": {"type": "cube", "to_world": box, "bsdf": {"type": "null"},
                    "interior": {"type": "heterogeneous", "albedo": 0.0,
                                 "sigma_t": {"type": "gridvolume", "grid": grid,
                                             "to_world": box @ T().translate([-1, -1, -1]).scale(2)}}},
            "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.7, 0.4]}}})
        images.append(np.array(mi.render(scene, seed=5)))
        assert (scene.integrator()._volumes[0].bricks is not None) == skip
    off, on = images
    assert off[..., :3].min() < 0.9                       # the volume is visible
    np.testing.assert_allclose(on[..., :3], off[..., :3], rtol=0, atol=2e-6)
    assert on[..., 3].sum() < 0.5 * off[..., 3].sum()     # and far fewer steps were taken


def test_grid_not_filling_its_box_is_not_skipped():
    # The grid occupies only half the cube: its bricks cannot be placed, so no skipping.
    grid = mi.VolumeGrid(np.random.default_rng(2).uniform(0, 1, (4, 4, 4, 1)).astype(np.float32))
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch"},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "sigma_t": {"type": "gridvolume", "grid": grid,
                             "to_world": T().translate([-1, -1, -1])}}}})
    scene.integrator().prepare_scene(scene)
    assert scene.integrator()._volumes[0].bricks is None


def test_grid_turned_inside_its_cube_is_not_skipped():
    # Same bounds as the cube, but the grid's axes are turned 90° about z: the bricks of
    # the data are not the bricks of the box, so skipping must stay off.
    data = np.zeros((8, 8, 8, 1), np.float32)
    data[2, 1, 6] = 5.0
    grid = mi.VolumeGrid(data)
    turned = T().rotate([0, 0, 1], 90) @ T().translate([-1, -1, -1]).scale(2)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch"},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "gridvolume", "grid": grid, "to_world": turned}}}})
    scene.integrator().prepare_scene(scene)
    assert scene.integrator()._volumes[0].bricks is None


def test_brick_ranges_of_a_large_grid_show_a_bar_on_a_terminal(monkeypatch):
    import mitvol.transfer as transfer
    from conftest import fake_terminal
    from mitvol.io import progress
    from mitvol.io.scene_dict import classified_volume

    data = np.random.default_rng(5).uniform(size=(19, 11, 13))
    medium = mi.load_dict(classified_volume(data, transfer.ThreeColour())).interior_medium()
    monkeypatch.setattr(progress, "PROGRESS_BYTES", 2 * data.size * 4)     # the two passes, float32
    terminal = fake_terminal(monkeypatch)
    lo, hi = medium.intensity_ranges()
    assert "empty-space bricks" in terminal.text
    # and the ranges are the footprints' own (brick (1, 0, 1): voxels 7..16, 0..8, 7..12)
    v = data.astype(np.float32)
    assert lo[1, 0, 1] == v[7:17, 0:9, 7:13].min() and hi[1, 0, 1] == v[7:17, 0:9, 7:13].max()
