"""raymarch's projection and iso-surface modes against the exact float64 projections of
mitvol.reference (max, min and mean of the trilinear field over each chord, first
crossing of a level), skipping bit-identical in every mode, parameters without recompiles."""

import math

import mitsuba as mi
import numpy as np
import pytest

from mitvol import reference as R
from raytools import T, float32_rays, march, to_matrix
from conftest import new_kernels, traces_of

SHAPE = (17, 19, 23)                     # z, y, x: odd, not multiples of 8
BOX = T().translate([0.1, -0.05, 0.2]).rotate([0, 0, 1], 20).scale([0.9, 0.7, 0.8])


def blob(shape=SHAPE, empty_rim=True):
    """A smooth field with its maximum inside and (optionally) exact zeros near the
    faces, so that bricks there can be skipped."""
    axes = [(np.arange(n) + 0.5) / n * 2 - 1 for n in shape]
    z, y, x = np.meshgrid(*axes, indexing="ij")
    v = np.exp(-((x - 0.1) ** 2 / 0.2 + (y + 0.15) ** 2 / 0.3 + (z - 0.05) ** 2 / 0.25)) * 3.0 + 0.2 * x
    if empty_rim:
        v = np.where(np.maximum(np.abs(x), np.maximum(np.abs(y), np.abs(z))) > 0.7, 0.0, np.maximum(v, 0.0))
    return v.astype(np.float32)


def scene(integrator, data=None, box=BOX):
    data = blob() if data is None else data
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "box": {"type": "cube", "to_world": box, "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data[..., None]),
                                         "to_world": box @ T().translate([-1, -1, -1]).scale(2)}}}})


def rays(n=400, seed=3):
    rng = np.random.default_rng(seed)
    m = to_matrix(BOX)
    dirs = rng.normal(size=(n, 3))
    o = m[:3, 3] + 3.0 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    target = rng.uniform(-0.8, 0.8, (n, 3)) @ m[:3, :3].T + m[:3, 3]
    return float32_rays(o, target - o)


@pytest.mark.parametrize("mode, kind", [("mip", "max"), ("minip", "min"), ("average", "mean")])
def test_projections_against_the_exact_reference(mode, kind):
    data = blob(empty_rim=False)
    window = (-0.4, 3.5)
    step = 0.001 * 2 * 0.7 / 23                         # 1/1000 of the smallest voxel
    integrator = {"type": "raymarch", "mode": mode, "jitter": False, "step_size": step,
                  "window_min": window[0], "window_max": window[1], "aovs": "a:opacity"}
    sc = scene(integrator, data)
    o, d = rays()
    L, aovs = march(sc, o, d)
    value, hit = R.project(data, to_matrix(BOX), o, d, kind)
    want = np.clip((value - window[0]) / (window[1] - window[0]), 0, 1)
    entered = aovs[0] > 0.5
    assert hit.sum() > 300 and np.array_equal(entered, hit)
    err = np.abs(L[hit, 0] - want[hit])
    # MIP/MinIP are sampled: first order in the step where the extremum sits on a kink
    # of the trilinear field (a lattice plane), second order inside a cell; the mean is
    # the midpoint rule (second order) down to float32 accumulation (~5e-6 here)
    assert err.max() < 1e-5, err.max()


def test_projection_error_at_the_default_step_is_small():
    data = blob(empty_rim=False)
    sc = scene({"type": "raymarch", "mode": "mip", "jitter": False, "window_min": 0.0, "window_max": 4.0}, data)
    o, d = rays()
    L, _ = march(sc, o, d)
    value, hit = R.project(data, to_matrix(BOX), o, d, "max")
    err = np.abs(L[hit, 0] - np.clip(value[hit] / 4.0, 0, 1))
    # Measured 3.9e-3 max, 3.7e-4 mean at half a voxel (docs/modes.md)
    assert err.max() < 5e-3 and err.mean() < 5e-4, (err.max(), err.mean())


@pytest.mark.parametrize("mode", ["mip", "minip", "average", "attenuated_mip", "additive"])
@pytest.mark.parametrize("shape", [(17, 19, 23), (9, 33, 41)])
def test_skipping_is_bit_identical_in_every_mode(mode, shape):
    data = blob(shape)
    if mode == "minip":
        data = 4.0 - data                 # high at the rim: bricks at or above window_max
    window = (0.5, 3.0)
    images = []
    for skip in (False, True):
        sc = scene({"type": "raymarch", "mode": mode, "jitter": False, "skip_empty": skip,
                    "window_min": window[0], "window_max": window[1], "aovs": "a:opacity"}, data)
        o, d = rays(200)
        L, aovs = march(sc, o, d)
        images.append(np.concatenate([L, aovs[0][:, None]], axis=1))
        bricks = sc.integrator().modes.bricks
        assert (bricks is not None) == skip
        if skip:
            assert bricks.fraction < 1.0                      # some bricks are left out
    np.testing.assert_array_equal(images[0], images[1])
    assert images[0][:, 0].max() > 0.05 or mode == "additive"   # Mitsuba's media emit nothing
    assert images[0][:, 3].max() > 0.05


def test_attenuated_mip_without_attenuation_is_mip():
    o, d = rays(200)
    out = []
    for mode, a in (("mip", 0.05), ("attenuated_mip", 0.0), ("attenuated_mip", 0.5)):
        sc = scene({"type": "raymarch", "mode": mode, "jitter": False, "attenuation": a,
                    "window_min": 0.0, "window_max": 3.5})
        out.append(march(sc, o, d)[0][:, 0])
    np.testing.assert_array_equal(out[0], out[1])
    assert np.all(out[2] <= out[1] + 1e-7) and (out[2] < out[1] - 1e-3).any()


def test_additive_of_a_uniform_box_is_the_closed_form():
    from mitvol import classified_volume

    sigma, step = 0.2, 0.1
    tf = {"type": "piecewise", "colour": "0 1 0.5 0.2", "opacity": f"0 {sigma}, 1 {sigma}"}
    sc = mi.load_dict({"type": "scene",
                       "integrator": {"type": "raymarch", "mode": "additive", "jitter": False,
                                      "step_size": step, "aovs": "a:opacity"},
                       "box": classified_volume(np.full((3, 4, 5), 0.5, np.float32), tf, value_range=(0.0, 1.0))})
    n = 64
    o = np.stack([np.linspace(-0.9, 0.9, n), np.full(n, -3.0), np.linspace(-0.5, 0.5, n)], 1)
    d = np.tile([0.0, 1.0, 0.0], (n, 1))
    L, aovs = march(sc, o, d)
    # The chord of length 2 is 19 steps of float32(0.1) and the rest: Σα over them,
    # with α = 1 - e^{-σΔ}; colour c per sample, alpha min(Σα, 1)
    dt = float(np.float32(step))
    total = 19 * (1 - math.exp(-sigma * dt)) + (1 - math.exp(-sigma * (2.0 - 19 * dt)))
    np.testing.assert_allclose(aovs[0], total, rtol=2e-6)
    np.testing.assert_allclose(L, np.broadcast_to(total * np.array([1, 0.5, 0.2]), L.shape), rtol=2e-6)


def test_iso_surface_distance_against_the_exact_root():
    data = blob(empty_rim=False)
    level = 1.5
    sc = scene({"type": "raymarch", "mode": "iso", "iso_value": level, "jitter": False, "aovs": "d:depth"}, data)
    o, d = rays(600)
    L, aovs = march(sc, o, d)
    t_ref = R.first_crossing(data, to_matrix(BOX), o, d, level)
    hit = np.isfinite(t_ref)
    got = aovs[0]
    assert hit.sum() > 100
    found = got > 0
    # Rays that graze the surface between two samples can miss it (both samples on one side)
    assert found[hit].mean() > 0.97 and not found[~hit].any()
    rel = np.abs(got[hit & found] - t_ref[hit & found]) / t_ref[hit & found]
    assert rel.max() < 1e-5, rel.max()


def test_several_iso_surfaces_composite_every_crossing():
    data = blob(empty_rim=False)
    levels, opacities = (1.5, 0.8, 2.4), (0.5, 0.3, 0.6)
    props = {"type": "raymarch", "mode": "iso", "jitter": False, "aovs": "d:depth,a:opacity",
             "hide_emitters": True, "opacity_threshold": 1.0}
    for i, (level, opacity) in enumerate(zip(levels, opacities)):
        suffix = "" if i == 0 else f"_{i}"
        props[f"iso_value{suffix}"], props[f"iso_opacity{suffix}"] = level, opacity
    sc = scene(props, data)
    o, d = rays(600)
    _, aovs = march(sc, o, d)
    depth, alpha = aovs
    m = to_matrix(BOX)
    counts = [R.crossing_count(data, m, o, d, level) for level in levels]
    want_alpha = 1.0 - np.prod([(1.0 - a) ** n for a, n in zip(opacities, counts)], axis=0)
    first = np.min([R.first_crossing(data, m, o, d, level) for level in levels], axis=0)
    crossed = np.isfinite(first)
    assert crossed.sum() > 200
    # Every crossing found (a ray may miss a grazing one: both samples on one side)
    agree = np.abs(alpha - want_alpha) < 1e-5
    assert agree[crossed].mean() > 0.97 and np.all(alpha[~crossed] == 0.0)
    np.testing.assert_allclose(depth[crossed & agree], first[crossed & agree], rtol=1e-5)


def test_iso_surface_of_a_classified_sphere_has_the_right_silhouette():
    # implicit_sphere: value 1 inside radius r0, falling linearly to 0 at its support
    # radius r1 (``radius``, with ``falloff`` r1 - r0); the level 0.5 is the sphere of
    # radius (r0 + r1)/2.
    r0, r1 = 0.5, 0.7
    res = 48
    sc = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raymarch", "mode": "iso", "iso_value": 0.5, "jitter": False,
                       "hide_emitters": True},
        "sensor": {"type": "orthographic", "to_world": T().look_at([0, -3, 0], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "classified", "range_min": 0.0, "range_max": 1.0,
                             "volume": {"type": "implicit_sphere", "radius": r1, "falloff": r1 - r0}}},
        "sun": {"type": "directional", "direction": [0, 1, 0], "irradiance": 1.0}})
    image = np.array(mi.render(sc, spp=1))[..., 0]
    x = (np.arange(res) + 0.5) / res * 2 - 1
    X, Y = np.meshgrid(x, x)
    r = np.hypot(X, Y)
    radius = 0.5 * (r0 + r1)
    pixel = 2.0 / res
    assert np.all(image[r < radius - pixel] > 0.0) and np.all(image[r > radius + pixel] == 0.0)


@pytest.mark.parametrize("props, match", [
    ({"mode": "volumetric"}, 'mode = "volumetric" is invalid'),
    ({"mode": "iso"}, "needs iso_value"),
    ({"mode": "mip", "window_min": 2.0, "window_max": 1.0}, "window_min < window_max"),
    ({"mode": "iso", "iso_value": 0.5, "iso_opacity": 2.0}, "iso_opacity = 2.0 is invalid"),
    ({"mode": "attenuated_mip", "attenuation": -1.0}, "attenuation = -1.0 is invalid"),
])
def test_bad_mode_parameters_are_refused_by_name(props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "raymarch", **props})


def test_window_and_iso_edits_compile_nothing(kernel_history):
    for mode, key, values in (("mip", "integrator.window_max", (2.0, 2.5)), ("iso", "integrator.iso_value", (1.0, 1.2))):
        integrator = {"type": "raymarch", "mode": mode, "iso_value": 1.0, "jitter": False}
        sc = mi.load_dict({"type": "scene", "integrator": {**integrator, "id": "integrator"},
                           "sensor": {"type": "perspective", "to_world": T().look_at([0, -3, 0], [0, 0, 0], [0, 0, 1]),
                                      "film": {"type": "hdrfilm", "width": 16, "height": 16}},
                           "box": scene(integrator).shapes()[0]})
        params = mi.traverse(sc)
        images = []
        for i, value in enumerate(values):
            params[key] = value
            params.update()
            if i == 0:
                images.append(np.array(mi.render(sc, spp=1)))     # warm
                continue
            with kernel_history() as kernels:
                images.append(np.array(mi.render(sc, spp=1)))
            assert not new_kernels(kernels), mode
        assert not np.array_equal(images[0], images[1])


@pytest.mark.parametrize("mode", ["mip", "minip", "average", "attenuated_mip", "additive", "iso"])
def test_each_mode_traces_its_loop_once(mode, monkeypatch):
    """A mode's loop state is what it changes (its own sums, not the other modes'), and
    what it only reads stays out of it, so Dr.Jit records the loop once: the step's end
    is traced once per render (twice before, when Dr.Jit recorded the loop again to
    drop the variables that never change)."""
    import mitvol.integrators.modes as modes
    from blobscene import blob_data, blob_scene

    settings = {"iso_value": 0.5} if mode == "iso" else {}
    s = blob_scene(blob_data())
    integrator = mi.load_dict({"type": "raymarch", "mode": mode, "jitter": False, **settings})
    image = np.array(mi.render(s, integrator=integrator))
    calls = traces_of(monkeypatch, modes, "step_end")
    assert np.array_equal(np.array(mi.render(s, integrator=integrator)), image)
    assert len(calls) == 1
    assert np.any(image != image[0, 0])                  # the volume is in view
