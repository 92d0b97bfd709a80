"""Non-finite voxels (docs/volumes.md, "Non-finite voxels"): NaN and -inf read as the
volume's smallest finite value, +inf as its largest, once, where the data is loaded;
never a non-finite pixel, and skipping on and off agree."""

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitvol  # noqa: F401  (registers the plugins)
from mitvol.io.finite import finite_voxels
from mitvol.io.scene_dict import classified_volume
from raytools import T


def _scene(interior, skip=True, integrator="raymarch", res=24):
    integ = {"type": integrator}
    if integrator == "raymarch":
        integ.update(jitter=False, skip_empty=skip)
    return mi.load_dict({
        "type": "scene", "integrator": integ,
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at([2.6, 1.2, 1.9], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": interior},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}}})


def _heterogeneous(data):
    return {"type": "heterogeneous", "albedo": 0.0,
            "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(np.ascontiguousarray(data[..., None])),
                        "to_world": T().translate([-1, -1, -1]).scale(2)}}


def _grid(n=16, seed=0):
    return np.random.default_rng(seed).uniform(0.0, 1.5, (n, n, n)).astype(np.float32)


def _render(scene):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.array(mi.render(scene, seed=0))


def test_policy_on_arrays():
    v = np.array([2.0, np.nan, -np.inf, np.inf, 5.0, -1.0], np.float32)
    with pytest.warns(UserWarning, match=r"3 of 6 voxels are not finite \(1 NaN, 1 \+inf, 1 -inf\)"):
        out = finite_voxels(v, "test")
    np.testing.assert_array_equal(out, [2.0, -1.0, -1.0, 5.0, 5.0, -1.0])
    assert out.dtype == np.float32
    clean = np.arange(4.0)
    assert finite_voxels(clean, "test") is clean                       # no copy for clean data
    with pytest.raises(ValueError, match="all 2 voxels are NaN or infinite"):
        finite_voxels(np.array([np.nan, np.inf]), "test")


@pytest.mark.parametrize("seed", range(12))
def test_counts_equal_numpys_over_many_slabs(seed):
    # finite_counts works slab by slab (2**22 voxels) with a two-pass shortcut for clean
    # slabs: on grids of several slabs, bad voxels in some slabs only, float32 and float64
    # beyond float32's range, the counts and the finite range must be numpy's own
    from mitvol.io.finite import finite_counts

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 4)) * 257, 131, 127)          # 1-3 slabs and a bit
    dtype = (np.float32, np.float64)[seed % 2]
    v = rng.normal(0.0, 10.0, shape).astype(dtype)
    for bad in rng.choice([np.nan, np.inf, -np.inf, 1e39], size=int(rng.integers(0, 6))):
        with np.errstate(over="ignore"):                        # 1e39 in float32 is +inf
            v[tuple(rng.integers(0, n) for n in shape)] = bad
    if seed % 4 == 3:                                           # a whole slab bad
        v[:40] = np.nan
    with np.errstate(over="ignore"):
        as32 = v.astype(np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                          # and no numpy noise
        got = finite_counts(v, np.float32)
    finite = as32[np.isfinite(as32)]
    assert (got.size, got.nan, got.pos, got.neg) == (
        v.size, np.isnan(as32).sum(), (as32 == np.inf).sum(), (as32 == -np.inf).sum())
    assert (got.low, got.high) == (float(finite.min()), float(finite.max()))


@pytest.mark.parametrize("bad", [np.nan, -np.inf, np.inf])
@pytest.mark.parametrize("where", ["one", "edge"])
def test_heterogeneous_nonfinite_voxel(bad, where):
    data = _grid()
    index = (7, 8, 9) if where == "one" else (0, 15, 0)
    data[index] = bad
    clean = data.copy()
    clean[index] = np.nanmax(data[np.isfinite(data)]) if bad == np.inf else data[np.isfinite(data)].min()
    with pytest.warns(UserWarning, match="1 of 4096 voxels are not finite"):
        on = np.array(mi.render(_scene(_heterogeneous(data), skip=True), seed=0))
    off = _render(_scene(_heterogeneous(data), skip=False))
    want = _render(_scene(_heterogeneous(clean), skip=False))
    assert np.all(np.isfinite(on)) and np.all(np.isfinite(off))
    np.testing.assert_array_equal(on, off)
    np.testing.assert_array_equal(off, want)


def test_nan_does_not_erase_a_small_volume():
    # One NaN in a 16³ volume used to mark every brick empty: the volume vanished.
    data = np.full((16, 16, 16), 3.0, np.float32)
    data[8, 8, 8] = np.nan                        # in the footprint of all eight bricks
    image = _render(_scene(_heterogeneous(data)))
    assert image[12, 12, 0] < 0.05                                  # the box is dense


def test_raymarch_replaces_in_place_so_volpath_sees_the_same_field():
    data = _grid()
    data[3, 4, 5] = np.nan
    scene = _scene(_heterogeneous(data))
    _render(scene)
    key = [k for k in mi.traverse(scene).keys() if k.endswith("sigma_t.data")][0]
    assert np.all(np.isfinite(np.array(mi.traverse(scene)[key])))
    volpath = mi.load_dict({"type": "volpath", "max_depth": 2})
    image = np.array(mi.render(scene, integrator=volpath, spp=4, seed=0))
    assert np.all(np.isfinite(image))


@pytest.mark.parametrize("classification", ["post", "pre"])
def test_classified_plus_inf_keeps_the_volume(classification):
    # +inf with the default data range used to give u = 0 everywhere: a blank image.
    data = _grid()
    data[2, 2, 2] = np.inf
    clean = data.copy()
    clean[2, 2, 2] = data[np.isfinite(data)].max()
    tf = {"type": "piecewise", "colour": "0 1 0.5 0.2", "opacity": "0 0, 1 1"}
    images = []
    for d in (data, clean):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            images.append(_render(_scene(classified_volume(d, tf, scale=4.0,
                                                           classification=classification)["interior"])))
    got, want = images
    assert np.all(np.isfinite(got))
    np.testing.assert_array_equal(got, want)
    assert np.abs(got - [1.0, 0.8, 0.6]).max() > 0.3                # not blank


def test_classified_data_near_float_max_is_not_blank():
    data = _grid() * np.float32(2e38)
    tf = {"type": "piecewise", "colour": "0 1 0.5 0.2", "opacity": "0 0, 1 1"}
    image = _render(_scene(classified_volume(data, tf, scale=4.0)["interior"]))
    small = _render(_scene(classified_volume(_grid(), tf, scale=4.0)["interior"]))
    assert np.all(np.isfinite(image))
    np.testing.assert_allclose(image, small, atol=1e-5)


def test_classified_nan_voxels_and_update():
    data = _grid()
    tf = {"type": "piecewise", "colour": "0 1 0.5 0.2", "opacity": "0 0, 1 1"}
    scene = _scene(classified_volume(data, tf, scale=4.0)["interior"])
    params = mi.traverse(scene)
    key = "box.interior_medium.volume.data"
    dirty = data.copy()
    dirty[:, :, 3] = np.nan                                         # a slab of "no data"
    params[key] = mi.TensorXf(dirty[..., None])
    with pytest.warns(UserWarning, match="256 NaN"):
        params.update()
    assert np.all(np.isfinite(np.array(params[key])))
    assert np.all(np.isfinite(_render(scene)))


def test_gradients_stay_finite_with_nan_voxels():
    data = _grid(8)
    data[4, 4, 4] = np.nan
    tf = {"type": "piecewise", "colour": "0 1 0.5 0.2", "opacity": "0 0, 1 1"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(classified_volume(data, tf, scale=4.0)["interior"], res=8)
    params = mi.traverse(scene)
    key = "box.interior_medium.volume.data"
    dr.enable_grad(params[key])
    params.update()
    image = mi.render(scene, params, seed=0)
    dr.backward(dr.mean(image, axis=None))
    grad = np.array(dr.grad(params[key]))
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 0


def test_file_with_nan_voxels_loads_finite(tmp_path):
    data = _grid(9)
    data[1, 2, 3] = np.nan
    data[4, 4, 4] = np.inf
    path = tmp_path / "scan.npy"
    np.save(path, data)
    with pytest.warns(UserWarning, match=r"2 of 729 voxels are not finite \(1 NaN, 1 \+inf"):
        grid = mi.load_dict({"type": "datavolume", "filename": str(path)})
    values = np.array(mi.traverse(grid)["data"])[..., 0]
    assert np.all(np.isfinite(values))
    assert values[1, 2, 3] == data[np.isfinite(data)].min()
    assert values[4, 4, 4] == data[np.isfinite(data)].max()
    np.testing.assert_array_equal(values[np.isfinite(data)], data[np.isfinite(data)])
