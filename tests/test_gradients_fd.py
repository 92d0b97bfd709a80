"""Gradients of ``raymarch`` against the float64 reference (issue 18).

Every parameter a user would fit is checked, in forward and in reverse mode, against
central finite differences of :mod:`mitvol.reference` (an independent float64 solution
of the continuous emission–absorption integral; :mod:`mitvol.reference.shading` for
Blinn–Phong), not against differences of the float32 renderer itself.

What is compared: the derivative of a scalar loss ``J = Σ w·L`` (fixed random weights
``w`` per ray and channel) over 144 chosen rays, the pixel-centre rays of a 12×12
camera rounded to float32 so that the reference sees exactly the rays marched, and,
for the first-order cases, the per-ray derivatives themselves (forward mode). The rays
go through the integrator's own ``sample()`` in the sequence of Mitsuba's
``RBIntegrator.render_forward`` / ``render_backward`` (a primal pass for the state, then
the differential pass with the same sampler state), both at ``seed_grad``: a
``mi.render(scene, params, seed, seed_grad)`` gradient is the one of the image of
``seed_grad``, not of the returned image of ``seed`` (docs/raymarch.md, "Gradients").
With jitter each ray is marched by ``SPP`` lanes with their own offsets, and the loss
takes their mean.

The renderer's scheme differs from the integral it discretises by its step; the
reference has no step. Derivatives with respect to colours, opacity values, ``scale``,
the Blinn–Phong coefficients and an absorbing grid's values are integrals of smooth
functions of the sampled value: 1e-3 at ``STEP`` (``STEP_JITTER`` with jitter, whose
error is first order). Derivatives with respect to what moves a kink of the transfer
function (control-point positions, the three-colour ``mid_position``) and a classified
grid's values (through the transfer function's slope, which jumps at its points) are
integrals of functions that *jump* where the value crosses a control point: the
midpoint rule is first order for them and, without jitter, its error does not
average out between rays and falls unevenly with the step. For those the tests show the convergence with the step instead, and 1e-3
at the finest. A jump of the transfer function itself moves without a gradient
(``test_a_jump_moves_without_a_gradient``). The reference's own differences are
converged (``test_reference_differences_are_converged``).
"""

from __future__ import annotations

import copy

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol import reference as R
from mitvol.reference.shading import BlinnPhong, DirectionalLight, integrate_shaded

PRE = "box.interior_medium."
W = 12                       # rays: W × W pixel centres
SPP = 16                     # lanes per ray with jitter on
TOL = 1e-3                   # relative, on dJ/dθ
SEED_GRAD = 7


def smooth_field(n: int, seed: int, lo=0.05, hi=0.95) -> np.ndarray:
    """A smooth random intensity field on an n³ grid (z, y, x) in [lo, hi]: a few
    random low-frequency waves, no clipping (a plateau would make a kink's position
    a discontinuity of the reference's derivative)."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.linspace(0.0, 1.0, n)] * 3, indexing="ij"), -1)
    f = np.zeros((n, n, n))
    for _ in range(4):
        k = rng.normal(size=3) * 3.0
        f += rng.uniform(0.5, 1.0) * np.sin(g @ k + rng.uniform(0, 2 * np.pi))
    f = (f - f.min()) / (f.max() - f.min())
    return (lo + (hi - lo) * f).astype(np.float32).astype(np.float64)


def rotation(axis, degrees) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    a = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    return m


DATA = smooth_field(8, 1)
#: A rotated, scaled, shifted box (unshaded scenes)
BOX = R.translate([0.1, -0.05, 0.0]) @ rotation([0.3, 1.0, 0.2], 25.0) @ R.scale([0.9, 0.7, 0.8])
#: Axis-aligned for shading: the central differences' half-voxel is then the voxel's
#: half extent along each world axis exactly (mitvol takes it from the bounding box)
SHADED_BOX = R.translate([0.05, -0.05, 0.0]) @ R.scale([0.9, 0.7, 0.8])
BACKGROUND = np.array([0.3, 0.25, 0.2])
LIGHT = DirectionalLight([-0.4, 0.3, -1.0], [1.0, 0.9, 0.8])


def _rays():
    o, d = R.pixel_rays(W, W, R.look_at([2.6, 1.7, 1.9], [0.05, 0.0, 0.0], [0, 0, 1]), 38.0)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    # float32 as marched; the direction stays unit to float32 precision (the reference checks 1e-6)
    return o.astype(np.float32).astype(np.float64), d.astype(np.float32).astype(np.float64)


O, D = _rays()
WEIGHTS = np.random.default_rng(5).uniform(0.5, 1.5, (len(O), 3))


def three_colour_model(**changes) -> dict:
    model = {"tf": "threecolour", "data": DATA, "box": BOX, "scale": 2.0,
             "opacity_x": np.array([0.0, 0.3, 0.6, 1.0]), "opacity_y": np.array([0.0, 0.4, 1.5, 2.5]),
             "low": np.array([0.1, 0.2, 0.9]), "mid": np.array([0.9, 0.9, 0.8]),
             "high": np.array([0.9, 0.1, 0.05]), "mid_position": 0.45, "shading": None}
    model.update(changes)
    return model


def piecewise_model(**changes) -> dict:
    model = three_colour_model(tf="piecewise", colour_x=np.array([0.0, 0.35, 0.7, 1.0]),
                               colour_y=np.array([[0.0, 0.1, 0.6], [0.8, 0.6, 0.2], [0.2, 0.9, 0.3],
                                                  [1.0, 1.0, 1.0]]))
    model.update(changes)
    return model


def shaded_model(**changes) -> dict:
    model = three_colour_model(box=SHADED_BOX, shading={"k_a": 0.3, "k_d": 0.6, "k_s": 0.4, "shininess": 12.0})
    model.update(changes)
    return model


# ---------------------------------------------------------------------- the two sides


def _points(x, y) -> str:
    y = np.asarray(y).reshape(len(x), -1)
    return ", ".join(" ".join(repr(float(v)) for v in (p, *row)) for p, row in zip(x, y))


def _grid_to_world(box):
    return mi.ScalarTransform4f(box @ R.translate(-1.0) @ R.scale(2.0))


def scene(model, step, jitter=False, skip=True, aovs=""):
    """The model as a Mitsuba scene: a classified (or Mitsuba ``heterogeneous``) box in
    a constant environment, early termination off (the reference has none)."""
    grid = {"type": "gridvolume", "grid": mi.VolumeGrid(model["data"][..., None].astype(np.float32)),
            "to_world": _grid_to_world(model["box"])}
    if model["tf"] == "heterogeneous":
        medium = {"type": "heterogeneous", "albedo": 0.0, "sigma_t": grid, "scale": model["scale"]}
    else:
        if model["tf"] == "threecolour":
            tf = {"type": "threecolour", "mid_position": model["mid_position"],
                  **{k: mi.ScalarColor3d(*model[k]) for k in ("low", "mid", "high")}}
        else:
            tf = {"type": "piecewise", "colour": _points(model["colour_x"], model["colour_y"])}
        tf["opacity"] = _points(model["opacity_x"], model["opacity_y"])
        medium = {"type": "classified", "volume": grid, "transfer_function": tf, "scale": model["scale"],
                  "range_min": 0.0, "range_max": 1.0}
        if model["shading"] is not None:
            medium["shading"] = {"type": "blinn_phong", **model["shading"]}
    integrator = {"type": "raymarch", "jitter": jitter, "step_size": step, "opacity_threshold": 1.0,
                  "skip_empty": skip}
    if aovs:
        integrator["aovs"] = aovs
    scene = {"type": "scene", "integrator": integrator,
             "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium,
                     "to_world": mi.ScalarTransform4f(model["box"])},
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": BACKGROUND.tolist()}}}
    if model["shading"] is not None:
        scene["light"] = {"type": "directional", "direction": LIGHT.direction.tolist(),
                          "irradiance": {"type": "rgb", "value": LIGHT.irradiance.tolist()}}
    return mi.load_dict(scene)


def reference_radiance(model) -> np.ndarray:
    """Per ray (and channel), the float64 reference's radiance of the model."""
    if model["tf"] == "heterogeneous":
        # Absorbing: L = T·L_bg with τ linear in the voxels. The reference refuses a
        # negative extinction, which the lower finite difference needs where the data is
        # 0, so τ is taken as τ(data + c) - τ(c) for a constant c (linearity of the
        # interpolant), both media non-negative
        c = max(0.0, -float(model["data"].min()))
        shifted = R.GridMedium(model["data"] + c, model["box"], scale=model["scale"])
        constant = R.GridMedium(np.full(model["data"].shape, c), model["box"], scale=model["scale"])
        tau = R.integrate(shifted, O, D).tau - R.integrate(constant, O, D).tau
        return np.exp(-tau) * BACKGROUND
    if model["tf"] == "threecolour":
        colour_x = np.array([0.0, model["mid_position"], 1.0])
        colour_y = np.stack([model["low"], model["mid"], model["high"]])
    else:
        colour_x, colour_y = model["colour_x"], model["colour_y"]
    tf = R.TransferFunction(model["opacity_x"], model["opacity_y"], colour_x, colour_y)
    medium = R.ClassifiedMedium(model["data"], model["box"], tf, (0.0, 1.0), model["scale"])
    if model["shading"] is None:
        return R.integrate(medium, O, D, background=BACKGROUND).L
    return integrate_shaded(medium, BlinnPhong(**model["shading"]), [LIGHT], BACKGROUND, O, D,
                            BACKGROUND).L


def reference_derivative(model, perturb, h) -> float:
    """``dJ/dθ`` by central differences of the reference: ``perturb(model, δ)`` is the
    model with the parameter moved by ``δ``."""
    up = reference_radiance(perturb(copy.deepcopy(model), h))
    down = reference_radiance(perturb(copy.deepcopy(model), -h))
    return float(np.sum(WEIGHTS * (up - down)) / (2.0 * h))


def _ray_batch(spp):
    o, d = np.repeat(O, spp, 0), np.repeat(D, spp, 0)
    return mi.Ray3f(mi.Point3f(*[mi.Float(o[:, i].astype(np.float32)) for i in range(3)]),
                    mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)]))


def renderer_derivative(sc, key, tangent, mode, spp=1, seed_grad=SEED_GRAD) -> float:
    """``dJ/dθ`` along ``tangent`` (a value of the parameter's type) from the renderer's
    replay, in ``mode`` (``dr.ADMode.Forward`` or ``Backward``)."""
    params = mi.traverse(sc)
    params.keep([key])
    dr.enable_grad(params[key])
    params.update()
    if mode == dr.ADMode.Forward:
        dr.set_grad(params[key], tangent)      # here: under suspend_grad it would be dropped
    integrator = sc.integrator()
    integrator.prepare_scene(sc)               # as render() does: bricks for the new values
    n = len(O) * spp
    w = np.repeat(WEIGHTS, spp, 0) / spp       # the mean over a ray's lanes
    ray = _ray_batch(spp)
    with dr.suspend_grad():
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed_grad, n)
        _, _, _, state = integrator.sample(dr.ADMode.Primal, sc, sampler.clone(), ray, None, None, mi.Bool(True))
        if mode == dr.ADMode.Forward:
            δL = integrator.sample(dr.ADMode.Forward, sc, sampler, ray, None, state, mi.Bool(True))[0]
            return float(np.sum(np.array(δL, np.float64).T * w))
        with dr.resume_grad():
            δ = mi.Spectrum(*[mi.Float(w[:, k].astype(np.float32)) for k in range(3)])
            integrator.sample(dr.ADMode.Backward, sc, sampler, ray, δ, state, mi.Bool(True))
    grad = np.array(dr.grad(params[key]), np.float64)
    return float(np.sum(grad * np.array(tangent, np.float64).reshape(grad.shape)))


def renderer_derivatives(model, key, tangent, step, jitter):
    """``(forward, reverse)`` derivatives of a fresh scene each (a reverse pass
    accumulates into the parameter's gradient)."""
    spp = SPP if jitter else 1
    return tuple(renderer_derivative(scene(model, step, jitter), key, tangent, mode, spp)
                 for mode in (dr.ADMode.Forward, dr.ADMode.Backward))


def unit(n, i):
    e = np.zeros(n)
    e[i] = 1.0
    return mi.Float(e)


def colour_unit(ch):
    e = [0.0, 0.0, 0.0]
    e[ch] = 1.0
    return mi.Color3f(*e)


# ---------------------------------------------------------------------- parameters


def _set(name, index=None):
    def perturb(model, h):
        if index is None:
            model[name] = model[name] + h
        else:
            value = np.array(model[name], np.float64)
            value.reshape(-1)[index] += h
            model[name] = value
        return model
    return perturb


def _shading(name):
    def perturb(model, h):
        model["shading"] = dict(model["shading"], **{name: model["shading"][name] + h})
        return model
    return perturb


#: (id, model, mitsuba key, tangent, reference perturbation): smooth integrands, 1e-3 at STEP
SMOOTH = [
    ("scale", three_colour_model, "scale", mi.Float(1.0), _set("scale")),
    ("opacity_value_1", three_colour_model, "transfer_function.opacity_values", unit(4, 1), _set("opacity_y", 1)),
    ("opacity_value_2", three_colour_model, "transfer_function.opacity_values", unit(4, 2), _set("opacity_y", 2)),
    ("low_blue", three_colour_model, "transfer_function.low", colour_unit(2), _set("low", 2)),
    ("mid_red", three_colour_model, "transfer_function.mid", colour_unit(0), _set("mid", 0)),
    ("high_green", three_colour_model, "transfer_function.high", colour_unit(1), _set("high", 1)),
    ("colour_value_4", piecewise_model, "transfer_function.colour_values", unit(12, 4), _set("colour_y", 4)),
    ("k_a", shaded_model, "shading.k_a", mi.Float(1.0), _shading("k_a")),
    ("k_d", shaded_model, "shading.k_d", mi.Float(1.0), _shading("k_d")),
    ("k_s", shaded_model, "shading.k_s", mi.Float(1.0), _shading("k_s")),
    ("shininess", shaded_model, "shading.shininess", mi.Float(1.0), _shading("shininess")),
]

#: Parameters that move a kink of the transfer function: first order in the step
KINKS = [
    ("mid_position", three_colour_model, "transfer_function.mid_position", mi.Float(1.0), _set("mid_position")),
    ("opacity_position_1", three_colour_model, "transfer_function.opacity_positions", unit(4, 1),
     _set("opacity_x", 1)),
    ("opacity_position_2", three_colour_model, "transfer_function.opacity_positions", unit(4, 2),
     _set("opacity_x", 2)),
    ("colour_position_1", piecewise_model, "transfer_function.colour_positions", unit(4, 1), _set("colour_x", 1)),
    ("colour_position_2", piecewise_model, "transfer_function.colour_positions", unit(4, 2), _set("colour_x", 2)),
]


def smooth_direction(shape, seed) -> np.ndarray:
    """A smooth random direction in the grid's values (unit RMS): low-frequency waves."""
    return smooth_field(shape[0], seed, -1.0, 1.0)


def sparse_data(seed) -> np.ndarray:
    """16³: a smooth field in [0.35, 0.95] above z = 8 and 0.1 below, so that with an
    opacity of zero below u = 0.3 the lower bricks of 8³ voxels (and their trilinear
    footprints) are empty and the primal pass leaps over them."""
    data = smooth_field(16, seed, 0.35, 0.95)
    data[:9] = 0.1
    return data


def sparse_model(**changes) -> dict:
    model = three_colour_model(data=sparse_data(2), opacity_y=np.array([0.0, 0.0, 1.5, 2.5]))
    model.update(changes)
    return model


def absorbing_model(**changes) -> dict:
    """Mitsuba's ``heterogeneous`` medium, ``σ = scale·data``: zero in the lower half,
    where skipping leaps but the gradient is not zero (more data, more extinction)."""
    data = smooth_field(16, 3, 0.2, 1.0)
    data[:9] = 0.0
    model = three_colour_model(tf="heterogeneous", data=data, scale=1.5)
    model.update(changes)
    return model


def _move_data(direction):
    def perturb(model, h):
        model["data"] = model["data"] + h * direction
        return model
    return perturb


def grid_case(model_fn, seed):
    model = model_fn()
    direction = smooth_direction(model["data"].shape, seed)
    key = "sigma_t.data" if model["tf"] == "heterogeneous" else "volume.data"
    return model_fn, key, mi.TensorXf(direction[..., None].astype(np.float32)), _move_data(direction)


#: A classified grid's values along smooth random directions: the transfer function's
#: slope jumps at its points, so these converge as the kinks do
GRIDS = [
    ("classified_grid", *grid_case(three_colour_model, 11)),
    ("shaded_grid", *grid_case(shaded_model, 12)),
    ("sparse_classified_grid", *grid_case(sparse_model, 13)),
]

#: Mitsuba's absorbing medium: σ = scale·data is smooth in the data (its scale is
#: Mitsuba's, a plain float that mi.traverse flags non-differentiable)
SMOOTH += [("absorbing_grid", *grid_case(absorbing_model, 14))]


# ---------------------------------------------------------------------- the tests

#: Steps (world units; the boxes are about 1.6-1.8 wide): a smooth integrand reaches 1e-3
#: at STEP without jitter, and at STEP_JITTER with it (jitter's error is first order)
STEP, STEP_JITTER = 0.005, 0.00125
#: The coarse and the fine step of the convergence checks (a factor 32)
COARSE, FINE = 0.01, 0.0003125
H = 1e-5                      # the reference's difference step (converged: see below)


def _relative(value, truth):
    return abs(value - truth) / abs(truth)


@pytest.mark.parametrize("jitter", [False, True], ids=["no_jitter", "jitter"])
@pytest.mark.parametrize("name, model_fn, key, tangent, perturb", SMOOTH, ids=[c[0] for c in SMOOTH])
def test_smooth_parameter_matches_reference(name, model_fn, key, tangent, perturb, jitter):
    """Colours, opacity values, scale, Blinn–Phong coefficients: forward and reverse
    mode within 1e-3 of the reference's central difference."""
    model = model_fn()
    truth = reference_derivative(model, perturb, H)
    forward, reverse = renderer_derivatives(model, PRE + key, tangent, STEP_JITTER if jitter else STEP, jitter)
    assert _relative(forward, truth) < TOL, (forward, truth)
    assert _relative(reverse, truth) < TOL, (reverse, truth)


def forward_per_ray(sc, key, tangent, spp=1, seed_grad=SEED_GRAD) -> np.ndarray:
    """Forward mode, per ray: ``dL/dθ`` along ``tangent``, ``(rays, 3)`` (the mean over a
    ray's lanes)."""
    params = mi.traverse(sc)
    params.keep([key])
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], tangent)
    integrator = sc.integrator()
    integrator.prepare_scene(sc)
    ray = _ray_batch(spp)
    with dr.suspend_grad():
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed_grad, len(O) * spp)
        _, _, _, state = integrator.sample(dr.ADMode.Primal, sc, sampler.clone(), ray, None, None, mi.Bool(True))
        δL = integrator.sample(dr.ADMode.Forward, sc, sampler, ray, None, state, mi.Bool(True))[0]
    return np.array(δL, np.float64).T.reshape(len(O), spp, 3).mean(axis=1)


def reference_per_ray(model, perturb, h=H) -> np.ndarray:
    up = reference_radiance(perturb(copy.deepcopy(model), h))
    down = reference_radiance(perturb(copy.deepcopy(model), -h))
    return (up - down) / (2.0 * h)


def _rms(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("jitter", [False, True], ids=["no_jitter", "jitter"])
@pytest.mark.parametrize("name, model_fn, key, tangent, perturb", KINKS + GRIDS,
                         ids=[c[0] for c in KINKS + GRIDS])
def test_kink_parameter_converges_with_the_step(name, model_fn, key, tangent, perturb, jitter):
    """What moves a kink of the transfer function (its control points, the mid
    position), and the grid's values (through the transfer function's slope, which
    jumps at its points): the midpoint rule is first order for their derivatives. Per
    ray, the error falls at least 4x from COARSE to FINE (32x smaller; first order
    gives 32x, the noise of a fixed set of crossings less), and at FINE the per-ray
    RMS error and the loss's derivative, forward and reverse, are within 1e-3."""
    model = model_fn()
    spp = SPP if jitter else 1
    truth = reference_per_ray(model, perturb)
    coarse = _rms(forward_per_ray(scene(model, COARSE, jitter), PRE + key, tangent, spp), truth)
    fine_rays = forward_per_ray(scene(model, FINE, jitter), PRE + key, tangent, spp)
    fine = _rms(fine_rays, truth)
    assert fine < TOL and fine < coarse / 4.0, (coarse, fine)
    total = float(np.sum(WEIGHTS * truth))
    forward = float(np.sum(WEIGHTS * fine_rays))
    reverse = renderer_derivative(scene(model, FINE, jitter), PRE + key, tangent, dr.ADMode.Backward, spp)
    assert _relative(forward, total) < TOL, (forward, total)
    assert _relative(reverse, total) < TOL, (reverse, total)


SKIPPING = [("sparse_classified", sparse_model, "volume.data", 13), ("absorbing", absorbing_model, "sigma_t.data", 14)]


@pytest.mark.parametrize("jitter", [False, True], ids=["no_jitter", "jitter"])
@pytest.mark.parametrize("name, model_fn, key, seed", SKIPPING, ids=[c[0] for c in SKIPPING])
def test_skipping_changes_no_gradient(name, model_fn, key, seed, jitter):
    """Empty-space skipping leaps over the empty bricks in the primal pass only (the
    steps it marches drop); the differential pass marches every step, so the gradients
    are those without skipping, also in the empty half of the absorbing grid, where the
    gradient is not zero (tested against the reference above)."""
    from mitvol.integrators.rays import march_rays

    model = model_fn()
    steps = [march_rays(scene(model, STEP, jitter, skip, aovs="n:steps"), O, D, SEED_GRAD)[1][0].sum()
             for skip in (True, False)]
    assert steps[0] < 0.8 * steps[1], steps                 # the primal pass leaps
    tangent = mi.TensorXf(smooth_direction(model["data"].shape, seed)[..., None].astype(np.float32))
    spp = SPP if jitter else 1
    per_ray = [forward_per_ray(scene(model, STEP, jitter, skip), PRE + key, tangent, spp) for skip in (True, False)]
    np.testing.assert_allclose(per_ray[0], per_ray[1], rtol=1e-5, atol=1e-6 * np.abs(per_ray[1]).max())
    reverse = [renderer_derivative(scene(model, STEP, jitter, skip), PRE + key, tangent, dr.ADMode.Backward, spp)
               for skip in (True, False)]
    assert reverse[0] == pytest.approx(reverse[1], rel=1e-5)


def test_reference_differences_are_converged():
    """The truth: the reference's central differences at H and 10·H agree to 1e-5 (its
    derivative is smooth in h), and the shaded reference's quadrature is converged in
    its order, for the kink-moving parameters and the shaded grid."""
    for name, model_fn, _, _, perturb in KINKS + GRIDS:
        model = model_fn()
        a, b = (reference_derivative(model, perturb, h) for h in (H, 10 * H))
        assert _relative(a, b) < 1e-5, (name, a, b)        # 100x below TOL
    name, model_fn, _, _, perturb = GRIDS[1]
    model = model_fn()
    medium_args = reference_args(model)
    for sign in (1.0, -1.0):
        m = reference_args(perturb(copy.deepcopy(model), sign * H))
        low, high = (integrate_shaded(*m, O, D, BACKGROUND, order=q).L for q in (12, 24))
        assert np.abs(low - high).max() < 1e-9
    assert medium_args[1] == BlinnPhong(**model["shading"])


def reference_args(model):
    """``(medium, shading, lights, ambient)`` of a shaded model for :func:`integrate_shaded`."""
    tf = R.TransferFunction(model["opacity_x"], model["opacity_y"], np.array([0.0, model["mid_position"], 1.0]),
                            np.stack([model["low"], model["mid"], model["high"]]))
    medium = R.ClassifiedMedium(model["data"], model["box"], tf, (0.0, 1.0), model["scale"])
    return medium, BlinnPhong(**model["shading"]), [LIGHT], BACKGROUND


# ---------------------------------------------------------------------- the reference's shading


def test_reference_shading_reduces_to_the_unshaded_integral():
    """Ambient only (k_a = 1, k_d = k_s = 0, L_a = 1), or no sample over the gradient
    threshold, leaves every sample its colour: the shaded integral is the classified
    one, which the reference computes by other means (exact colour cubics)."""
    model = shaded_model()
    medium, _, lights, _ = reference_args(model)
    unshaded = R.integrate(medium, O, D, background=BACKGROUND).L
    ambient = integrate_shaded(medium, BlinnPhong(k_a=1.0, k_d=0.0, k_s=0.0), lights, 1.0, O, D, BACKGROUND).L
    unlit = integrate_shaded(medium, BlinnPhong(gradient_threshold=1e9), lights, BACKGROUND, O, D, BACKGROUND).L
    assert np.abs(ambient - unshaded).max() < 1e-10
    assert np.abs(unlit - unshaded).max() < 1e-10


def test_reference_blinn_phong_terms():
    """One normal, one light, by hand: the half vector, the gate n·l > 0, the ambient."""
    from mitvol.reference.shading import blinn_phong

    shading = BlinnPhong(k_a=0.5, k_d=0.25, k_s=2.0, shininess=3.0)
    light = DirectionalLight([0.0, 0.0, -1.0], [1.0, 2.0, 3.0])            # lights along +z
    c = np.array([[0.2, 0.4, 0.6]])
    n = np.array([[0.0, np.sin(0.3), np.cos(0.3)]])
    v = np.array([[0.0, 1.0, 0.0]])
    half = (np.array([0.0, 0.0, 1.0]) + v[0]) / np.sqrt(2.0)
    expected = (0.5 * c * 0.1 + 0.25 * c * light.irradiance * np.cos(0.3)
                + 2.0 * light.irradiance * (n[0] @ half) ** 3.0)
    np.testing.assert_allclose(blinn_phong(n, v, c, [light], 0.1, shading), expected, rtol=1e-14)
    below = np.array([[0.0, np.cos(0.1), -np.sin(0.1)]])                   # n·l < 0 < n·h: no highlight
    np.testing.assert_allclose(blinn_phong(below, v, c, [light], 0.1, shading), 0.5 * c * 0.1, rtol=1e-14)


def test_shaded_image_matches_the_reference():
    """The primal the shaded derivatives are taken of: raymarch at FINE agrees with the
    shaded reference per ray (what remains is the float32 march's)."""
    from mitvol.integrators.rays import march_rays

    model = shaded_model()
    L, _ = march_rays(scene(model, FINE), O, D)
    truth = reference_radiance(model)
    assert np.abs(L - truth).max() < 2e-4 * np.abs(truth).max()


# ---------------------------------------------------------------------- flags


def test_fitted_parameters_are_flagged_differentiable():
    """What a fit moves is flagged Differentiable in mi.traverse; what only chooses
    (thresholds, units, the step) is not."""
    keys = {"transfer_function.mid_position", "transfer_function.opacity_positions",
            "transfer_function.opacity_values", "transfer_function.low", "scale", "volume.data",
            "shading.k_a", "shading.k_d", "shading.k_s", "shading.shininess"}
    fixed = {"shading.gradient_threshold", "transfer_function.unit_distance", "range_min", "range_max"}
    params = mi.traverse(scene(shaded_model(), STEP))
    for key in keys:
        assert params.flags(PRE + key) & mi.ParamFlags.NonDifferentiable == 0, key
    for key in fixed:
        assert params.flags(PRE + key) & mi.ParamFlags.NonDifferentiable, key
    assert params.flags("integrator.step_size") & mi.ParamFlags.NonDifferentiable
    params = mi.traverse(scene(piecewise_model(), STEP))
    for key in ("transfer_function.colour_positions", "transfer_function.colour_values"):
        assert params.flags(PRE + key) & mi.ParamFlags.NonDifferentiable == 0, key


def test_a_jump_moves_without_a_gradient():
    """Where no gradient exists: a jump of the opacity (two points at one position).
    Moving it changes the image (the reference's derivative is far from zero), but
    every sample sees a constant piece on either side, so the sampled march gives 0:
    the jump's movement lies between samples. Replace a jump by a ramp of a few steps'
    change of u (docs/inverse.md); that ramp's position then converges as the kinks do."""
    jump = dict(opacity_x=np.array([0.0, 0.5, 0.5, 1.0]), opacity_y=np.array([0.0, 0.0, 2.0, 2.0]))
    model = three_colour_model(**jump)

    def move_jump(m, h):
        m["opacity_x"] = m["opacity_x"] + h * np.array([0.0, 1.0, 1.0, 0.0])
        return m
    truth = reference_derivative(model, move_jump, H)
    tangent = mi.Float([0.0, 1.0, 1.0, 0.0])
    forward, reverse = renderer_derivatives(model, PRE + "transfer_function.opacity_positions", tangent, STEP, False)
    assert abs(truth) > 10.0
    assert forward == 0.0 and reverse == 0.0
