"""``raymarch`` images: perspective against Mitsuba's geometry, agreement with
``volpath``, hard cases, bad input, recompilation, the shipped scenes."""

import glob
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from raytools import T, interior_pixels
from conftest import new_kernels

SCENES = os.path.join(os.path.dirname(__file__), "..", "scenes")


def _camera(res=48, origin=(2.2, 1.8, 2.6), target=(0, 0, 0), fov=35, spp=1, kind="perspective", near_clip=1e-2):
    sensor = {"type": kind, "to_world": T().look_at(origin, target, [0, 0, 1]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": spp}}
    if kind == "perspective":
        sensor["fov"] = fov
        sensor["near_clip"] = near_clip
    return sensor


def _scene(medium, to_world=T(), sensor=None, integrator=None):
    return mi.load_dict({
        "type": "scene", "integrator": integrator or {"type": "raymarch", "jitter": False},
        "sensor": sensor or _camera(),
        "box": {"type": "cube", "to_world": to_world, "bsdf": {"type": "null"}, "interior": medium},
        "env": {"type": "constant"}})


def test_perspective_footprint_matches_mitsubas_geometry():
    to_world = T().translate([0.1, -0.2, 0.05]).rotate([0.3, 1.0, 0.2], 40).scale([0.9, 0.35, 0.6])
    scene = _scene({"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0}, to_world,
                   sensor=_camera(res=96, spp=1),
                   integrator={"type": "raymarch", "jitter": False, "aovs": "d:depth"})
    ours = np.array(mi.render(scene))[..., 3] > 0
    theirs = np.array(mi.render(scene, integrator=mi.load_dict(
        {"type": "aov", "aovs": "i:shape_index,d:depth"})))[..., 1] > 0
    keep = interior_pixels(theirs)
    assert theirs.sum() > 1000                       # the box covers a good part of the image
    assert np.array_equal(ours[keep], theirs[keep])
    assert (ours != theirs).sum() <= (~keep).sum()


def test_entry_and_exit_aovs_lie_on_the_box():
    to_world = T().rotate([1, 1, 0], 30).scale([0.7, 0.5, 0.6])
    scene = _scene({"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}, to_world,
                   integrator={"type": "raymarch", "jitter": False,
                               "aovs": "d:depth,en:entry,ex:exit,a:opacity"})
    img = np.array(mi.render(scene))
    hit = img[..., 3] > 0
    inv = np.linalg.inv(np.array(to_world.matrix))
    for ch in (slice(4, 7), slice(7, 10)):
        p = img[hit][:, ch]
        local = p @ inv[:3, :3].T + inv[:3, 3]
        # On the surface: the largest local coordinate is ±1.
        np.testing.assert_allclose(np.abs(local).max(axis=1), 1.0, atol=1e-4)
    # Opacity AOV is 1 - T, and T is what the colour shows in front of a white background.
    np.testing.assert_allclose(img[..., 10], 1.0 - img[..., 0], atol=1e-6)


def test_agrees_with_volpath_within_monte_carlo_error():
    scene = mi.load_file(os.path.join(SCENES, "heterogeneous_box.xml"), res="32", spp="1")
    # Many samples for raymarch too: its pixel value averages T over the pixel's area,
    # whose own sampling noise must stay far below volpath's.
    ours = np.array(mi.render(scene, integrator=mi.load_dict({"type": "raymarch", "jitter": False}),
                              spp=1024))
    n = 2048
    ref = np.array(mi.render(scene, integrator=mi.load_dict({"type": "volpath", "max_depth": 1000}),
                             spp=n, seed=3))
    # volpath's albedo-0 estimate per sample is the background or 0 (absorbed): a
    # Bernoulli variable with p = T (also over the pixel's area), so the variance of
    # its n-sample mean is T(1 - T)/n in units of the background. All channels
    # share the one Bernoulli draw: test the red one, where 0 < T < 1.
    t_ours, t_ref = ours[..., 0] / 1.0, ref[..., 0] / 1.0
    seen = (t_ours > 0.02) & (t_ours < 0.98)
    z = (t_ref - t_ours)[seen] / np.sqrt(t_ours * (1 - t_ours) / n)[seen]
    k = z.size
    chi2 = float((z**2).sum())
    assert k > 100
    assert abs(z.mean()) < 4.0 / np.sqrt(k), z.mean()         # no bias beyond 4 standard errors
    assert abs(chi2 - k) < 5.0 * np.sqrt(2 * k), (chi2, k)    # the spread is the Monte Carlo noise
    # Pixels the volume does not cover are the background in both.
    np.testing.assert_allclose(ref[..., 0][t_ours == 1.0], 1.0)


HARD = {
    "axis_x": dict(sensor=_camera(kind="orthographic", origin=(5, 0, 0))),
    "axis_y": dict(sensor=_camera(kind="orthographic", origin=(0, 5, 0))),
    "axis_z": dict(sensor={**_camera(kind="orthographic"),
                           "to_world": T().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])}),
    "inside": dict(sensor=_camera(origin=(0.2, 0.1, 0.3), target=(1, 1, 0), fov=90)),
    "edge_on": dict(to_world=T().rotate([0, 0, 1], 45), sensor=_camera(kind="orthographic", origin=(5, 5, 0))),
    "sigma_0": dict(sigma=0.0),
    "sigma_1e6": dict(sigma=1e6),
    "tiny_far": dict(sigma=2e3, to_world=T().translate([1e3, -1e3, 5e2]).scale(1e-3),
                     sensor=_camera(origin=(1e3 + 3e-3, -1e3 + 2e-3, 5e2 + 2.5e-3), target=(1e3, -1e3, 5e2),
                                    near_clip=1e-5)),
    "huge_far": dict(sigma=2e-3, to_world=T().translate([1e3, 2e3, -1e3]).scale(1e3),
                     sensor=_camera(origin=(1e3 + 2.5e3, 2e3 + 2e3, -1e3 + 3e3), target=(1e3, 2e3, -1e3))),
    "single_voxel": dict(grid=(1, 7, 5)),
}


@pytest.mark.parametrize("case", HARD)
def test_hard_cases_give_finite_pixels_and_valid_opacity(case):
    c = HARD[case]
    if "grid" in c:
        data = np.random.default_rng(0).uniform(0, 3, c["grid"] + (1,)).astype(np.float32)
        medium = {"type": "heterogeneous", "albedo": 0.0,
                  "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data),
                              "to_world": T().translate([-1, -1, -1]).scale(2)}}
    else:
        medium = {"type": "homogeneous", "sigma_t": c.get("sigma", 2.0), "albedo": 0.0}
    scene = _scene(medium, c.get("to_world", T()), c.get("sensor"),
                   {"type": "raymarch", "aovs": "a:opacity,d:depth"})
    img = np.array(mi.render(scene))
    assert np.isfinite(img).all()
    a = img[..., 3]
    assert a.min() >= 0.0 and a.max() <= 1.0
    np.testing.assert_allclose(img[..., 0], 1.0 - a, atol=1e-6)     # white background
    if case != "sigma_0":
        assert a.max() > 0.1                       # the volume is seen
    if case == "sigma_0":
        assert np.all(img[..., :3] == 1.0)
    if case == "sigma_1e6":
        # Saturated without overflow: opaque wherever the pixel lies inside the footprint.
        assert np.all(a[(a > 0) & interior_pixels(a > 0)] == 1.0)


@pytest.mark.parametrize("props, message", [
    ({"step_size": 0.0}, "step_size = 0.0"),
    ({"step_size": -0.1}, "step_size = -0.1"),
    ({"opacity_threshold": 0.0}, "opacity_threshold = 0.0"),
    ({"opacity_threshold": 1.5}, "opacity_threshold = 1.5"),
    ({"aovs": "x:colour"}, 'aovs entry "x:colour"'),
])
def test_bad_parameters_are_refused_by_name(props, message):
    with pytest.raises(Exception, match=message):
        mi.load_dict({"type": "raymarch", **props})


def test_bad_parameter_updates_are_refused_by_name():
    scene = _scene({"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0})
    params = mi.traverse(scene)
    params["integrator.step_size"] = -1.0
    with pytest.raises(ValueError, match=r"step_size = -1\.0"):
        params.update()


def test_scene_without_volume_is_refused():
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch"}, "sensor": _camera(res=8),
                          "ball": {"type": "sphere"}})
    with pytest.raises(Exception) as info:
        mi.render(scene)
    # mi.render wraps the integrator's error; it is the cause.
    assert "raymarch: the scene has no volume" in str(info.value.__cause__ or info.value)


def test_scattering_medium_warns_once():
    scene = _scene({"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.5})
    with pytest.warns(UserWarning, match="scattering is not modelled"):
        mi.render(scene)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mi.render(scene)


def test_changing_parameters_compiles_no_new_kernel(kernel_history):
    grid = mi.VolumeGrid(np.random.default_rng(0).uniform(0, 3, (8, 8, 8, 1)).astype(np.float32))
    scene = _scene({"type": "heterogeneous", "albedo": 0.0, "sigma_t": {"type": "gridvolume", "grid": grid,
                    "to_world": T().translate([-1, -1, -1]).scale(2)}},
                   integrator={"type": "raymarch", "step_size": 0.05})
    params = mi.traverse(scene)
    first = np.array(mi.render(scene))
    for key, value in (("integrator.step_size", 0.031), ("integrator.opacity_threshold", 0.5),
                       ("integrator.jitter", False)):
        params[key] = value
        params.update()
        with kernel_history() as kernels:
            img = mi.render(scene)
            dr.eval(img)
        compiled = new_kernels(kernels)
        assert compiled == [], f"{key}: {len(compiled)} new kernels"
        assert not np.array_equal(np.array(img), first)     # the change shows
        first = np.array(img)


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(SCENES, "*.xml"))),
                         ids=lambda p: os.path.basename(p))
def test_shipped_scenes_render(path):
    # Every shipped scene declares `res` and `spp` defaults so that tests render it small.
    scene = mi.load_file(path, res="32", spp="2")
    img = np.array(mi.render(scene))
    assert np.isfinite(img).all()
    assert img[..., :3].std() > 1e-3            # not a blank image
