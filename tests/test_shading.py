"""Blinn–Phong shading: the terms in closed form, the normal, the scene's lights."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol.shading.blinn_phong import (ambient_term, blinn_phong, diffuse_term, half_vector,
                                        shading_normal, specular_term)
from mitvol.shading.lights import SceneLights
from conftest import new_kernels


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


def test_plugin_refuses_to_be_evaluated_as_a_texture():
    with pytest.raises(RuntimeError, match="not a texture"):
        _plugin().eval(dr.zeros(mi.SurfaceInteraction3f))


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


# ---------------------------------------------------------------------- shaded classified media
#
# An opaque sphere of radius R: the transfer function saturates from u = 0.01 on, so
# with σ = 1e4 and steps Δt the first sample inside the ball is opaque. The implicit
# sphere's falloff band (w = 0.2) makes its normal the radial one there. The render
# is compared per ray with Blinn–Phong on the analytic sphere surface.

R, W = 0.6, 0.2
CAM = np.array([0.3, -3.0, 0.8])
COLOUR = np.array([0.9, 0.6, 0.3])
AMBIENT = np.array([0.3, 0.4, 0.5])
SUN_TRAVEL = np.array([-0.5, 0.6, -0.6]) / np.linalg.norm([-0.5, 0.6, -0.6])   # the light's travel direction
SUN_E = np.array([1.0, 0.9, 0.8])
OPAQUE = "0 0, 0.01 10000, 1 10000"


def _sphere_scene(shading, step=0.005, volume=None, opacity=OPAQUE, sun=SUN_TRAVEL, extra=None,
                  kind="classified"):
    medium = {"type": kind, "range_min": 0.0, "range_max": 1.0,
              "volume": volume or {"type": "implicit_sphere", "radius": R, "falloff": W},
              "transfer_function": {"type": "piecewise", "colour": "0 %g %g %g" % tuple(COLOUR),
                                    "opacity": opacity}}
    if shading is not None:
        medium["shading"] = {"type": "blinn_phong", **shading}
    scene = {"type": "scene",
             # No early termination: its residual transmittance (up to 1%) would show the
             # environment through the sphere, an error that is not the shading's
             "integrator": {"type": "raymarch", "jitter": False, "step_size": step, "opacity_threshold": 1.0},
             "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium},
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": AMBIENT.tolist()}}}
    if sun is not None:
        scene["sun"] = {"type": "directional", "direction": np.asarray(sun).tolist(),
                        "irradiance": {"type": "rgb", "value": SUN_E.tolist()}}
    scene.update(extra or {})
    return mi.load_dict(scene)


def _camera_rays(n=40, cam=CAM):
    u = ((np.arange(n) + 0.5) / n * 2 - 1) * 0.75
    x, z = np.meshgrid(u, u)
    target = np.stack([x.ravel(), np.zeros(n * n), z.ravel() + 0.1], 1)
    d = target - cam
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.tile(cam, (n * n, 1)), d


def _sphere_hit(o, d, radius=R):
    """Float64 first hit of the rays on the sphere at the origin: ``(hit, x, n)``."""
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - radius * radius)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    x = o + t[:, None] * d
    return disc > 0, x, x / radius


def _closed_form(n, v, l, k_a, k_d, k_s, alpha, E=SUN_E):
    nl = (n * l).sum(1)
    h = l + v
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    nh = (n * h).sum(1)
    spec = np.where((nl > 0) & (nh > 0), np.clip(nh, 0, 1) ** alpha, 0.0)
    return (k_a * COLOUR * AMBIENT + k_d * COLOUR * E * np.maximum(nl, 0)[:, None]
            + k_s * E * spec[:, None])


def _render_rays(scene, o, d):
    from raytools import march
    return march(scene, o, d)[0]


TERMS = {"ambient": dict(k_a=1.0, k_d=0.0, k_s=0.0, shininess=10.0),
         "diffuse": dict(k_a=0.0, k_d=1.0, k_s=0.0, shininess=10.0),
         "specular": dict(k_a=0.0, k_d=0.0, k_s=1.0, shininess=20.0)}


@pytest.mark.parametrize("term", TERMS)
def test_opaque_shaded_sphere_matches_blinn_phong_on_the_analytic_surface(term):
    """Per ray, within the error the step explains.

    The first opaque sample lies within two steps past the surface (one to reach it,
    one more where the first is not yet saturated); its radial normal is tilted from
    the hit point's by at most ``δ/R`` radians, ``δ <= 2Δt``. The tolerance is the
    term's largest slope with respect to the normal's angle times that tilt: for
    the diffuse term ``k_d·c·E`` (slope of ``cos``), for the specular term
    ``k_s·E·max_θ |d cos^α θ / dθ|`` (2.75 at α = 20). The ambient term does not
    depend on the normal: it is exact but for float32. Grazing rays (``n·v < 0.1``)
    cross less than a step of the saturating shell and are left out.
    """
    k = TERMS[term]
    step = 0.005
    o, d = _camera_rays()
    hit, x, n = _sphere_hit(o, d)
    L = _render_rays(_sphere_scene(k, step), o, d)
    ref = _closed_form(n, -d, -SUN_TRAVEL, k["k_a"], k["k_d"], k["k_s"], k["shininess"])
    keep = hit & ((n * -d).sum(1) > 0.1)
    assert keep.sum() > 500
    alpha = k["shininess"]
    theta = np.arctan(1 / np.sqrt(alpha - 1))
    slope = k["k_d"] * COLOUR.max() * SUN_E.max() + k["k_s"] * SUN_E.max() * (
        alpha * np.cos(theta) ** (alpha - 1) * np.sin(theta))
    tol = slope * 2 * step / R + 1e-6
    err = np.abs(L - ref).max(1)[keep]
    assert err.max() <= tol, (err.max(), tol)
    if term != "ambient":
        assert err.max() > 0.05 * tol          # the tolerance is not vacuous: the error is O(Δt)
    # Rays that pass the ball by more than a step see the environment, unshaded
    far = np.linalg.norm(np.cross(o, d), axis=1) > R + step
    np.testing.assert_allclose(L[far], np.broadcast_to(AMBIENT, L[far].shape), rtol=1e-6)


def test_light_from_behind_leaves_the_visible_side_at_ambient_only():
    """A directional light shining from behind the sphere towards the camera: every
    visible point has ``n·l < 0`` (the visible cap and the lit hemisphere are
    disjoint), so only ``k_a·c·L_a`` remains, exactly."""
    behind = CAM / np.linalg.norm(CAM)           # travels from behind the sphere towards the camera
    shading = dict(k_a=0.3, k_d=0.8, k_s=0.6, shininess=5.0)
    o, d = _camera_rays()
    hit, x, n = _sphere_hit(o, d)
    L = _render_rays(_sphere_scene(shading, sun=behind), o, d)
    keep = hit & ((n * -d).sum(1) > 0.1)
    np.testing.assert_allclose(L[keep], np.broadcast_to(0.3 * COLOUR * AMBIENT, L[keep].shape), rtol=1e-5)


def _sphere_grid(n, radius=R, falloff=W):
    """The implicit sphere's field sampled at the texel centres of an n³ grid on [-1, 1]³."""
    c = -1 + (2 * np.arange(n) + 1) / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    return {"type": "gridvolume", "grid": mi.VolumeGrid(np.clip((radius - r) / falloff, 0, 1)
                                                        .astype(np.float32)[..., None]),
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}


def test_grid_sampled_from_the_sphere_renders_close_to_the_implicit_one():
    """The same shaded sphere from a 64³ grid of its field and from the implicit volume.

    The transfer function makes the iso-surface u = 0.5 (radius R - w/2) opaque: it
    lies mid-band, three voxels from the band's kinks, where the trilinear grid
    reproduces the linear ramp but for the curvature of |q| across a voxel (an
    iso-surface shift of at most h²/(8r) = 1.2e-4, 0.4% of a voxel h = 2/64), and
    where central differences half a voxel either side are exact for a linear ramp
    but for that curvature too. What remains is a normal error of a fraction of a degree: with the
    terms' slopes (k_d·c·E = 0.63 and k_s·E·max|d cos^α/dθ| = 0.2·2.3 per radian,
    about 1 in all) 0.5° is 0.009. Measured: max 3.7e-3, mean 3.0e-4 (and 6.4e-3,
    1.2e-3 at 32³; 1.5e-3, 7.8e-5 at 128³: first order in the voxel size). Asserted:
    max below 1e-2 (0.6° of normal error), mean below 1e-3.
    """
    shading = dict(k_a=0.1, k_d=0.7, k_s=0.2, shininess=10.0)
    iso = "0 0, 0.45 0, 0.5 10000, 1 10000"
    o, d = _camera_rays()
    hit, x, n = _sphere_hit(o, d, R - 0.5 * W)
    implicit = _render_rays(_sphere_scene(shading, opacity=iso), o, d)
    grid = _render_rays(_sphere_scene(shading, opacity=iso, volume=_sphere_grid(64)), o, d)
    keep = hit & ((n * -d).sum(1) > 0.1)
    err = np.abs(implicit - grid).max(1)[keep]
    assert keep.sum() > 400
    assert err.max() < 1e-2, err.max()
    assert err.mean() < 1e-3, err.mean()


def test_without_shading_the_kernel_is_the_one_before_shading_existed(kernel_history):
    """The classified medium without ``shading`` against a medium that only
    classifies (its ``eval_ea`` as it was before shading): the same kernel (IR hash
    and operation count) and the same image."""
    from mitvol.media.classified import ClassifiedMedium

    class ClassifyOnly(ClassifiedMedium):
        def eval_ea(self, p, ctx, active):
            return self.classify(p, active)

    mi.register_medium("classify_only_test", lambda props: ClassifyOnly(props))
    sensor = _sensor()
    images, kernels = [], []
    for kind in ("classified", "classify_only_test"):
        scene = _sphere_scene(None, extra={"sensor": sensor}, kind=kind)
        with kernel_history() as k:
            img = mi.render(scene, seed=1)
            dr.eval(img)
        images.append(np.array(img))
        jit = [x for x in k if x["type"] == dr.KernelType.JIT]
        kernels.append(sorted((x["hash"], x["operation_count"]) for x in jit))
    assert kernels[0] == kernels[1]
    # Equal but for the order of the film's atomic accumulation (two renders of one
    # scene differ by as much)
    np.testing.assert_allclose(images[0], images[1], rtol=0, atol=1e-6)


def _sensor(res=32, spp=2):
    return {"type": "perspective", "fov": 35,
            "to_world": mi.ScalarTransform4f().look_at(CAM.tolist(), [0, 0, 0], [0, 0, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res},
            "sampler": {"type": "independent", "sample_count": spp}}


def test_shading_parameters_change_without_a_new_kernel(kernel_history):
    scene = _sphere_scene(dict(k_a=0.1, k_d=0.7, k_s=0.2, shininess=10.0), extra={"sensor": _sensor()})
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if ".shading." in k]
    prefix = keys[0][:keys[0].index(".shading.") + len(".shading.")]
    assert sorted(k[len(prefix):] for k in keys) == sorted(
        ["k_a", "k_d", "k_s", "shininess", "gradient_threshold"])
    with kernel_history() as kernels:
        first = np.array(mi.render(scene, seed=1))
    kernel = max((k for k in kernels if k["type"] == dr.KernelType.JIT), key=lambda k: k["operation_count"])
    edits = [{prefix + "k_s": 0.5, prefix + "shininess": 30.0},
             {prefix + "k_s": 0.0, prefix + "shininess": 2.0},
             {"sun.irradiance.value": mi.Color3f(2.0, 1.0, 0.5)},         # the light, read in the kernel
             {"env.radiance.value": mi.Color3f(0.6, 0.5, 0.4)}]          # the ambient
    previous = first
    with kernel_history() as kernels:
        for edit in edits:
            for key, value in edit.items():
                params[key] = value
            params.update()
            again = np.array(mi.render(scene, seed=1))
            assert np.abs(again - previous).max() > 1e-2          # the change shows
            previous = again
    jit = [k for k in kernels if k["type"] == dr.KernelType.JIT]
    assert new_kernels(jit) == []
    # The same rendering kernel each time (a value baked in as a literal would change its hash)
    assert {k["hash"] for k in jit if k["operation_count"] > 100} == {kernel["hash"]}


CASES = {
    "step_sphere_zero_gradient": dict(volume={"type": "implicit_sphere", "radius": R}),
    "radius_0": dict(volume={"type": "implicit_sphere", "radius": 0.0, "falloff": 0.1}),
    "radius_larger_than_box": dict(volume={"type": "implicit_sphere", "radius": 10.0, "falloff": 0.5},
                                   opacity="0 0, 1 3"),
    "light_along_the_view": dict(sun=None, extra={"bulb": {"type": "point", "position": CAM.tolist(),
                                                           "intensity": {"type": "rgb", "value": [9.0] * 3}}}),
    "light_opposite_the_view": dict(sun=-CAM / np.linalg.norm(CAM)),
    "grid_with_flat_regions": dict(volume=_sphere_grid(16, radius=0.5, falloff=0.05),
                                   opacity="0 0, 0.5 50, 1 50"),
}


@pytest.mark.parametrize("case", CASES)
def test_hard_cases_give_finite_pixels(case):
    c = dict(CASES[case])
    extra = {"sensor": _sensor(), **c.pop("extra", {})}
    scene = _sphere_scene(dict(k_a=0.2, k_d=0.7, k_s=0.5, shininess=0.0 if case == "light_along_the_view"
                               else 12.0), extra=extra, **c)
    img = np.array(mi.render(scene))
    assert np.isfinite(img).all()
    assert img.min() >= 0.0
    if case == "step_sphere_zero_gradient":
        # No gradient anywhere a sample lands: unshaded, the classified colour itself
        centre = img[14:18, 14:18].reshape(-1, 3)
        np.testing.assert_allclose(centre, np.broadcast_to(COLOUR, centre.shape), rtol=1e-5)
    if case == "radius_0":
        np.testing.assert_allclose(img.reshape(-1, 3), np.broadcast_to(AMBIENT, (32 * 32, 3)), rtol=1e-5)


def test_forward_differences_are_exact_on_a_linear_field_and_close_on_a_ball():
    """Both schemes recover a linear field's slope; on a sampled ball the forward
    scheme's normals stay within a few degrees (first order, three lookups)."""
    from mitvol.shading.gradient import gradient

    n = 32
    x = (np.arange(n) + 0.5) / n * 2 - 1
    Z, Y, X = np.meshgrid(x, x, x, indexing="ij")
    unit = mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)
    ramp = mi.load_dict({"type": "gridvolume", "to_world": unit,
                         "grid": mi.VolumeGrid((0.3 * X - 0.2 * Y + 0.5 * Z)[..., None].astype(np.float32))})
    p = mi.Point3f(np.random.default_rng(1).uniform(-0.8, 0.8, (3, 500)).astype(np.float32))
    it = dr.zeros(mi.Interaction3f)
    it.p = p
    for scheme in ("central", "forward"):
        g = np.array(gradient(ramp, p, scheme=scheme, value=ramp.eval_1(it)))
        np.testing.assert_allclose(g, np.array([[0.3], [-0.2], [0.5]]) * np.ones((1, 500)), atol=2e-4)

    R, w = 0.6, 0.2
    ball = mi.load_dict({"type": "gridvolume", "to_world": unit, "grid": mi.VolumeGrid(
        np.clip((R - np.sqrt(X**2 + Y**2 + Z**2)) / w, 0, 1)[..., None].astype(np.float32))})
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q = d * rng.uniform(R - w + 0.05, R - 0.05, 5000)[:, None]
    q_jit = mi.Point3f(q.T.astype(np.float32))
    it.p = q_jit
    angles = {}
    for scheme in ("central", "forward"):
        g = np.array(gradient(ball, q_jit, scheme=scheme, value=ball.eval_1(it))).T
        normal = -g / np.linalg.norm(g, axis=1, keepdims=True)
        angles[scheme] = np.degrees(np.arccos(np.clip((normal * d).sum(1), -1, 1)))
    assert angles["central"].mean() < 0.5 and angles["forward"].mean() < 3.0
    assert angles["forward"].mean() > angles["central"].mean()       # the price of three lookups


def test_unknown_gradient_scheme_is_refused_by_name():
    with pytest.raises(Exception, match='gradient = "sobel" is invalid'):   # wrapped by the loader
        mi.load_dict({"type": "blinn_phong", "gradient": "sobel"})
