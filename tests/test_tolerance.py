"""raymarch's ``tolerance``: the step and the opacity threshold chosen for a requested
largest pixel error, against the float64 reference (pixel centres, jitter off).

The benchmark (benchmarks/accuracy/tolerance.py) runs the same contract on the
full-size scenes with times; here small versions of its scenes and hard cases."""

import math
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from benchmarks.accuracy import references, scenes
from benchmarks.accuracy.tolerance import SMALL, TOLERANCES, errors
from conftest import new_kernels
from mitvol import classified_volume, datasets
from mitvol import reference as R
from mitvol.integrators import probes
from mitvol.io.finite import filled, nonfinite_fill
from mitvol.integrators import tolerance as tol
from raytools import T, float32_rays, march, to_matrix

WIDTH = 32


@pytest.fixture(scope="module")
def contract():
    """Per small scene and tolerance: what :func:`errors` measured (or the refusal)."""
    out = {}
    for name, n in SMALL.items():
        scene = scenes.make(name, n)
        ref = references.centre(scene, WIDTH)
        for t in TOLERANCES:
            try:
                out[name, t] = errors(scene, WIDTH, t, ref, factors=(2.0, 4.0))
            except Exception as e:           # mi.render wraps the integrator's ValueError
                cause = e.__cause__ or e
                out[name, t] = {"refused": str(cause)}
    return out


def test_the_error_is_within_the_tolerance_on_every_small_benchmark_scene(contract):
    for (name, t), r in contract.items():
        if "refused" in r:
            # Only below the float32 floor of the scene's bound, with the least it can take
            assert t == 1e-4 and "below its float32 floor" in r["refused"], (name, t, r)
            continue
        assert r["finite"], (name, t)
        assert r["max_error"] <= t, (name, t, r["max_error"])
        assert r["max_error"] <= r["bound"], (name, t)
    refused = {name for (name, t), r in contract.items() if "refused" in r}
    # Measured: the bound's float32 floor refuses 1e-4 on marschner_lobb, ct_like and
    # dense (a level's crossings per brick bounded, not taken as one)
    assert refused <= {"marschner_lobb", "ct_like", "dense"}, refused


def test_the_step_is_not_needlessly_small_where_the_bound_is_tight(contract):
    # transmittance: a grid medium (no transfer function: no kinks) whose bound is its
    # end terms and the clamped half voxels' kinks: twice the chosen step reaches at
    # least half the tolerance (measured 1.8, 0.88 and 1.2 times it)
    for t in TOLERANCES:
        r = contract["transmittance", t]
        assert r["by_hand"][2.0] >= 0.5 * t, (t, r)
        assert r["by_hand"][4.0] > r["by_hand"][2.0] > r["max_error"], (t, r)


def test_the_probes_lengthen_the_step_where_the_bound_is_loose(contract):
    # The a-priori bound's step is 4-25x below the largest that meets the tolerance on
    # these scenes; the probes take a step at least twice the bound's (measured 4.7-9.5x
    # at 32x32 pixels), and the errors stay within the tolerance (the test above)
    for name in ("marschner_lobb", "ct_like", "dense"):
        for t in (1e-2, 1e-3):
            r = contract[name, t]
            assert r["step"] >= 2.0 * r["bound_step"], (name, t, r)
            assert r["estimate"] <= t, (name, t, r)


def test_a_homogeneous_box_takes_one_exact_step_and_the_threshold_alone(contract):
    for t in TOLERANCES:
        r = contract["homogeneous", t]
        assert r["step"] == np.inf and r["max_error"] < 1e-5
        assert r["threshold"] == pytest.approx(1.0 - tol.TERMINATION_SHARE * t, rel=1e-6)


# ------------------------------------------------------------------ hard cases

BOX = T().translate([0.1, -0.05, 0.2]).rotate([0, 0, 1], 20).scale([0.9, 0.7, 0.8])
SHAPE = (21, 27, 23)
COLOUR = ([0.0, 0.5, 1.0], [[0.1, 0.3, 1.0], [1.0, 0.9, 0.3], [1.0, 0.2, 0.1]])


def smooth_field():
    axes = [(np.arange(n) + 0.5) / n * 2 - 1 for n in SHAPE]
    z, y, x = np.meshgrid(*axes, indexing="ij")
    return (0.5 + 0.35 * np.sin(2.1 * x + 0.7) * np.cos(1.7 * y - 0.3) * np.cos(1.3 * z + 0.2)).astype(np.float32)


def rays(box, n=300, seed=3):
    rng = np.random.default_rng(seed)
    m = to_matrix(box)
    dirs = rng.normal(size=(n, 3))
    o = m[:3, 3] + 3 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    return float32_rays(o, rng.uniform(-0.8, 0.8, (n, 3)) @ m[:3, :3].T + m[:3, 3] - o)


def tf_dict(opacity, colour=COLOUR):
    return {"type": "piecewise",
            "colour": ", ".join(f"{a} {' '.join(map(str, b))}" for a, b in zip(*colour)),
            "opacity": ", ".join(f"{a} {b}" for a, b in zip(*opacity))}


def hard_case(data, opacity, tolerance, box=BOX, o=None, d=None):
    """Max error and the chosen step of ``tolerance`` on ``data`` under ``opacity``."""
    if o is None:
        o, d = rays(box)
    ref = R.integrate(R.ClassifiedMedium(data, to_matrix(box), R.TransferFunction(*opacity, *COLOUR),
                                         data_range=(0, 1)), o, d, background=1.0)
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "tolerance": tolerance},
                       "box": classified_volume(data, tf_dict(opacity), to_world=box, value_range=(0, 1)),
                       "env": {"type": "constant", "radiance": 1.0}})
    L, _ = march(sc, o, d)
    assert np.all(np.isfinite(L))
    return float(np.abs(L - ref.L).max()), sc.integrator().choice


@pytest.mark.parametrize("tolerance", [1e-2, 1e-3])
def test_thirty_control_points(tolerance):
    x = np.linspace(0, 1, 30)
    e, choice = hard_case(smooth_field(), (x.tolist(), (2.0 + 1.5 * np.sin(9 * x)).tolist()), tolerance)
    assert e <= tolerance, (e, choice)


def test_a_step_transfer_function():
    # A jump of the extinction (two points at 0.5) makes the midpoint rule first order
    # there: the bound's b·Δ term, with up to CROSSINGS_PER_BRICK crossings of the jump
    # per brick. At 1e-2 the step it needs is so small that float32 round-off over its
    # many steps would exceed the tolerance: refused, with the least tolerance the bound
    # reaches (measured 0.0143)
    step = ([0.0, 0.5, 0.5, 1.0], [0.1, 0.1, 6.0, 6.0])
    e, choice = hard_case(smooth_field(), step, 5e-2)
    assert choice.b > 0.0 and e <= 5e-2, (e, choice)
    with pytest.raises(ValueError, match=r"tolerance = 0.01 is invalid for this scene: below its float32 floor "
                                         r"\(the bound reaches .* at best\): expected tolerance >= "):
        hard_case(smooth_field(), step, 1e-2)


def test_data_exactly_at_a_control_point_over_whole_steps():
    # Half the box holds exactly 0.47, a control point of the spike's foot, for many steps
    data = smooth_field()
    data[:, :, : SHAPE[2] // 2] = np.float32(0.47)
    spike = ([0.0, 0.47, 0.5, 0.53, 1.0], [0.2, 0.2, 25.0, 0.2, 0.2])
    e, choice = hard_case(data, spike, 1e-2)
    assert e <= 1e-2, (e, choice)


def test_rays_grazing_a_brick():
    # One brick column of 8 voxels holds a bump, the rest is empty (skipped); rays run in
    # the plane of the brick's face and a float32 ulp either side of it, and along its edge
    n = 32
    c = (np.arange(n) + 0.5) / n * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    data = np.where((x > -0.5) & (x < 0.0), np.exp(-((x + 0.25) ** 2 + y ** 2 + z ** 2) / 0.05), 0.0)
    data = data.astype(np.float32)
    face = np.float32(-0.5)
    offsets = [np.nextafter(face, np.float32(-1)), face, np.nextafter(face, np.float32(1))]
    heights = np.linspace(-0.9, 0.9, 40)
    o = np.array([[f, h, -3.0] for f in offsets for h in heights] + [[f, -0.5, -3.0] for f in offsets], np.float64)
    d = np.tile([0.0, 0.0, 1.0], (len(o), 1))
    opacity = ([0.0, 0.05, 1.0], [0.0, 0.0, 8.0])
    e, choice = hard_case(data, opacity, 1e-3, box=T(), o=o, d=d)
    assert e <= 1e-3, (e, choice)


# ------------------------------------------------------------------ parameters

def _scene(integrator, medium_tf=None):
    data = smooth_field()
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "id": "integrator", **integrator},
        "sensor": {"type": "perspective", "to_world": T().look_at([0, -3, 0.5], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16}},
        "box": classified_volume(data, medium_tf or tf_dict(([0.0, 0.5, 1.0], [0.5, 4.0, 1.0])), to_world=BOX,
                                 value_range=(0, 1)),
        "env": {"type": "constant", "radiance": 1.0}})


def test_edits_of_the_tolerance_and_the_transfer_function_choose_again_and_compile_nothing(kernel_history):
    sc = _scene({"tolerance": 1e-2})
    params = mi.traverse(sc)
    mi.render(sc, spp=1)
    integrator = sc.integrator()
    first = (integrator.choice.step, integrator.choice.threshold)
    assert float(params["integrator.step_size"][0]) == pytest.approx(first[0], rel=1e-6)
    key = next(k for k in params.keys() if k.endswith("opacity_values"))
    params["integrator.tolerance"] = 1e-3
    params.update()
    with kernel_history() as kernels:
        mi.render(sc, spp=1)
    second = (integrator.choice.step, integrator.choice.threshold)
    params[key] = mi.Float([0.5, 12.0, 1.0])     # a steeper transfer function
    params.update()
    with kernel_history() as more:
        mi.render(sc, spp=1)
    third = integrator.choice.step
    params[key] = mi.Float([0.5, 10.0, 1.0])
    params.update()
    with kernel_history() as again:
        mi.render(sc, spp=1)
    # Nothing of the render compiles: not the marching kernel (256 lanes here), not the
    # film's. The medium's evaluation of its breakpoint table (2 × 3 lanes, also
    # integration = "segments"'s) is built anew after a transfer-function edit and
    # Dr.Jit orders its inputs by variable index, so it comes in two variants, compiled
    # once each (measured: either edit, or from the disk cache)
    for history in (kernels, more, again):
        assert all(k["size"] <= 6 for k in new_kernels(history)), [k["size"] for k in new_kernels(history)]
    assert second[0] < first[0] and second[1] > first[1]
    assert third < integrator.choice.step < second[0]     # peaks 12, 10, 4
    assert float(params["integrator.step_size"][0]) == pytest.approx(integrator.choice.step, rel=1e-6)


@pytest.mark.parametrize("props, match", [
    ({"tolerance": 1e-2, "step_size": 0.01}, "step_size = 0.01 and tolerance = 0.01 are both given"),
    ({"tolerance": 1e-2, "opacity_threshold": 0.99}, "opacity_threshold = 0.99 and tolerance = 0.01 are both given"),
    ({"tolerance": 1e-2, "jitter": True}, "jitter = true with tolerance"),
    ({"tolerance": 1e-6}, r"tolerance = 1e-06 is invalid: expected a value in \[1e-05, 1\)"),
    ({"tolerance": 0.0}, "tolerance = 0.0 is invalid"),
    ({"tolerance": 1e-2, "integration": "segments"}, 'chooses the step of mode = "composite", integration = "midpoint"'),
    ({"tolerance": 1e-2, "mode": "mip"}, 'found mode = "mip"'),
])
def test_refusals_name_the_parameter(props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "raymarch", **props})


def test_a_scene_with_a_visible_surface_is_refused():
    sc = _scene({"tolerance": 1e-2})
    wall = mi.load_dict({"type": "scene", "wall": {"type": "rectangle", "to_world": T().translate([0, 2, 0])}})
    scene = mi.load_dict({"type": "scene", "integrator": sc.integrator(), "box": sc.shapes()[0],
                          "wall": wall.shapes()[0], "env": {"type": "constant", "radiance": 1.0}})
    with pytest.raises(ValueError, match="tolerance = 0.01 bounds volumes before an environment: the scene has "
                                         "visible surfaces"):
        scene.integrator().prepare_scene(scene)


def test_the_chosen_step_is_not_edited_by_hand():
    sc = _scene({"tolerance": 1e-2})
    params = mi.traverse(sc)
    params["integrator.step_size"] = 0.01
    with pytest.raises(ValueError, match="step_size is chosen by tolerance = 0.01: expected no edit"):
        params.update()


def test_the_slope_bound_of_constant_data_and_of_a_ramp():
    # G of the trilinear interpolant: 0 for constant data; a ramp of k per voxel along x
    # in a box of 16 voxels over 2 units has slope k/(2/16), also along a rotated box
    box = np.eye(4)
    assert np.all(tol.value_slopes(np.full((16, 16, 16), 0.3), box) == 0.0)
    ramp = np.broadcast_to(0.01 * np.arange(16.0), (16, 16, 16))
    assert tol.value_slopes(ramp, box).max() == pytest.approx(0.01 / (2.0 / 16), rel=1e-12)
    assert tol.value_slopes(ramp, to_matrix(T().rotate(list(np.array([1, 2, 3]) / np.sqrt(14)), 40))).max() == pytest.approx(0.08, rel=1e-6)
    pieces, points = tol.tf_pieces([0.0, 0.5, 0.5, 1.0], [0.1, 0.1, 6.0, 6.0], np.ones((4, 3)))
    assert points[1].tolist() == [0.5, 0.0, 0.0, pytest.approx(5.9), 0.0]    # a jump, no kink
    pieces, points = tol.tf_pieces([0.2, 0.6], [0.0, 2.0], np.zeros((2, 3)))
    assert pieces[:, 2].tolist() == [0.0, 5.0, 0.0] and points[:, 1].tolist() == [0.0, 5.0, 5.0, 0.0]


def test_line_sums_from_outside_start_at_the_grids_faces():
    # One brick of 1 at the centre of 5³ bricks of σ_min = 1, bricks of unit size: from
    # anywhere a line starts on it (1); from outside it lies two bricks in, behind e^-2
    # along an axis (e^-2√2, e^-2√3 along the diagonals)
    hot = np.zeros((5, 5, 5))
    hot[2, 2, 2] = 1.0
    σ = np.ones((5, 5, 5))
    assert tol.line_maxima([hot], [], σ, np.eye(3))[0] == pytest.approx(1.0, rel=1e-12)
    assert tol.line_maxima([hot], [], σ, np.eye(3), from_outside=True)[0] == pytest.approx(np.exp(-2.0), rel=1e-12)


def test_opacity_given_as_alpha():
    # opacity_unit = "alpha": σ = -ln(1 - α)/Δt₀ of a linear α is steeper than its
    # chord between the control points; the bound samples it
    opacity = ([0.0, 0.4, 1.0], [0.0, 0.0, 0.9])
    tf = dict(tf_dict(opacity), opacity_unit="alpha", unit_distance=0.05)
    o, d = rays(BOX)
    data = smooth_field()
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "tolerance": 1e-3},
                       "box": classified_volume(data, tf, to_world=BOX, value_range=(0, 1)),
                       "env": {"type": "constant", "radiance": 1.0}})
    L, _ = march(sc, o, d)
    errors = []
    for n in (401, 1601):           # the reference's TF: the extinction sampled at n points
        u = np.linspace(0, 1, n)
        σ = -np.log1p(-np.interp(u, *opacity)) / 0.05
        ref = R.integrate(R.ClassifiedMedium(data, to_matrix(BOX), R.TransferFunction(u, σ, *COLOUR),
                                             data_range=(0, 1)), o, d, background=1.0)
        errors.append(np.abs(L - ref.L).max())
    assert errors[1] <= 1e-3 and abs(errors[1] - errors[0]) < 1e-4      # the reference's own error apart


def test_a_camera_inside_the_volume():
    # Rays start inside: the bound's end terms are taken over the whole volume, not its
    # faces (a smaller step than for the same volume seen from outside)
    data = smooth_field()
    opacity = ([0.0, 0.5, 1.0], [2.0, 9.0, 3.0])
    choices = []
    for eye in ([0.1, -3.0, 0.2], [0.1, -0.05, 0.2]):
        sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "tolerance": 1e-3},
                           "sensor": {"type": "perspective", "to_world": T().look_at(eye, [0.1, 2, 0.2], [0, 0, 1])},
                           "box": classified_volume(data, tf_dict(opacity), to_world=BOX, value_range=(0, 1)),
                           "env": {"type": "constant", "radiance": 1.0}})
        rng = np.random.default_rng(5)
        o = np.tile(eye, (200, 1))
        d = rng.normal(size=(200, 3))
        o, d = float32_rays(o, d)
        L, _ = march(sc, o, d)
        ref = R.integrate(R.ClassifiedMedium(data, to_matrix(BOX), R.TransferFunction(*opacity, *COLOUR),
                                             data_range=(0, 1)), o, d, background=1.0)
        choices.append(sc.integrator().choice)
        assert np.abs(L - ref.L).max() <= 1e-3
    assert choices[1].step < choices[0].step, choices
    # The probes start outside: a camera inside takes the bound's step alone
    assert choices[1].probed is None and choices[1].step == choices[1].bound_step


def test_an_rgb_grid_medium_before_an_environment_map():
    # Mitsuba's heterogeneous medium with per-channel extinction, and an envmap whose
    # brightest texel bounds the background
    rng = np.random.default_rng(2)
    axes = [(np.arange(n) + 0.5) / n * 2 - 1 for n in SHAPE]
    z, y, x = np.meshgrid(*axes, indexing="ij")
    base = np.exp(-2.0 * (x * x + y * y + z * z))
    data = np.stack([base, base ** 2, 0.5 * base], -1).astype(np.float32)
    box = to_matrix(BOX)
    texels = rng.uniform(0.2, 1.5, (16, 32, 3)).astype(np.float32)
    env = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(texels)})
    grid = {"type": "gridvolume", "grid": mi.VolumeGrid(data), "to_world": T(R.default_grid_to_world(box))}
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "tolerance": 1e-3},
                       "box": {"type": "cube", "to_world": BOX, "bsdf": {"type": "null"},
                               "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0, "sigma_t": grid}},
                       "env": env})
    o, d = rays(BOX)
    L, _ = march(sc, o, d)
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    si.wi = mi.Vector3f(*(-d.T.astype(np.float32)))
    background = np.array(sc.environment().eval(si)).T
    ref = R.integrate(R.GridMedium(data, box, 3.0), o, d, background=background)
    choice = sc.integrator().choice
    assert choice.C == pytest.approx(float(texels.max()), rel=1e-6)
    assert np.abs(L - ref.L).max() <= 1e-3, (np.abs(L - ref.L).max(), choice)


def test_a_gradient_with_tolerance_is_the_one_at_the_chosen_step():
    # Where gradients stop (docs/inverse.md): what tolerance chooses, the step and the
    # threshold, is not differentiated; a gradient render marches the chosen step (held:
    # the choice is made again only from new values). The gradient of J = Σ w·L with
    # respect to the opacity values, against central differences of the float64
    # reference on the same pixel-centre rays. The dense blobs made thinner, so that no
    # ray reaches the threshold: a ray that stops early has a gradient that misses how
    # the stop moves (the image jumps there)
    import dataclasses

    dense = scenes.make("dense", 24)
    base = dataclasses.replace(dense, medium=dataclasses.replace(dense.medium, opacity=((0.0, 0.4), (0.3, 2.0),
                                                                                         (1.0, 6.0))))
    width = 16
    sc = base.load({"type": "raymarch", "tolerance": 1e-3}, {"type": "stratified", "sample_count": 1,
                                                             "jitter": False}, width)
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("opacity_values"))
    mi.render(sc)
    chosen = sc.integrator().choice
    ref = references.centre(base, width)
    w = np.random.default_rng(8).uniform(0.5, 1.5, ref.L.shape) * ref.mask[..., None]
    dr.enable_grad(params[key])
    params.update()
    image = mi.render(sc, params, spp=1)
    dr.backward(dr.sum(mi.TensorXf(w.astype(np.float32)) * image, axis=None))
    grad = np.array(dr.grad(params[key]), np.float64)
    assert sc.integrator().choice.step == chosen.step
    h = 0.05
    for k, (u, σ) in enumerate(base.medium.opacity):
        J = []
        for sign in (1.0, -1.0):
            opacity = tuple((a, b + sign * h if i == k else b) for i, (a, b) in enumerate(base.medium.opacity))
            variant = dataclasses.replace(base, medium=dataclasses.replace(base.medium, opacity=opacity))
            J.append(float(np.sum(w * references.centre(variant, width).L)))
        fd = (J[0] - J[1]) / (2.0 * h)
        # measured: within 5e-4 of the differences (19.905 against 19.914, 5.1786 against 5.1801)
        assert abs(grad[k] - fd) <= 2e-3 * abs(fd), (k, grad[k], fd)


def _trilinear_along(v, box, p):
    """The edge-clamped trilinear interpolant of ``v`` (z, y, x) at world points ``p``
    of the box ``box·[-1, 1]³`` the grid fills (float64, numpy: independent of the renderer)."""
    local = (p - box[:3, 3]) @ np.linalg.inv(box[:3, :3]).T
    n = np.array(v.shape[::-1], np.float64)
    g = np.clip((local + 1.0) * 0.5 * n - 0.5, 0.0, n - 1.0)       # clamped: constant in the half voxels
    i0 = np.minimum(np.floor(g).astype(int), np.array(v.shape[::-1]) - 2).clip(0)
    f = g - i0
    out = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                idx = np.minimum(i0 + [dx, dy, dz], np.array(v.shape[::-1]) - 1)
                w = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1]) * (f[:, 2] if dz else 1 - f[:, 2])
                out = out + w * v[idx[:, 2], idx[:, 1], idx[:, 0]]
    return out


@pytest.mark.parametrize("box", [np.eye(4), to_matrix(BOX)], ids=["unit", "rotated"])
def test_the_crossings_slopes_are_within_their_bound(box):
    # Along random whole chords of a brick of rough data: the largest slope is at most
    # G, the slope's total variation at most V, and the slopes at a level's crossings sum
    # to at most G + V/2 (measured numerically on 40,001 points per chord)
    rng = np.random.default_rng(11)
    v = rng.uniform(0.0, 1.0, (13, 11, 17))
    G, V = tol.value_slopes(v, box), tol.slope_variations(v, box)
    n = np.array(v.shape[::-1], np.float64)
    worst = [0.0, 0.0, 0.0]
    for brick in ((0, 0, 0), (1, 1, 2)):                     # (z, y, x); (1, 1, 2): a partial brick
        lo = np.array(brick[::-1]) * 8 - 0.5
        hi = np.minimum(lo + 8.0, n - 0.5)
        for _ in range(20):
            # A whole chord of the brick (index coordinates): through a random point, in a
            # random direction, to the brick's faces
            c, d = rng.uniform(lo, hi), rng.normal(size=3)
            with np.errstate(divide="ignore"):
                t0, t1 = (lo - c) / d, (hi - c) / d
            a, b = c + np.max(np.minimum(t0, t1)) * d, c + np.min(np.maximum(t0, t1)) * d
            pa, pb = ((x + 0.5) / n * 2.0 - 1.0 for x in (a, b))
            pa, pb = (box[:3, :3] @ x + box[:3, 3] for x in (pa, pb))
            length = np.linalg.norm(pb - pa)
            t = np.linspace(0.0, length, 40001)
            s = _trilinear_along(v, box, pa + np.outer(t / length, pb - pa))
            slope = np.diff(s) / np.diff(t)
            level = np.median(s)
            crossing = np.nonzero(np.diff(np.sign(s - level)) != 0)[0]
            g, var = G[brick], V[brick]
            worst[0] = max(worst[0], np.abs(slope).max() / g)
            worst[1] = max(worst[1], np.abs(np.diff(slope)).sum() / var)
            worst[2] = max(worst[2], np.abs(slope[crossing]).sum() / (g + 0.5 * var))
    # measured: at most 0.69, 0.11 and 0.057 of the bounds (rough data: the largest second
    # differences stand for every face)
    assert max(worst) <= 1.0 + 1e-9, worst
    assert worst[0] > 0.3 and worst[1] > 0.05 and worst[2] > 0.02, worst    # the chords reach the bounds' scale


# ------------------------------------------------------------------ the probes

def test_probe_rays_start_outside_and_cross_the_box():
    lo, hi = np.array([-0.3, -1.0, 0.2]), np.array([0.5, 0.1, 0.4])       # a flat, off-centre box
    ray, _ = probes.probe_rays(lo, hi, directions=12, per_side=9)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    assert o.shape == d.shape == (12 * 81, 3)
    # One direction per bundle, those of the Fibonacci lattice (in_view's)
    assert np.allclose(d, np.repeat(probes.fibonacci_directions(12), 81, axis=0), atol=1e-6)
    assert np.all(np.any((o < lo) | (o > hi), axis=1))                    # every origin outside
    with np.errstate(divide="ignore", invalid="ignore"):                  # the slab test, float64
        t0, t1 = (lo - o) / d, (hi - o) / d
    near = np.nanmax(np.minimum(t0, t1), axis=1)
    far = np.nanmin(np.maximum(t0, t1), axis=1)
    hit = near < far
    # The rays of a direction cover the box's outline seen along it: at least a third
    # of each bundle hits it (a hexagon in its bounding rectangle), none in front of
    # the origin
    assert np.all(hit.reshape(12, -1).mean(axis=1) >= 1 / 3), hit.reshape(12, -1).mean(axis=1)
    assert np.all(near[hit] > 0.0)


def test_the_probe_directions_cover_the_sphere():
    for n in (8, 32, 64):
        w = probes.fibonacci_directions(n)
        assert np.allclose(np.linalg.norm(w, axis=1), 1.0) and np.linalg.norm(w.mean(axis=0)) < 0.05
    # Every direction is within the covering angle of one of them (a fresh sample)
    x = np.random.default_rng(11).normal(size=(5000, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    nearest = np.arccos(np.clip((x @ probes.PROBE_DIRECTIONS.T).max(axis=1), -1, 1))
    assert nearest.max() <= probes.COVERING
    assert probes.in_view(probes.PROBE_DIRECTIONS[3], 0.0)[3]


def test_lengthen_takes_the_largest_step_every_smaller_one_meets():
    # diff = c_k·h² per direction k, allowed 1: MARGIN·c·h² <= 1 holds for the smaller
    # candidates of c = 0.1 and 0.4 (fewer), and for none of c = 100
    steps = probes.FACTOR ** np.arange(1, 12)
    c = np.array([0.1, 100.0, 0.4])
    diffs = np.zeros((len(steps), probes.DIRECTIONS))
    diffs[:, :3] = c * steps[:, None] ** 2
    table = probes.Table(steps, diffs)

    def taken(*k):
        mask = np.zeros(probes.DIRECTIONS, bool)
        mask[list(k)] = True
        return mask

    def largest(cc):
        ok = probes.MARGIN * cc * steps ** 2 <= 1.0
        assert ok[0] and not ok[-1]                  # the test's candidates bracket it
        return steps[ok].max()

    step, measured = probes.lengthen(table, 1.0, 1.0, taken(0))
    assert step == largest(0.1) and measured == pytest.approx(0.1 * step ** 2)
    assert probes.lengthen(table, 1.0, 1.0, taken(0, 1)) == (1.0, None)   # the bound's step
    assert probes.lengthen(table, 1.0, 1.0, taken(0, 2))[0] == largest(0.4) < largest(0.1)
    assert probes.lengthen(table, 1.0, 1.0, taken(5))[0] == steps[-1]     # all 0: the largest
    diffs[2, 0] = np.nan                                                   # a NaN fails its step
    assert probes.lengthen(table, 1.0, 1e9, taken(0))[0] == steps[1]


def test_refine_bisects_to_the_largest_step_that_meets_it():
    # Probe radiance off its reference by c·h² on direction 0's rays: the largest step
    # with MARGIN·c·h² <= allowed is sqrt(allowed / (MARGIN·c)); the candidates find it
    # within FACTOR, the two bisections within FACTOR^(1/4), never above it
    rays = probes.RAYS_PER_SIDE ** 2
    c, allowed = 0.3, 1.0
    reference = np.zeros((probes.DIRECTIONS * rays, 3))

    def radiance(h, **_):
        L = reference.copy()
        L[:rays] = c * h * h
        return L

    table = probes.measure(radiance, 1.0, 100.0, 1e-6, allowed)     # the reference step's error: 3e-13
    taken = np.zeros(probes.DIRECTIONS, bool)
    taken[:2] = True
    exact = math.sqrt(allowed / (probes.MARGIN * c))
    coarse, _ = probes.lengthen(table, 1.0, allowed, taken)
    fine, measured = probes.refine(radiance, table, 1.0, allowed, taken)
    assert exact / probes.FACTOR < coarse <= fine <= exact
    assert fine > exact / probes.FACTOR ** 0.25 and measured == pytest.approx(c * fine * fine)
    # The table goes on while a direction passes (here those without error): up to the
    # largest step allowed
    assert 100.0 / probes.FACTOR < table.steps[-1] <= 100.0
    # ... and stops at the first candidate where none does
    everywhere = probes.measure(lambda h, **_: reference + c * h * h, 1.0, 100.0, 1e-6, allowed)
    assert everywhere.steps[-1] > exact >= everywhere.steps[-2]


def test_a_camera_move_picks_from_the_probes_and_renders_none(kernel_history):
    sc = _scene({"tolerance": 1e-2})
    mi.render(sc, spp=1)
    integrator = sc.integrator()
    first = integrator.choice
    assert first.step > first.bound_step and first.probe_s > 0.0
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("to_world") and "sensor" in k.lower()
               or k == "PerspectiveCamera.to_world")
    n_probes = probes.DIRECTIONS * probes.RAYS_PER_SIDE ** 2

    def move(eye):
        before = probes.in_view(*probes.view_cone(sc.sensors()[0]))
        params[key] = mi.ScalarTransform4f().look_at(eye, [0, 0, 0], [0, 0, 1])
        params.update()
        with kernel_history() as kernels:
            image = np.array(mi.render(sc, spp=1))
        assert np.all(np.isfinite(image))
        assert integrator.choice.bound_step == first.bound_step <= integrator.choice.step
        same = np.array_equal(before, probes.in_view(*probes.view_cone(sc.sensors()[0])))
        return same, sum(k["size"] == n_probes for k in kernels if k["type"] == dr.KernelType.JIT)

    # A small move keeps the directions the camera stands for: no probe renders
    assert move([0.05, -3, 0.5]) == (True, 0)
    # Another view takes other directions: the table is kept, at most the bisections render
    same, renders = move([2.5, 1.0, 1.5])
    assert not same and renders <= probes.REFINE


def test_the_probes_tables_kept_are_bounded():
    # Each table holds its reference render: a viewer's many edits must not pile them up
    from mitvol.integrators.raymarch import PROBE_TABLES
    sc = _scene({"tolerance": 1e-2})
    params = mi.traverse(sc)
    for t in np.geomspace(1e-2, 2e-3, PROBE_TABLES + 3):
        params["integrator.tolerance"] = float(t)
        params.update()
        mi.render(sc, spp=1)
        assert sc.integrator().choice.probed is not None
    assert len(sc.integrator()._tol.probed) == PROBE_TABLES


def test_the_same_scene_loaded_again_compiles_no_probe_kernel(kernel_history):
    # The probe rays are traced from the lanes' indices, not made as arrays, so their
    # kernels do not depend on the order in which a new load allocates its variables
    # (the viewer loads a scene again to switch the tolerance on)
    mi.render(_scene({"tolerance": 3e-3}), spp=1)
    with kernel_history() as kernels:
        mi.render(_scene({"tolerance": 3e-3}), spp=1)
    n_probes = probes.DIRECTIONS * probes.RAYS_PER_SIDE ** 2
    assert not [k for k in new_kernels(kernels) if k["size"] == n_probes]


def _seen_from(eye, data, opacity, tolerance, value_range, box=BOX, n=300, seed=4):
    """``hard_case`` for a camera outside at ``eye`` (the probes lengthen the step): the
    largest error over ``n`` rays from the eye through the volume's inner part, and the
    choice."""
    rng = np.random.default_rng(seed)
    m = to_matrix(box)
    o, d = float32_rays(np.tile(eye, (n, 1)), rng.uniform(-0.6, 0.6, (n, 3)) @ m[:3, :3].T + m[:3, 3] - eye)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # the fill's warning, as the medium's below
        ref_data = filled(data, nonfinite_fill(data, "the test's data")) if not np.all(np.isfinite(data)) else data
    ref = R.integrate(R.ClassifiedMedium(ref_data, m, R.TransferFunction(*opacity, *COLOUR), data_range=value_range),
                      o, d, background=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # the non-finite voxels' warning
        sc = mi.load_dict({
            "type": "scene", "integrator": {"type": "raymarch", "tolerance": tolerance},
            "sensor": {"type": "perspective", "fov": 45,
                       "to_world": T().look_at(list(eye), list(m[:3, 3]), [0, 0, 1])},
            "box": classified_volume(data, tf_dict(opacity), to_world=box, value_range=value_range),
            "env": {"type": "constant", "radiance": 1.0}})
    L, _ = march(sc, o, d)
    assert np.all(np.isfinite(L))
    return float(np.abs(L - ref.L).max()), sc.integrator().choice


@pytest.mark.parametrize("case", ["prime_sized_with_nan_and_inf", "mni152", "one_voxel_thin"])
def test_probes_meet_the_tolerance_on_what_users_bring(case):
    # The step the probe rays take, on data users bring: a prime-sized grid with NaN and
    # ±inf voxels, the MNI152 scan (197×233×189, uint8) and a grid one voxel thin
    opacity = ([0.0, 0.3, 1.0], [0.0, 6.0, 2.0])
    value_range = (0.0, 1.0)
    if case == "prime_sized_with_nan_and_inf":
        z, y, x = np.meshgrid(*[np.linspace(-1, 1, k) for k in (23, 29, 19)], indexing="ij")
        data = (0.5 + 0.4 * np.cos(2.3 * x) * np.sin(1.9 * y + 0.4) * np.cos(1.7 * z)).astype(np.float32)
        data[5, 7, 3], data[11, 20, 9], data[17, 2, 14] = np.nan, np.inf, -np.inf
    elif case == "mni152":
        data, value_range = datasets.load("mni152_t1").data, (0.0, 255.0)
        opacity = ([0.0, 0.35, 1.0], [0.0, 0.0, 3.0])
    else:
        data = smooth_field()[:, :, 11:12].copy()
    for tolerance in (1e-2, 1e-3):
        e, choice = _seen_from(np.array([0.4, -3.0, 1.2]), data, opacity, tolerance, value_range)
        assert e <= tolerance, (case, tolerance, e, choice)
        assert choice.probed is not None and choice.step > choice.bound_step, (case, tolerance, choice)
