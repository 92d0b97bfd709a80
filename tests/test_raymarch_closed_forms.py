"""``raymarch`` along chosen rays against closed forms computed in float64."""

import mitsuba as mi
import numpy as np
import pytest

from raytools import T, box_scene, chord_sensitivity, float32_rays, march, rays_through_box, slab_chord, to_matrix

TRANSFORMS = {
    "identity": T(),
    "scaled": T().translate([0.3, -0.2, 0.5]).scale([0.4, 1.3, 0.8]),
    "rotated": T().rotate([1.0, 1.0, 0.0], 30).scale([0.7, 0.5, 0.6]),   # unnormalised axis
    "oblique": T().translate([-1.0, 2.0, 0.5]).rotate([0.3, -0.5, 0.8], 137).scale([1.5, 0.2, 0.9]),
}


@pytest.mark.parametrize("name", TRANSFORMS)
def test_homogeneous_box_transmittance_is_exp_of_chord(name):
    to_world = TRANSFORMS[name]
    sigma = 0.9
    scene = box_scene({"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0}, to_world)
    o, d = rays_through_box(to_matrix(to_world), 4000, np.random.default_rng(7))
    L, _ = march(scene, o, d)
    expected = np.exp(-sigma * slab_chord(to_matrix(to_world), o, d))
    assert np.isfinite(L).all()
    # 1e-5 relative, plus what float32 ray origins cost near-grazing rays
    tol = expected * (1e-5 + sigma * chord_sensitivity(to_matrix(to_world), o, d))
    assert np.all(np.abs(L[:, 0] - expected) <= tol)
    assert np.mean(np.abs(L[:, 0] - expected) <= 1e-5 * expected) > 0.99


@pytest.mark.parametrize("name", ["identity", "oblique"])
def test_constant_grid_transmittance_is_exp_of_chord(name):
    # A grid of constant value, marched in many steps: each midpoint sample is exact.
    to_world = TRANSFORMS[name]
    sigma = 1.3
    grid = mi.VolumeGrid(np.full((5, 6, 7, 1), sigma, np.float32))
    medium = {"type": "heterogeneous", "albedo": 0.0,
              "sigma_t": {"type": "gridvolume", "grid": grid,
                          "to_world": to_world @ T().translate([-1, -1, -1]).scale(2)}}
    scene = box_scene(medium, to_world)
    o, d = rays_through_box(to_matrix(to_world), 2000, np.random.default_rng(3))
    L, _ = march(scene, o, d)
    expected = np.exp(-sigma * slab_chord(to_matrix(to_world), o, d))
    # Tens of float32 steps, each good to an ulp; float32 origins near grazing.
    tol = expected * (1e-5 + sigma * chord_sensitivity(to_matrix(to_world), o, d))
    assert np.all(np.abs(L[:, 0] - expected) <= tol)


def _ramp_scene(n, a, b, step):
    """σ(x) = a + b·x on the texel centres of an n-voxel grid along x of the unit box [0, 1]³."""
    x = (np.arange(n) + 0.5) / n
    data = np.broadcast_to((a + b * x)[None, None, :, None], (2, 2, n, 1)).astype(np.float32)
    to_world = T().translate([0.5, 0.5, 0.5]).scale(0.5)            # cube onto [0, 1]³
    medium = {"type": "heterogeneous", "albedo": 0.0,
              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(np.ascontiguousarray(data))}}
    return box_scene(medium, to_world, {"type": "raymarch", "jitter": False, "step_size": step})


def _ramp_optical_depth(n, a, b, o, d):
    """τ along rays through the unit box of the clamped trilinear ramp, in closed form.

    The interpolant is a + b·x between the first and last texel centres and constant
    (the edge voxel) outside them; along a ray x(t) = o_x + t·d_x is linear.
    """
    chord_t0, chord_t1 = [], []
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (0.0 - o) / d, (1.0 - o) / d
    t0 = np.maximum(np.nanmax(np.fmin(ta, tb), 1), 0)
    t1 = np.nanmin(np.fmax(ta, tb), 1)
    x0, x1 = o[:, 0] + t0 * d[:, 0], o[:, 0] + t1 * d[:, 0]
    lo, hi = 0.5 / n, 1.0 - 0.5 / n

    def F(x):   # ∫₀ˣ σ(x') dx' of the clamped ramp
        xc = np.clip(x, lo, hi)
        return ((a + b * lo) * (np.minimum(x, lo))
                + (a * (xc - lo) + 0.5 * b * (xc**2 - lo**2))
                + (a + b * hi) * np.maximum(x - hi, 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(np.abs(x1 - x0) > 1e-12,
                       (F(x1) - F(x0)) / (x1 - x0) * (t1 - t0),
                       (a + b * np.clip(x0, lo, hi)) * (t1 - t0))
    return np.where(t1 > t0, tau, 0.0)


def test_linear_ramp_converges_at_second_order():
    n, a, b = 16, 0.5, 3.0
    rng = np.random.default_rng(5)
    o = np.column_stack([np.full(400, -1.0), rng.uniform(0.1, 0.9, 400), rng.uniform(0.1, 0.9, 400)])
    d = np.column_stack([np.ones(400), rng.uniform(-0.3, 0.3, 400), rng.uniform(-0.3, 0.3, 400)])
    expected = np.exp(-_ramp_optical_depth(n, a, b, o, d))
    steps = [0.08, 0.04, 0.02, 0.01]
    errors = []
    for h in steps:
        L, _ = march(_ramp_scene(n, a, b, h), o, d)
        errors.append(np.abs(L[:, 0] - expected).max())
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    # Midpoint sampling: exact on each linear piece, O(h²) on the two steps that hold
    # a kink of the clamped interpolant.
    assert 1.7 < slope < 2.3, (errors, slope)
    assert errors[-1] < 1e-4


def test_linear_ramp_along_axis_at_fine_step_is_exact():
    n, a, b = 16, 0.5, 3.0
    o = np.array([[-1.0, 0.5, 0.5], [-1.0, 0.3, 0.7]])
    d = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    L, _ = march(_ramp_scene(n, a, b, 1.0 / 64), o, d)   # steps end on the kinks: exact
    expected = np.exp(-_ramp_optical_depth(n, a, b, o, d))
    np.testing.assert_allclose(L[:, 0], expected, rtol=2e-6)


def test_camera_inside_the_box():
    sigma = 0.7
    scene = box_scene({"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0})
    rng = np.random.default_rng(2)
    o = rng.uniform(-0.9, 0.9, (500, 3))
    d = rng.normal(size=(500, 3))
    L, _ = march(scene, o, d)
    np.testing.assert_allclose(L[:, 0], np.exp(-sigma * slab_chord(np.eye(4), o, d)), rtol=1e-5)


def test_sphere_boundary_uses_the_shapes_own_intersection():
    sigma, R = 1.1, 0.8
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "jitter": False},
        "ball": {"type": "sphere", "radius": R, "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0}},
        "env": {"type": "constant"}})
    b = np.linspace(0.0, 0.79, 60)                         # impact parameters
    o = np.column_stack([np.full(60, -3.0), b, np.zeros(60)])
    d = np.tile([1.0, 0.0, 0.0], (60, 1))
    L, _ = march(scene, o, d)
    np.testing.assert_allclose(L[:, 0], np.exp(-sigma * 2 * np.sqrt(R**2 - b**2)), rtol=1e-5)
    inside, _ = march(scene, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    assert inside[0, 0] == pytest.approx(np.exp(-sigma * R), rel=1e-5)


def test_overlapping_and_successive_volumes_add_optical_depths():
    A = T().scale([1.0, 0.5, 0.5])
    B = T().translate([0.5, 0.0, 0.0]).rotate([0, 0, 1], 20).scale([0.6, 0.6, 0.6])
    C = T().translate([4.0, 0.0, 0.0]).scale(0.5)           # behind the others, with a gap
    sig = {"A": 0.4, "B": 1.5, "C": 0.8}
    boxes = {k: {"type": "cube", "to_world": m, "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": sig[k], "albedo": 0.0}}
             for k, m in zip("ABC", (A, B, C))}
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "jitter": False},
                          "env": {"type": "constant"}, **boxes})
    rng = np.random.default_rng(11)
    o = np.column_stack([np.full(3000, -3.0), rng.uniform(-0.8, 0.8, (3000, 2))])
    d = np.column_stack([np.ones(3000), rng.uniform(-0.1, 0.1, (3000, 2))])
    L, _ = march(scene, o, d)
    tau = sum(sig[k] * slab_chord(to_matrix(m), o, d) for k, m in zip("ABC", (A, B, C)))
    np.testing.assert_allclose(L[:, 0], np.exp(-tau), rtol=2e-5)


def test_surface_inside_the_box_truncates_the_march():
    # An emitting plane at x = 0.25 inside the box: L = E·exp(-σ·(distance to the plane in the box)).
    sigma, E = 0.8, 3.0
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "jitter": False},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0}},
        "wall": {"type": "rectangle", "to_world": T().translate([0.25, 0, 0]).rotate([0, 1, 0], -90).scale(3),
                 "bsdf": {"type": "diffuse", "reflectance": 0.0},
                 "emitter": {"type": "area", "radiance": E}}})
    rng = np.random.default_rng(4)
    o = np.column_stack([np.full(500, -3.0), rng.uniform(-0.9, 0.9, (500, 2))])
    d = np.column_stack([np.ones(500), rng.uniform(-0.2, 0.2, (500, 2))])
    o, d = float32_rays(o, d)
    t_wall = (0.25 - o[:, 0]) / d[:, 0]
    L, _ = march(scene, o, d)
    expected = E * np.exp(-sigma * slab_chord(np.eye(4), o, d, t_max=t_wall))
    np.testing.assert_allclose(L[:, 0], expected, rtol=1e-5)


def test_nested_integrator_renders_what_lies_behind():
    # Behind the box an emitting, black wall: `path` nested gives E·T like the default.
    sigma, E = 0.6, 2.0
    def scene(integrator):
        return mi.load_dict({
            "type": "scene", "integrator": integrator,
            "box": {"type": "cube", "bsdf": {"type": "null"},
                    "interior": {"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0}},
            "wall": {"type": "rectangle", "to_world": T().translate([3, 0, 0]).rotate([0, 1, 0], -90).scale(5),
                     "bsdf": {"type": "diffuse", "reflectance": 0.0},
                     "emitter": {"type": "area", "radiance": E}}})
    o = np.column_stack([np.full(200, -3.0), np.linspace(-1.5, 1.5, 200), np.zeros(200)])
    d = np.tile([1.0, 0.0, 0.0], (200, 1))
    expected = E * np.exp(-sigma * slab_chord(np.eye(4), o, d))
    for integ in ({"type": "raymarch", "jitter": False},
                  {"type": "raymarch", "jitter": False, "nested": {"type": "path", "max_depth": 3}}):
        L, _ = march(scene(integ), o, d)
        np.testing.assert_allclose(L[:, 0], expected, rtol=1e-5)


def test_early_termination_error_is_bounded_by_remaining_transmittance():
    grid = mi.VolumeGrid(np.random.default_rng(0).uniform(0, 6, (8, 8, 8, 1)).astype(np.float32))
    medium = {"type": "heterogeneous", "albedo": 0.0, "sigma_t": {"type": "gridvolume", "grid": grid,
              "to_world": T().translate([-1, -1, -1]).scale(2)}}
    o, d = rays_through_box(np.eye(4), 2000, np.random.default_rng(1))
    full, _ = march(box_scene(medium, integrator={"type": "raymarch", "jitter": False,
                                                  "opacity_threshold": 1.0, "aovs": "n:steps"}), o, d)
    for thr in (0.9, 0.99):
        L, (n,) = march(box_scene(medium, integrator={"type": "raymarch", "jitter": False,
                                                      "opacity_threshold": thr, "aovs": "n:steps"}), o, d)
        # Stopping at T ≤ 1 - thr omits at most that much background.
        assert np.all(L[:, 0] - full[:, 0] <= (1 - thr) + 1e-6)
        assert np.all(L[:, 0] >= full[:, 0] - 1e-6)
