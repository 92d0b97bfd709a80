"""Blinn–Phong shading: the terms in closed form, the normal, the scene's lights."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol.shading.blinn_phong import (ambient_term, blinn_phong, diffuse_term, half_vector,
                                        shading_normal, specular_term)
from mitvol.shading.lights import SceneLights


def _v(*xyz):
    return mi.Vector3f(*[mi.Float(np.asarray(c, np.float32)) for c in xyz])


def _np(x):
    return np.array(x, np.float64)


# ---------------------------------------------------------------------- pure terms


def test_half_vector_is_the_normalised_bisector():
    l = _v([1.0, 0.0], [0.0, 0.0], [0.0, 1.0])
    v = _v([0.0, 0.0], [0.0, 1.0], [1.0, 0.0])
    h = _np(half_vector(l, v))
    s = 1 / math.sqrt(2)
    np.testing.assert_allclose(h.T, [[s, 0, s], [0, s, s]], atol=1e-7)


def test_half_vector_of_opposite_directions_is_zero_not_nan():
    h = _np(half_vector(_v(0.0, 0.0, 1.0), _v(0.0, 0.0, -1.0)))
    assert np.all(h == 0.0)


def test_terms_in_closed_form():
    c = mi.Color3f(0.2, 0.5, 0.8)
    E = mi.Color3f(2.0, 1.0, 0.5)
    np.testing.assert_allclose(_np(ambient_term(0.3, c, mi.Color3f(1.0, 2.0, 3.0))).ravel(),
                               0.3 * np.array([0.2, 1.0, 2.4]), rtol=1e-6)
    cos = 0.6
    np.testing.assert_allclose(_np(diffuse_term(0.7, c, E, mi.Float(cos))).ravel(),
                               0.7 * 0.6 * np.array([0.4, 0.5, 0.4]), rtol=1e-6)
    np.testing.assert_allclose(_np(diffuse_term(0.7, c, E, mi.Float(-0.3))).ravel(), 0.0)
    np.testing.assert_allclose(_np(specular_term(0.4, E, mi.Float(0.9), mi.Float(0.5), 12.0)).ravel(),
                               0.4 * 0.9 ** 12 * np.array([2.0, 1.0, 0.5]), rtol=1e-5)


def test_specular_is_gated_by_the_light_being_above_the_surface():
    E = mi.Color3f(1.0)
    # n·h > 0 but n·l < 0: a light behind the surface gives no highlight
    assert np.all(_np(specular_term(1.0, E, mi.Float(0.5), mi.Float(-0.1), 10.0)) == 0.0)
    # n·h = 0 with exponent 0: 0^0 would be NaN through exp2(0·log2 0); it is 0
    assert np.all(_np(specular_term(1.0, E, mi.Float(0.0), mi.Float(0.5), 0.0)) == 0.0)
    # exponent 0 with n·h > 0: the highlight is k_s·E everywhere it is lit
    np.testing.assert_allclose(_np(specular_term(0.5, E, mi.Float(0.3), mi.Float(0.5), 0.0)).ravel(), 0.5)


def test_blinn_phong_sums_the_terms_per_light():
    n = _v(0.0, 0.0, 1.0)
    v = _v(0.0, 0.6, 0.8)
    c = mi.Color3f(0.5, 0.25, 1.0)
    l1, E1 = _v(0.6, 0.0, 0.8), mi.Color3f(1.0, 1.0, 1.0)
    l2, E2 = _v(0.0, 0.0, -1.0), mi.Color3f(5.0, 5.0, 5.0)      # below the surface: no contribution
    L_a = mi.Color3f(0.1, 0.2, 0.3)
    k_a, k_d, k_s, alpha = 0.2, 0.6, 0.3, 8.0
    C = _np(blinn_phong(n, v, c, [(l1, E1), (l2, E2)], L_a, k_a, k_d, k_s, alpha)).ravel()
    h = np.array([0.6, 0.6, 1.6]) / np.linalg.norm([0.6, 0.6, 1.6])
    cc, La = np.array([0.5, 0.25, 1.0]), np.array([0.1, 0.2, 0.3])
    expect = k_a * cc * La + k_d * cc * 0.8 + k_s * h[2] ** alpha
    np.testing.assert_allclose(C, expect, rtol=1e-5)


def test_light_exactly_along_the_view_gives_the_full_highlight():
    n = _v(0.0, 0.0, 1.0)
    v = _v(0.0, 0.0, 1.0)
    C = _np(blinn_phong(n, v, mi.Color3f(1.0), [(v, mi.Color3f(1.0))], mi.Color3f(0.0),
                        0.0, 0.5, 0.25, 30.0)).ravel()
    np.testing.assert_allclose(C, 0.75, rtol=1e-6)
    # ... and from exactly behind the sample: nothing, and no NaN (h = 0)
    C = _np(blinn_phong(n, v, mi.Color3f(1.0), [(-v, mi.Color3f(1.0))], mi.Color3f(0.0),
                        0.0, 0.5, 0.25, 30.0))
    assert np.all(C == 0.0)


def test_shading_normal_points_down_the_gradient_and_thresholds():
    g = _v([0.0, 3.0, 1e-4, 0.0, math.nan], [0.0, 0.0, 0.0, 4.0, 0.0], [0.0, 4.0, 0.0, 0.0, 0.0])
    n, valid = shading_normal(g, 1e-3)
    n, valid = _np(n), np.array(valid)
    np.testing.assert_array_equal(valid, [False, True, False, True, False])
    np.testing.assert_allclose(n[:, 1], [-0.6, 0.0, -0.8], atol=1e-7)
    np.testing.assert_allclose(n[:, 3], [0.0, -1.0, 0.0], atol=1e-7)
    assert np.all(n[:, ~valid] == 0.0)


# ---------------------------------------------------------------------- the plugin


def _plugin(**kwargs):
    return mi.load_dict({"type": "blinn_phong", **kwargs})


def test_plugin_parameters_are_exposed_and_validated():
    shading = _plugin(k_a=0.2, shininess=4.0)
    params = mi.traverse(shading)
    assert set(params.keys()) == {"k_a", "k_d", "k_s", "shininess", "gradient_threshold"}
    assert params["k_a"][0] == pytest.approx(0.2) and params["k_d"][0] == pytest.approx(0.7)
    for key, value in (("k_d", -0.1), ("shininess", math.inf), ("gradient_threshold", math.nan)):
        with pytest.raises(Exception, match=f"blinn_phong: {key} = {value} is invalid"):
            _plugin(**{key: value})
    params["k_s"] = -1.0
    with pytest.raises(ValueError, match="blinn_phong: k_s = -1.0 is invalid"):
        params.update()


def test_plugin_refuses_to_be_a_phase_function_for_volpath():
    with pytest.raises(RuntimeError, match="not a phase function"):
        _plugin().sample(None, None, None, None)


# ---------------------------------------------------------------------- lights from the scene


def _WAVELENGTHS():
    return dr.zeros(mi.Interaction3f).wavelengths


def _scene(**emitters):
    return mi.load_dict({"type": "scene", **emitters})


def _incident(scene, points):
    lights = SceneLights(scene)
    p = mi.Point3f(np.asarray(points, np.float32).T)
    return [(_np(l), _np(E)) for l, E in lights.incident(p, _WAVELENGTHS())]


def test_directional_light_gives_its_direction_and_irradiance():
    scene = _scene(sun={"type": "directional", "direction": [0.0, -0.6, -0.8],
                        "irradiance": {"type": "rgb", "value": [1.0, 2.0, 3.0]}})
    [(l, E)] = _incident(scene, [[0, 0, 0], [5, -1, 2]])
    # The same for every point (Dr.Jit may return it as one broadcast value)
    np.testing.assert_allclose(np.broadcast_to(l.T, (2, 3)), [[0.0, 0.6, 0.8]] * 2, atol=1e-6)
    np.testing.assert_allclose(np.broadcast_to(E.T, (2, 3)), [[1.0, 2.0, 3.0]] * 2, rtol=1e-6)


def test_point_light_falls_off_with_the_squared_distance():
    scene = _scene(bulb={"type": "point", "position": [0.0, 0.0, 2.0],
                         "intensity": {"type": "rgb", "value": [8.0, 8.0, 8.0]}})
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 3.0, 2.0]])
    [(l, E)] = _incident(scene, p)
    to_light = np.array([0.0, 0.0, 2.0]) - p
    r2 = (to_light ** 2).sum(1)
    np.testing.assert_allclose(l.T, to_light / np.sqrt(r2)[:, None], atol=1e-6)
    np.testing.assert_allclose(E[0], 8.0 / r2, rtol=1e-5)


def test_constant_environment_is_the_ambient_and_other_emitters_are_left_out():
    scene = _scene(env={"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.2, 0.3]}},
                   sun={"type": "directional", "direction": [0, 0, -1]},
                   lamp={"type": "rectangle", "emitter": {"type": "area"}})
    lights = SceneLights(scene)
    assert len(lights) == 1 and len(lights.ambient_emitters) == 1 and len(lights.ignored) == 1
    np.testing.assert_allclose(_np(lights.ambient(_WAVELENGTHS())).ravel(), [0.1, 0.2, 0.3], rtol=1e-6)
    with pytest.warns(UserWarning, match="does not light volumes"):
        lights.incident(mi.Point3f(0.0), _WAVELENGTHS())


def test_no_lights_no_ambient():
    lights = SceneLights(_scene())
    assert lights.incident(mi.Point3f(0.0), _WAVELENGTHS()) == []
    assert np.all(_np(lights.ambient(_WAVELENGTHS())) == 0.0)
