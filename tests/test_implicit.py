"""``implicit_sphere``: the field and its analytic gradient, XML and Python
construction, parameters, bad input, and use where a Mitsuba volume is used."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from raytools import interior_pixels

T = mi.ScalarTransform4f


def _at(points):
    it = dr.zeros(mi.Interaction3f)
    it.p = mi.Point3f(np.asarray(points, np.float32).T)
    return it


def _sphere(**kwargs):
    return mi.load_dict({"type": "implicit_sphere", **kwargs})


def _local_ramp(q, center, radius, falloff, value):
    """The field in float64 (box frame)."""
    d = np.linalg.norm(q - np.asarray(center), axis=1) - radius
    if falloff == 0:
        return value * (d <= 0)
    return value * np.clip(-d / falloff, 0.0, 1.0)


def test_field_matches_the_closed_form_in_a_transformed_box():
    to_world = T().translate([0.3, -0.2, 0.1]).rotate([0.2, 1.0, 0.4], 35).scale([0.6, 0.9, 0.75])
    center, radius, falloff, value = [0.1, -0.15, 0.2], 0.7, 0.25, 3.0
    vol = _sphere(center=center, radius=radius, falloff=falloff, value=value, to_world=to_world)
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, (4000, 3))
    m = np.array(to_world.matrix, np.float64)
    p = q @ m[:3, :3].T + m[:3, 3]
    got = np.array(vol.eval_1(_at(p)))
    np.testing.assert_allclose(got, _local_ramp(q, center, radius, falloff, value), atol=2e-5 * value / falloff)
    np.testing.assert_allclose(np.array(vol.eval(_at(p)))[0], got)
    assert 0.05 < np.mean((got > 0) & (got < value)) < 0.5       # the band is sampled


def test_step_sphere_is_the_original_inside_test():
    vol = _sphere(center=[0.1, 0.0, 0.0], radius=0.5)
    p = np.array([[0.1, 0, 0], [0.59, 0, 0], [0.61, 0, 0], [0.1, 0.5001, 0], [-0.5, 0, 0]])
    np.testing.assert_array_equal(np.array(vol.eval_1(_at(p))), [1, 1, 0, 0, 0])


def test_gradient_matches_finite_differences_of_the_field_in_world_units():
    to_world = T().translate([0.1, 0.2, 0.3]).rotate([1, 2, 3], 30).scale([0.5, 0.7, 0.9])
    vol = _sphere(center=[0.1, -0.1, 0.2], radius=0.7, falloff=0.3, value=2.0, to_world=to_world)
    rng = np.random.default_rng(0)
    m = np.array(to_world.matrix, np.float64)
    p = rng.uniform(-1, 1, (3000, 3)) @ m[:3, :3].T + m[:3, 3]
    value, g = vol.eval_gradient(_at(p))
    g = np.array(g).T
    np.testing.assert_allclose(np.array(value)[0], np.array(vol.eval_1(_at(p))))
    h = 1e-3
    fd = np.stack([(np.array(vol.eval_1(_at(p + h * e))) - np.array(vol.eval_1(_at(p - h * e)))) / (2 * h)
                   for e in np.eye(3)], axis=1)
    norm = np.linalg.norm(g, axis=1)
    # Points whose stencil straddles an edge of the band have no clean difference
    band = norm > 0
    q = (p - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
    d = np.linalg.norm(q - [0.1, -0.1, 0.2], axis=1) - 0.7
    clean = band & (d < -0.01) & (d > -0.29)
    assert clean.sum() > 200
    err = np.linalg.norm(fd - g, axis=1)[clean] / norm[clean]
    assert err.max() < 2e-3
    # Outside the band the field is flat: the gradient is exactly zero
    assert np.all(norm[(d > 0.01) | (d < -0.31)] == 0.0)


def test_gradient_is_zero_not_nan_at_the_centre_and_for_a_step():
    vol = _sphere(radius=0.5, falloff=0.6)       # band wider than the radius: reaches the centre
    _, g = vol.eval_gradient(_at([[0, 0, 0]]))
    assert np.all(np.array(g) == 0)
    step = _sphere(radius=0.5)
    _, g = step.eval_gradient(_at(np.random.default_rng(1).uniform(-1, 1, (100, 3))))
    assert np.all(np.array(g) == 0)


def test_radius_zero_and_radius_larger_than_the_box_are_finite():
    p = np.random.default_rng(2).uniform(-1, 1, (500, 3))
    for kwargs, expect in (({"radius": 0.0, "falloff": 0.1}, 0.0), ({"radius": 0.0}, None),
                           ({"radius": 10.0, "falloff": 0.5}, 1.0)):
        v, g = _sphere(**kwargs).eval_gradient(_at(p))
        v, g = np.array(v), np.array(g)
        assert np.all(np.isfinite(v)) and np.all(np.isfinite(g))
        if expect is not None:
            np.testing.assert_array_equal(v[0], expect)


def test_xml_and_python_build_the_same_volume():
    xml = mi.load_string("""<volume version="3.0.0" type="implicit_sphere">
        <point name="center" x="0.1" y="0.2" z="-0.1"/>
        <float name="radius" value="0.6"/>
        <float name="falloff" value="0.2"/>
        <float name="value" value="4"/>
        <transform name="to_world"><scale value="0.5"/></transform>
    </volume>""")
    py = _sphere(center=[0.1, 0.2, -0.1], radius=0.6, falloff=0.2, value=4.0, to_world=T().scale(0.5))
    p = np.random.default_rng(4).uniform(-0.5, 0.5, (1000, 3))
    np.testing.assert_array_equal(np.array(xml.eval_1(_at(p))), np.array(py.eval_1(_at(p))))
    assert xml.max() == 4.0 and xml.min() == 0.0 and xml.channel_count() == 1
    bb = xml.bbox()
    np.testing.assert_allclose([bb.min, bb.max], [[-0.5] * 3, [0.5] * 3])
    assert tuple(xml.resolution()) == (64, 64, 64)


def test_parameters_change_without_a_new_kernel(kernel_history):
    vol = _sphere(radius=0.5, falloff=0.1)
    params = mi.traverse(vol)
    assert {"center", "radius", "value", "falloff"} <= set(params.keys())
    p = np.array([[0.55, 0, 0], [0.0, 0.0, 0.0]])
    values = []
    with kernel_history() as kernels:
        for r in (0.5, 0.6, 0.7):
            params["radius"] = r
            params.update()
            v = vol.eval_1(_at(p))
            dr.eval(v)
            values.append(np.array(v))
    assert values[0][0] == 0.0 and values[1][0] > 0.0 and values[2][0] == 1.0
    jit = [k for k in kernels if k["type"] == dr.KernelType.JIT]
    assert len({k["hash"] for k in jit if k["operation_count"] > 20}) == 1


@pytest.mark.parametrize("key, value, expect", [
    ("radius", -0.1, "radius = -0.1"), ("falloff", -1.0, "falloff = -1.0"),
    ("value", float("nan"), "value = nan"), ("radius", float("inf"), "radius = inf"),
    ("resolution", 0, "resolution = 0"),
])
def test_bad_parameters_name_the_parameter_and_the_value(key, value, expect):
    with pytest.raises(Exception, match=f"implicit_sphere: {expect}"):
        _sphere(**{key: value})


def test_bad_parameter_update_is_refused():
    vol = _sphere()
    params = mi.traverse(vol)
    params["radius"] = -1.0
    with pytest.raises(ValueError, match="implicit_sphere: radius = -1.0 is invalid"):
        params.update()


def test_heterogeneous_medium_takes_it_as_sigma_t():
    """A Mitsuba medium calls the Python volume from C++: extinction and majorant."""
    medium = mi.load_dict({"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                           "sigma_t": {"type": "implicit_sphere", "radius": 0.5, "value": 3.0}})
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p = mi.Point3f([0.0, 0.7], [0.0, 0.0], [0.0, 0.0])
    sigma_t = np.array(medium.get_scattering_coefficients(mei)[2])
    np.testing.assert_allclose(sigma_t[0], [6.0, 0.0])
    np.testing.assert_allclose(np.array(medium.get_majorant(mei))[0], 6.0)


def test_raymarch_renders_the_chord_of_an_absorbing_ball():
    """Transmittance through a step ball of σ = 1: exp(-2σ√(R² - b²)) along a ray at offset b."""
    from raytools import box_scene, march

    scene = box_scene({"type": "heterogeneous", "albedo": 0.0,
                       "sigma_t": {"type": "implicit_sphere", "radius": 0.8}},
                      integrator={"type": "raymarch", "jitter": False, "step_size": 1e-3})
    b = np.array([0.0, 0.3, 0.6, 0.79])
    o = np.stack([np.full(4, -3.0), b, np.zeros(4)], 1)
    d = np.tile([1.0, 0.0, 0.0], (4, 1))
    L, _ = march(scene, o, d)
    expect = np.exp(-2.0 * np.sqrt(0.64 - b ** 2))
    # Step 1e-3: the chord is resolved to one step at each end
    np.testing.assert_allclose(L[:, 0], expect, atol=2.5e-3)


def test_silhouette_is_the_footprint_of_mitsubas_sphere():
    """An opaque implicit sphere in a rotated, scaled box covers exactly the pixels
    that Mitsuba's ``sphere`` of the same world centre and radius covers, through the
    same camera, but for the boundary pixels (where the pixel's one sample lands on
    either side)."""
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])   # Mitsuba does not normalise it
    box = T().translate([0.1, -0.1, 0.05]).rotate(axis.tolist(), 40).scale(0.9)
    center, radius = np.array([0.15, -0.2, 0.1]), 0.6            # box frame
    m = np.array(box.matrix)
    world_center = m[:3, :3] @ center + m[:3, 3]
    sensor = {"type": "perspective", "fov": 35, "to_world": T().look_at([2.2, 1.8, 2.6], [0, 0, 0], [0, 0, 1]),
              "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    scene = mi.load_dict({
        "type": "scene", "sensor": sensor,
        "integrator": {"type": "raymarch", "jitter": False, "step_size": 2e-3, "aovs": "a:opacity"},
        "box": {"type": "cube", "to_world": box, "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "implicit_sphere", "center": center.tolist(),
                                         "radius": radius, "value": 1e4, "to_world": box}}}})
    ours = np.array(mi.render(scene))[..., 3] > 0.5
    ball = mi.load_dict({"type": "scene", "sensor": sensor,
                         "integrator": {"type": "aov", "aovs": "i:shape_index"},
                         "ball": {"type": "sphere", "center": world_center.tolist(), "radius": 0.9 * radius}})
    theirs = np.array(mi.render(ball))[..., 0] > 0
    keep = interior_pixels(theirs)
    assert 300 < theirs.sum() < 64 * 64 - 300
    assert np.array_equal(ours[keep], theirs[keep])
    assert (ours != theirs).sum() <= (~keep).sum()


def test_volpath_renders_it_as_raymarch_does():
    """Under ``volpath`` (Mitsuba's C++ heterogeneous medium calling the Python volume
    for σ_t and the majorant) the transmittance agrees with ``raymarch``'s within the
    Monte Carlo error: volpath's albedo-0 estimate per sample is a Bernoulli variable
    of mean T, so its n-sample mean has variance T(1 - T)/n."""
    def scene(integrator):
        return mi.load_dict({
            "type": "scene", "integrator": integrator,
            "sensor": {"type": "orthographic", "to_world": T().look_at([0, -5, 0], [0, 0, 0], [0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 1}},
            "box": {"type": "cube", "bsdf": {"type": "null"},
                    "interior": {"type": "heterogeneous", "albedo": 0.0,
                                 "sigma_t": {"type": "implicit_sphere", "radius": 0.8, "value": 1.5,
                                             "falloff": 0.3}}},
            "env": {"type": "constant"}})
    n = 1024
    ref = np.array(mi.render(scene({"type": "volpath", "max_depth": 1000}), spp=n, seed=2))[..., 0]
    ours = np.array(mi.render(scene({"type": "raymarch", "jitter": False, "step_size": 2e-3}), spp=64))[..., 0]
    seen = (ours > 0.02) & (ours < 0.98)
    z = (ref - ours)[seen] / np.sqrt(ours * (1 - ours) / n)[seen]
    assert z.size > 50
    assert abs(z.mean()) < 4.0 / np.sqrt(z.size)
    assert 0.5 < float((z ** 2).mean()) < 1.5
