"""The usual Mitsuba habits must do what they do with Mitsuba's own plugins: traversed
handles stay live, unknown properties are refused, hide_emitters hides, an rgba film
gets a real alpha channel, and a step that would hang the render is refused."""

import math
import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol.integrators.raymarch import MAX_STEPS_PER_DIAGONAL
from raytools import T
from conftest import new_kernels

SIGMA = 1.3


def _grid(n):
    return mi.TensorXf(np.random.default_rng(n).uniform(0.2, 1.0, (n, n, n, 1)).astype(np.float32))


def _scene(integrator=None, n=16, pixel_format="rgb", env=True, res=12, surface=False):
    data = np.random.default_rng(0).uniform(0.2, 1.0, (n, n, n, 1)).astype(np.float32)
    scene = {
        "type": "scene",
        "integrator": integrator or {"type": "raymarch", "jitter": False},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at([0, -4, 0], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "pixel_format": pixel_format,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": SIGMA,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data),
                                         "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    }
    if env:
        scene["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.5, 0.25]}}
    if surface:
        scene["wall"] = {"type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90).scale(0.5),
                         "bsdf": {"type": "diffuse"}}
    return mi.load_dict(scene)


# ---------------------------------------------------------------------- traversed handles


def test_handle_taken_before_the_first_render_still_sets_the_step():
    scene = _scene()
    params = mi.traverse(scene)                 # before any render: the default is unresolved
    first = np.array(mi.render(scene, spp=1))
    params["integrator.step_size"] = 0.5        # a coarse step: the image must change
    params.update()
    coarse = np.array(mi.render(scene, spp=1))
    assert float(dr.slice(scene.integrator().step_size)) == 0.5
    assert np.abs(coarse - first).max() > 1e-3


def test_default_step_follows_the_grid_resolution():
    scene = _scene(n=16)
    mi.render(scene, spp=1)
    params = mi.traverse(scene)
    assert float(dr.slice(params["integrator.step_size"])) == pytest.approx(0.5 * 2 / 16)
    # As after the upsampling of Mitsuba's volume-optimisation tutorial: 16³ -> 64³
    key = "box.interior_medium.sigma_t.data"
    params[key] = _grid(64)
    params.update()
    mi.render(scene, spp=1)
    assert float(dr.slice(params["integrator.step_size"])) == pytest.approx(0.5 * 2 / 64)


def test_a_user_step_is_kept_when_the_grid_changes():
    scene = _scene(integrator={"type": "raymarch", "step_size": 0.05})
    params = mi.traverse(scene)
    key = "box.interior_medium.sigma_t.data"
    params[key] = _grid(32)
    params.update()
    mi.render(scene, spp=1)
    assert float(dr.slice(params["integrator.step_size"])) == pytest.approx(0.05)


def test_default_step_change_compiles_no_new_kernel(kernel_history):
    # A grid of another size compiles anew in any case (Mitsuba's texture bakes its
    # shape); a box of another size changes the default step alone.
    scene = _scene(n=16)
    mi.render(scene, spp=1)
    params = mi.traverse(scene)
    step = float(dr.slice(params["integrator.step_size"]))
    vertices = np.array(params["box.vertex_positions"])
    params["box.vertex_positions"] = mi.Float(vertices * 1.5)
    params.update()
    mi.render(scene, spp=1)          # warm: the first check of a moved box compiles its probe once
    params["box.vertex_positions"] = mi.Float(vertices * 2.0)
    params.update()
    with kernel_history() as kernels:
        dr.eval(mi.render(scene, spp=1))
    assert float(dr.slice(params["integrator.step_size"])) == pytest.approx(2.0 * step)
    assert not new_kernels(kernels)


# ---------------------------------------------------------------------- properties


@pytest.mark.parametrize("xml, name", [
    ('<float name="stepsize" value="0.01"/>', "stepsize"),
    ('<boolean name="jiter" value="false"/>', "jiter"),
    ('<string name="aov" value="d:depth"/>', "aov"),
])
def test_unknown_raymarch_property_is_refused(xml, name):
    with pytest.raises(Exception, match=f'raymarch: unknown property "{name}"'):
        mi.load_string(f'<scene version="3.0.0"><integrator type="raymarch">{xml}</integrator></scene>')


def test_volpath_properties_are_accepted():
    integrator = mi.load_dict({"type": "raymarch", "max_depth": 8, "rr_depth": 3, "hide_emitters": True})
    assert integrator.hide_emitters


@pytest.mark.parametrize("name", ["scael", "filname"])
def test_unknown_volumebox_property_is_refused(tmp_path, name):
    path = tmp_path / "v.npy"
    np.save(path, np.ones((3, 4, 5), np.float32))
    with pytest.raises(Exception, match=f'volumebox: unknown property "{name}"'):
        mi.load_dict({"type": "volumebox", "filename": str(path), name: 1.0})


# ---------------------------------------------------------------------- hide_emitters, alpha


def _transmittance(scene, res=12):
    """Per-pixel mean transmittance, from the opacity AOV of the same march."""
    integrator = mi.load_dict({"type": "raymarch", "jitter": False, "aovs": "a:opacity"})
    image = np.array(mi.render(scene, integrator=integrator, spp=1))
    return 1.0 - image[..., -1]


def test_hide_emitters_hides_the_environment():
    shown = np.array(mi.render(_scene(), spp=1))
    hidden = np.array(mi.render(_scene(integrator={"type": "raymarch", "jitter": False,
                                                   "hide_emitters": True}), spp=1))
    assert shown[0, 0, 0] == pytest.approx(1.0)           # a corner pixel misses the box
    np.testing.assert_array_equal(hidden, 0.0)            # absorbing only: nothing is left


def test_alpha_is_the_volume_opacity_and_colour_is_premultiplied():
    hidden = {"type": "raymarch", "jitter": False, "hide_emitters": True}
    scene = _scene(integrator=hidden, pixel_format="rgba")
    image = np.array(mi.render(scene, spp=1))
    T_pix = _transmittance(scene)
    assert image.shape[-1] == 4
    np.testing.assert_allclose(image[..., 3], 1.0 - T_pix, atol=1e-6)
    assert image[0, 0, 3] == 0.0 and image[6, 6, 3] > 0.5       # transparent around, opaque inside
    np.testing.assert_array_equal(image[..., :3], 0.0)             # absorbing: no emission

    # A visible environment is opaque (alpha 1), as under Mitsuba's own integrators
    shown = np.array(mi.render(_scene(pixel_format="rgba"), spp=1))
    np.testing.assert_array_equal(shown[..., 3], 1.0)
    volpath = np.array(mi.render(_scene(integrator={"type": "volpath"}, pixel_format="rgba"), spp=1))
    np.testing.assert_array_equal(volpath[..., 3], 1.0)


def test_alpha_of_an_emissive_volume_with_a_surface_behind():
    tf = {"type": "piecewise", "colour": "0 1 0.5 0.2", "opacity": "0 0.5, 1 0.5"}
    data = np.full((4, 4, 4), 0.5, np.float32)
    from mitvol import classified_volume
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "jitter": False, "hide_emitters": True},
        "sensor": {"type": "orthographic", "to_world": T().look_at([0, -4, 0], [0, 0, 0], [0, 0, 1]).scale(2.0),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "pixel_format": "rgba",
                            "rfilter": {"type": "box"}}},
        "volume": classified_volume(data, tf, value_range=(0.0, 1.0)),
        "wall": {"type": "rectangle", "to_world": T().translate([1.0, 3, 0]).rotate([1, 0, 0], 90),
                 "bsdf": {"type": "diffuse"}}})
    image = np.array(mi.render(scene, spp=1))
    # Orthographic rays of the inner pixels cross the box (chord 2): α = 1 - e^{-0.5·2}
    alpha_box = 1.0 - math.exp(-1.0)
    inside = image[2:6, 2:6]
    wall = image[2:6, 6:8]        # the wall's half on the +x side, behind the box's edge
    assert np.all(inside[..., 3] > alpha_box - 1e-5)
    np.testing.assert_allclose(inside[:, :2, 3], alpha_box, atol=1e-5)   # no wall behind
    colour = np.broadcast_to(alpha_box * np.array([1, 0.5, 0.2]), inside[:, :2, :3].shape)
    np.testing.assert_allclose(inside[:, :2, :3], colour, atol=1e-5)      # premultiplied
    np.testing.assert_array_equal(wall[..., 3], 1.0)           # an opaque surface


# ---------------------------------------------------------------------- steps that would hang


def test_tiny_step_is_refused_at_render_with_the_numbers():
    scene = _scene(integrator={"type": "raymarch", "step_size": 1e-9})
    with pytest.raises(Exception) as failure:
        mi.render(scene, spp=1)                  # mi.render wraps the plugin's error: its cause
    message = str(failure.value.__cause__ or failure.value)
    assert re.search(r"step_size = 1e-09 is invalid: it takes 3.46e\+09 steps along the diagonal "
                     rf"\(3.4641\) of volume .* expected at most {MAX_STEPS_PER_DIAGONAL}", message)


@pytest.mark.parametrize("value", [1e-9, math.inf, 0.0, -1.0, math.nan])
def test_bad_step_is_refused_at_update(value):
    scene = _scene()
    mi.render(scene, spp=1)
    params = mi.traverse(scene)
    params["integrator.step_size"] = value
    with pytest.raises(ValueError, match="step_size = .* is invalid"):
        params.update()


def test_a_step_near_the_cap_is_accepted():
    diagonal = 2.0 * math.sqrt(3.0)
    step = 1.01 * diagonal / MAX_STEPS_PER_DIAGONAL
    integrator = mi.load_dict({"type": "raymarch", "step_size": step})
    scene = _scene(res=2)
    image = mi.render(scene, integrator=integrator, spp=1)
    assert np.all(np.isfinite(np.array(image)))
