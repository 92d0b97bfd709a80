"""The ``classified`` medium rendered, against truths computed here in float64:
the grid convention, the closed form of a constant box per pixel, convergence of a
ramp to a quadrature reference at the measured order, volpath's transmittance
within the Monte Carlo error, edits between renders without new kernels, pre- vs
post-classification, and bad input."""

import math
import os
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy import integrate

import mitvol.transfer as transfer
from mitvol.io.scene_dict import classified_volume
from conftest import new_kernels

T = mi.ScalarTransform4f
SCENES = os.path.join(os.path.dirname(__file__), "..", "scenes")


def raises(message):
    """Mitsuba's loader reports a plugin's ValueError as a RuntimeError with its text."""
    return pytest.raises((ValueError, RuntimeError), match=message)


# ---------------------------------------------------------------------- float64 truths


def trilinear(data, local):
    """Texel-centred, edge-clamped trilinear interpolation of ``data[z, y, x]`` at
    texture coordinates ``local`` (n, 3) in [0, 1]³: voxel ``i`` of ``n`` at ``(i + ½)/n``."""
    data = np.asarray(data, np.float64)
    res = np.array(data.shape[::-1], np.float64)             # (nx, ny, nz)
    g = local * res - 0.5
    i0 = np.floor(g).astype(int)
    f = g - i0
    out = np.zeros(len(local))
    for corner in range(8):
        offset = np.array([(corner >> k) & 1 for k in range(3)])
        idx = np.clip(i0 + offset, 0, res.astype(int) - 1)
        w = np.prod(np.where(offset == 1, f, 1.0 - f), axis=1)
        out += w * data[idx[:, 2], idx[:, 1], idx[:, 0]]
    return out


def chord(o, d, to_world):
    """Length of the rays ``o + t·d`` (unit ``d``, t ≥ 0) inside ``to_world·[-1, 1]³``
    (float64 slab test in the box's frame, where the un-normalised direction keeps
    world distances), and its condition number for a float32 computation.

    The slab that decides an entry or exit puts the rounding error of the local
    origin, ``ε·(|o_a| + 1)``, into ``t`` divided by ``|d_a|``: ``κ`` is the largest such
    ``(|o_a| + 1)/|d_a|`` over the deciding slabs, so float32 geometry is good to
    about ``κ·2⁻²⁴`` in ``ℓ`` and no better.
    """
    inv = np.linalg.inv(to_world)
    ol = o @ inv[:3, :3].T + inv[:3, 3]
    dl = d @ inv[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (-1.0 - ol) / dl, (1.0 - ol) / dl
        sensitivity = (np.abs(ol) + 1.0) / np.abs(dl)
    lo = np.where(np.isnan(ta), -np.inf, np.fmin(ta, tb))
    hi = np.where(np.isnan(ta), np.inf, np.fmax(ta, tb))
    rows = np.arange(len(o))
    t0 = np.maximum(lo.max(axis=1), 0.0)
    t1 = hi.min(axis=1)
    κ = np.fmax(np.where(lo.max(axis=1) > 0, sensitivity[rows, lo.argmax(axis=1)], 0.0),
                sensitivity[rows, hi.argmin(axis=1)])
    return np.maximum(t1 - t0, 0.0), np.where(t1 > t0, κ, 0.0)


def pixel_centre_rays(sensor, width, height):
    """The rays a sensor shoots through its pixel centres, in image order."""
    j, i = np.meshgrid(np.arange(width), np.arange(height))
    pos = mi.Point2f(((j.ravel() + 0.5) / width).astype(np.float32),
                     ((i.ravel() + 0.5) / height).astype(np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    return np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T


def three_colour(low, mid, high, m, u):
    low, mid, high = (np.asarray(c, np.float64) for c in (low, mid, high))
    return low + (mid - low) * (u / m) if u < m else mid + (high - mid) * ((u - m) / (1.0 - m))


# ---------------------------------------------------------------------- scenes


def perspective(res=32, origin=(2.2, 1.8, 2.6), fov=40.0, spp=1, sampler="stratified"):
    s = {"type": sampler, "sample_count": spp}
    if sampler == "stratified":
        s["jitter"] = False                  # one sample per pixel, at its centre
    return {"type": "perspective", "fov": fov, "to_world": T().look_at(origin, [0, 0, 0], [0, 0, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": s}


def orthographic_along_x(res=4, half_width=0.5):
    """Parallel rays along +x, covering [-w, w]² of the plane x = -3."""
    return {"type": "orthographic",
            "to_world": T().look_at([-3, 0, 0], [0, 0, 0], [0, 0, 1]).scale([half_width, half_width, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}


def scene(volume, sensor, integrator=None, background=(0.2, 0.5, 0.9)):
    return mi.load_dict({
        "type": "scene",
        "integrator": integrator or {"type": "raymarch", "jitter": False, "opacity_threshold": 1.0},
        "sensor": sensor,
        "volume": volume,
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": list(background)}}})


def rgb(img):
    return np.array(img, np.float64)[..., :3]


def unit_axis(v):
    v = np.asarray(v, np.float64)
    return (v / np.linalg.norm(v)).tolist()   # Mitsuba's rotate() does not normalise its axis


BOX = (T().translate([0.1, -0.05, 0.08]).rotate(unit_axis([1, 2, 0.5]), 35).scale([0.7, 0.5, 0.6]))
LOW, MID, HIGH = (0.1, 0.2, 0.9), (0.9, 0.8, 0.3), (1.2, 0.1, 0.05)
OPACITY = [(0.0, 0.5), (0.4, 3.0), (1.0, 1.0)]


def opacity(u):
    return np.interp(u, [p for p, _ in OPACITY], [v for _, v in OPACITY])


# ---------------------------------------------------------------------- the grid convention


def test_gridvolume_is_texel_centred_and_edge_clamped():
    rng = np.random.default_rng(3)
    data = rng.random((5, 6, 7))
    to_world = np.array(BOX.matrix) @ np.array(T().translate([-1, -1, -1]).scale(2).matrix)
    volume = mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(data[..., None].astype(np.float32)),
                           "to_world": T(to_world)})
    local = rng.uniform(-0.3, 1.3, (4000, 3))                # inside and outside the grid
    world = local @ to_world[:3, :3].T + to_world[:3, 3]
    it = dr.zeros(mi.Interaction3f, len(world))
    it.p = mi.Point3f(world.T.astype(np.float32))
    ours = np.array(volume.eval_1(it), np.float64)
    np.testing.assert_allclose(ours, trilinear(data, local), rtol=0, atol=2e-5)
    # ...and not vertex-centred (voxel i at i/(n-1)): that convention is far off
    res = np.array(data.shape[::-1])
    vertex = trilinear(data, np.clip(local, 0, 1) * (res - 1) / res + 0.5 / res)
    assert np.abs(ours - vertex).max() > 0.05


# ---------------------------------------------------------------------- closed form


@pytest.mark.parametrize("classification", ["post", "pre"])
def test_constant_box_matches_the_closed_form_per_pixel(classification):
    v, scale, m = 0.42, 0.8, 0.3
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=m, opacity=OPACITY)
    volume = classified_volume(np.full((4, 4, 4), v), tf, to_world=BOX, value_range=(0, 1), scale=scale,
                               classification=classification)
    L_bg = np.array([0.2, 0.5, 0.9])
    sc = scene(volume, perspective(res=32), background=L_bg)
    img = rgb(mi.render(sc)).reshape(-1, 3)

    o, d = pixel_centre_rays(sc.sensors()[0], 32, 32)
    ell, κ = chord(o, d, np.array(BOX.matrix, np.float64))
    c, σ = three_colour(LOW, MID, HIGH, m, v), scale * opacity(v)
    tr = np.exp(-σ * ell)[:, None]
    expected = c * (1.0 - tr) + tr * L_bg
    assert (ell > 0).sum() > 200 and (ell == 0).sum() > 100   # the box and around it
    rel = np.abs(img - expected) / np.abs(expected)
    # Where the chord is well conditioned: 1e-5 relative. Where a ray grazes a face
    # (κ large), the integrator's float32 ray–box test adds its own error, bounded by
    # the change of L with ℓ times 16·κ·2⁻²⁴.
    well = κ < 20.0
    assert well.sum() > 0.95 * (ell > 0).sum() + (ell == 0).sum()
    assert rel[well].max() < 1e-5, f"max relative error {rel[well].max():.2e}"
    geometry = (σ * np.abs(c - L_bg) * tr * 16.0 * κ[:, None] * 2.0 ** -24) / np.abs(expected)
    assert np.all(rel < 1e-5 + geometry)


# ---------------------------------------------------------------------- convergence on a ramp


def ramp_reference(data, tf_colour, tf_opacity, scale, L_bg, kinks):
    """``L`` along the x axis through the cube [-1, 1]³ holding ``data`` (varying in x
    only), by scipy quadrature over the exact interpolant, split where it is not
    smooth: texel centres and the intensities ``kinks`` of the transfer function."""
    n = data.shape[2]
    v_of = lambda t: trilinear(data, np.array([[t / 2.0, 0.5, 0.5]]))[0]   # t ∈ [0, 2] from x = -1
    lo, hi = data.min(), data.max()
    u_of = lambda t: (v_of(t) - lo) / (hi - lo)
    breaks = {0.0, 2.0}
    centres = 2.0 * (np.arange(n) + 0.5) / n
    for ta, tb in zip(centres[:-1], centres[1:]):
        breaks.update((ta, tb))
        ua, ub = u_of(ta), u_of(tb)
        for k in kinks:                                   # u linear between texel centres
            if min(ua, ub) < k < max(ua, ub):
                breaks.add(ta + (k - ua) / (ub - ua) * (tb - ta))
    breaks = sorted(breaks)

    sigma = lambda t: scale * tf_opacity(u_of(t))
    L, τ = np.zeros(3), 0.0
    for a, b in zip(breaks[:-1], breaks[1:]):
        τ_a = τ
        tau = lambda t: τ_a + integrate.quad(sigma, a, t, epsabs=1e-15, epsrel=1e-13)[0]
        L += integrate.quad_vec(lambda t: math.exp(-tau(t)) * sigma(t) * tf_colour(u_of(t)),
                                a, b, epsabs=1e-14, epsrel=1e-12)[0]
        τ = τ_a + integrate.quad(sigma, a, b, epsabs=1e-15, epsrel=1e-13)[0]
    return L + math.exp(-τ) * np.asarray(L_bg)


def test_ramp_converges_to_the_quadrature_reference_at_second_order():
    n = 16
    data = np.broadcast_to(np.arange(n) / (n - 1.0), (2, 2, n)).copy()
    m, scale = 0.3, 1.0
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=m, opacity=OPACITY)
    L_bg = (0.2, 0.5, 0.9)
    reference = ramp_reference(data, lambda u: three_colour(LOW, MID, HIGH, m, u), opacity, scale, L_bg,
                               kinks=[m, 0.4])

    steps = 2.0 / np.array([32, 64, 128, 256])              # 2 to 16 steps per voxel
    results = {}
    for classification in ("post", "pre"):
        sc = scene(classified_volume(data, tf, scale=scale, classification=classification),
                   orthographic_along_x(), background=L_bg)
        params = mi.traverse(sc)
        results[classification] = []
        for h in steps:
            params["integrator.step_size"] = float(h)
            params.update()
            img = rgb(mi.render(sc))
            assert np.ptp(img, axis=(0, 1)).max() < 1e-6    # every ray the same
            results[classification].append(img[0, 0])

    # Post-classification converges to the exact integral, at second order (midpoint
    # sampling; the transfer function's kinks cost no order)
    errors = [np.abs(L - reference).max() for L in results["post"]]
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert 1.9 < slope < 2.1, f"errors {errors}, slope {slope:.3f}"
    assert errors[-1] < 3e-5

    # Pre-classification converges too (successive differences shrink at second
    # order), but to its own limit: interpolated colours and extinctions are not the
    # classified interpolated intensity. Here that model error is a few 1e-3.
    pre = np.array(results["pre"])
    differences = np.abs(np.diff(pre, axis=0)).max(axis=1)
    assert 1.8 < np.polyfit(np.log(steps[1:]), np.log(differences), 1)[0] < 2.2
    assert 1e-3 < np.abs(pre[-1] - reference).max() < 1e-2


# ---------------------------------------------------------------------- volpath


def test_volpath_transmittance_agrees_within_monte_carlo_error():
    z, y, x = np.mgrid[0:16, 0:16, 0:16]
    data = np.exp(-((x - 7.5) ** 2 + (y - 6.5) ** 2 + (z - 8.0) ** 2) / 30.0) * 200.0   # uint8-like values
    tf = transfer.Piecewise(colour=[(0.0, (0.0, 0.0, 0.0))], opacity=[(0.0, 0.0), (0.3, 0.5), (1.0, 3.0)])
    volume = classified_volume(data.astype(np.uint8), tf, to_world=BOX, scale=1.5)
    spp = 1024
    vp = scene(volume, perspective(res=32, fov=30, sampler="independent", spp=spp),
               integrator={"type": "volpath", "max_depth": 1000}, background=(1, 1, 1))
    rm = scene(volume, perspective(res=32, fov=30, sampler="independent", spp=64),
               integrator={"type": "raymarch", "jitter": False, "step_size": 0.01, "opacity_threshold": 1.0},
               background=(1, 1, 1))
    V = rgb(mi.render(vp, seed=5))[..., 0]
    R = rgb(mi.render(rm))[..., 0]

    # volpath's samples are 0 or 1 (absorbed or not): per pixel a binomial mean of
    # the transmittance over the pixel, with variance p(1 - p)/spp
    var = R * (1.0 - R) / spp
    assert R.min() < 0.3 and (R > 0.999).sum() > 50               # dense core, clear surroundings
    σ_mean = math.sqrt(var.sum()) / R.size
    assert abs((V - R).mean()) < 4.0 * σ_mean, f"{(V - R).mean():.2e} vs σ {σ_mean:.2e}"
    # per pixel, where the binomial is near normal: chi-square per pixel about 1
    moderate = (R * spp > 30) & ((1 - R) * spp > 30)
    chi2 = (V - R)[moderate] ** 2 / var[moderate]
    assert moderate.sum() > 200
    assert abs(chi2.mean() - 1.0) < 5.0 * math.sqrt(2.0 / moderate.sum()), f"chi2/N = {chi2.mean():.3f}"


def test_a_medium_whose_constructor_raised_leaves_volpath_as_it_was():
    """``super().__init__`` registers the medium with Dr.Jit before its parameters are
    checked, and volpath's vcall over media traces every registered medium: one whose
    constructor raised, still referenced by the traceback kept here, must not break
    (or change) a later volpath render of another medium."""
    volume = classified_volume(np.linspace(0, 200, 5 ** 3).reshape(5, 5, 5).astype(np.uint8),
                               transfer.Piecewise(colour=[(0.0, (0.0, 0.0, 0.0))],
                                                  opacity=[(0.0, 0.0), (1.0, 3.0)]), to_world=BOX)
    vp = scene(volume, perspective(res=8, sampler="independent", spp=4),
               integrator={"type": "volpath", "max_depth": 64}, background=(1, 1, 1))
    before = rgb(mi.render(vp, seed=3))
    p = mi.Properties("classified")
    p["volume"] = mi.load_dict(medium_dict()["volume"])
    p["classification"] = "both"
    from mitvol.media.classified import ClassifiedMedium
    with pytest.raises(ValueError, match='classification = "both" is invalid') as failed:
        ClassifiedMedium(p)
    after = rgb(mi.render(vp, seed=3))
    assert failed.value is not None                  # the half-built medium is alive until here
    assert before.min() < 0.9 and np.array_equal(before, after)


# ---------------------------------------------------------------------- editing between renders


def closed_form_box(c, σ, ell, L_bg):
    tr = math.exp(-σ * ell)
    return np.asarray(c) * (1.0 - tr) + tr * np.asarray(L_bg)


@pytest.mark.parametrize("shape", [(4, 4, 4), (1, 1, 1), (3, 5, 2)])
def test_edits_of_a_one_brick_grid_keep_one_march_kernel(kernel_history, shape):
    """A grid of one brick reads its brick's distance as a scalar, whose load the kernel
    compiles for the buffer's alignment: rebuilt after every edit from numpy, it once
    alternated between two march kernels (``mitvol.skipping.aligned_floats``)."""
    volume = classified_volume(np.full(shape, 0.42), transfer.ThreeColour(low=LOW, mid=MID, high=HIGH,
                               mid_position=0.3, opacity=OPACITY), value_range=(0.0, 1.0), scale=0.8)
    sc = scene(volume, orthographic_along_x(res=8), background=(0.2, 0.5, 0.9))
    params = mi.traverse(sc)
    marches = set()
    for i in range(8):
        params["volume.interior_medium.scale"] = 0.8 + 0.3 * i
        params["volume.interior_medium.transfer_function.mid_position"] = 0.3 + 0.05 * i
        params.update()
        with kernel_history() as kernels:
            rgb(mi.render(sc))
        marches |= {k["hash"] for k in kernels if k["type"] == dr.KernelType.JIT and k["operation_count"] > 500}
    assert len(marches) == 1, marches


def test_aligned_floats_holds_the_values_on_an_aligned_buffer():
    from mitvol.skipping import aligned_floats
    for n in (1, 2, 7, 4097):
        values = np.random.default_rng(n).random((n, 1)).astype(np.float64)
        got = aligned_floats(values)
        assert np.array_equal(np.array(got), values.ravel().astype(np.float32))


@pytest.mark.parametrize("classification", ["post", "pre"])
def test_edits_between_renders_compile_nothing_new_and_show(kernel_history, classification):
    v, L_bg = 0.42, (0.2, 0.5, 0.9)

    def build():
        tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=0.3, opacity=OPACITY)
        volume = classified_volume(np.full((4, 4, 4), v), tf, value_range=(0.0, 1.0), scale=0.8,
                                   classification=classification)
        return scene(volume, orthographic_along_x(res=8), background=L_bg)   # every ray: ℓ = 2

    prefix = "volume.interior_medium."
    edits = [
        ({"transfer_function.mid": mi.Color3f(0.1, 0.9, 0.2)}, {"mid": (0.1, 0.9, 0.2)}),
        ({"transfer_function.mid_position": 0.6}, {"m": 0.6}),
        ({"transfer_function.high": mi.Color3f(2.0, 2.0, 0.0), "transfer_function.mid_position": 0.1},
         {"high": (2.0, 2.0, 0.0), "m": 0.1}),
        ({"transfer_function.opacity_values": mi.Float([0.2, 1.0, 4.0])}, {"opacity": [0.2, 1.0, 4.0]}),
        ({"scale": 2.5}, {"scale": 2.5}),
        ({"range_min": -0.42, "range_max": 1.26}, {"range": (-0.42, 1.26)}),
    ]

    # The edit path has small kernels of its own (evaluating the new values,
    # re-classifying the bricks) that compile once per process, as the rendering
    # kernel does on its first render: run the edits once on another copy first.
    warm = build()
    warm_params = mi.traverse(warm)
    rgb(mi.render(warm))
    for values, _ in edits:
        for key, value in values.items():
            warm_params[prefix + key] = value
        warm_params.update()
        rgb(mi.render(warm))         # evaluated as below: the same kernels, none fused with the next edit's

    sc = build()
    params = mi.traverse(sc)
    for key in ("transfer_function.low", "transfer_function.mid", "transfer_function.high",
                "transfer_function.mid_position", "transfer_function.opacity_positions",
                "transfer_function.opacity_values", "scale", "range_min", "range_max", "volume.data"):
        assert prefix + key in params.keys()

    state = {"low": LOW, "mid": MID, "high": HIGH, "m": 0.3, "opacity": [0.5, 3.0, 1.0], "scale": 0.8,
             "range": (0.0, 1.0)}

    def predicted():
        u = (v - state["range"][0]) / (state["range"][1] - state["range"][0])
        σ = state["scale"] * np.interp(u, [0.0, 0.4, 1.0], state["opacity"])
        return closed_form_box(three_colour(state["low"], state["mid"], state["high"], state["m"], u), σ, 2.0, L_bg)

    img = rgb(mi.render(sc))
    np.testing.assert_allclose(img[4, 4], predicted(), rtol=1e-5)

    for values, change in edits:
        before = img
        with kernel_history() as kernels:
            for key, value in values.items():
                params[prefix + key] = value
            params.update()
            img = rgb(mi.render(sc))
        state.update(change)
        jit = [k for k in kernels if k["type"] == dr.KernelType.JIT]
        # Compiled here; a kernel taken from the disk cache is not counted in this test: the
        # mid_position edit once loaded one (741 ops) in a full-suite run and not again
        compiled = [k for k in jit if not k["cache_hit"]]
        assert jit and compiled == [], (f"{values}: {len(compiled)} new kernels of {len(jit)}: " +
                                        "; ".join(f"{k.get('operation_count')} ops, disk {k.get('cache_disk')}"
                                                  for k in compiled))
        assert np.abs(img - before).max() > 1e-3, f"{values}: the image did not change"
        np.testing.assert_allclose(img[4, 4], predicted(), rtol=1e-5, err_msg=str(values))


@pytest.mark.parametrize("step", [0.01, 0.1, 0.37])
def test_per_sample_opacity_is_corrected_to_any_step(step):
    # α = 0.3 per sample at Δt₀ = 0.1: through ℓ = 2 the transmittance must be
    # (1 - α)^(ℓ/Δt₀), whatever the marcher's step
    dt0, alpha = 0.1, 0.3
    tf = transfer.Piecewise(colour=[(0.0, (1.0, 0.5, 0.25))], opacity=[(0.0, alpha)],
                            opacity_unit="alpha", unit_distance=dt0)
    sc = scene(classified_volume(np.full((2, 2, 2), 0.5), tf, value_range=(0, 1)), orthographic_along_x(),
               integrator={"type": "raymarch", "jitter": False, "opacity_threshold": 1.0, "step_size": step})
    tr = (1.0 - alpha) ** (2.0 / dt0)
    expected = np.array([1.0, 0.5, 0.25]) * (1.0 - tr) + tr * np.array([0.2, 0.5, 0.9])
    np.testing.assert_allclose(rgb(mi.render(sc))[1, 1], expected, rtol=1e-5)


# ---------------------------------------------------------------------- pre- vs post-classification


def test_pre_and_post_classification_agree_where_classification_is_linear():
    # A linear opacity commutes with interpolation; with a constant colour the
    # opacity-weighted colour is that colour. Rotated, anisotropic grid.
    rng = np.random.default_rng(7)
    data = rng.random((5, 6, 7))
    tf = transfer.Piecewise(colour=[(0.0, (0.3, 0.6, 0.9))], opacity=[(0.0, 0.2), (1.0, 3.0)])
    media = [mi.load_dict(classified_volume(data, tf, to_world=BOX, classification=c)).interior_medium()
             for c in ("post", "pre")]
    box = np.array(BOX.matrix)
    world = rng.uniform(-1.1, 1.1, (2000, 3)) @ box[:3, :3].T + box[:3, 3]
    p = mi.Point3f(world.T.astype(np.float32))
    (σ_post, c_post), (σ_pre, c_pre) = [m.eval_ea(p, None, True) for m in media]
    np.testing.assert_allclose(np.array(σ_pre), np.array(σ_post), rtol=2e-6, atol=1e-6)
    np.testing.assert_allclose(np.array(c_pre), np.array(c_post), rtol=2e-6)

    # ...and rendered: the marcher's sample points reach both the same way
    images = [rgb(mi.render(scene(classified_volume(data, tf, to_world=BOX, classification=c),
                                  perspective(res=24)))) for c in ("post", "pre")]
    assert np.abs(images[0] - images[1]).max() < 1e-5
    assert np.ptp(images[0]) > 0.1


def test_measuring_the_voxel_map_leaves_the_data_as_it_was():
    data = np.random.default_rng(2).random((3, 4, 5, 1)).astype(np.float32)
    volume = mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(data), "to_world": BOX})
    params = mi.traverse(volume)
    dr.enable_grad(params["data"])
    params.update()
    index = params["data"].array.index
    medium = mi.load_dict({"type": "classified", "volume": volume, "classification": "pre"})
    after = mi.traverse(medium.volume)["data"]
    assert after.array.index == index and dr.grad_enabled(after)
    assert np.array_equal(np.array(dr.detach(after)), data)


def test_pre_classification_follows_transfer_function_edits():
    data = np.linspace(0, 1, 4 * 4 * 4).reshape(4, 4, 4)
    tf = transfer.Piecewise(colour=[(0.0, (1.0, 1.0, 1.0))], opacity=[(0.0, 1.0), (1.0, 1.0)])
    shape = mi.load_dict(classified_volume(data, tf, classification="pre"))
    medium = shape.interior_medium()
    p = mi.Point3f(0.1, -0.2, 0.3)
    assert np.array(medium.eval_ea(p, None, True)[0])[0] == pytest.approx(1.0)
    params = mi.traverse(shape)
    params["interior_medium.transfer_function.opacity_values"] = mi.Float([5.0, 5.0])
    params.update()
    assert np.array(medium.eval_ea(p, None, True)[0])[0] == pytest.approx(5.0)
    assert float(dr.slice(medium.majorant)) == pytest.approx(5.0, rel=1e-4)


# ---------------------------------------------------------------------- empty-space skipping


def phantom_scene(classification, skip, tf, to_world=None, grid_to_world=None):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_tf_data", os.path.join(SCENES, "data", "make_tf_data.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    volume = classified_volume(module.phantom(64), tf, to_world=to_world, value_range=(0, 255), scale=3,
                               classification=classification)
    if grid_to_world is not None:
        volume["interior"]["volume"]["to_world"] = grid_to_world
    return scene(volume, perspective(res=24), background=(0.03, 0.03, 0.03),
                 integrator={"type": "raymarch", "jitter": False, "skip_empty": skip, "aovs": "n:steps"})


@pytest.mark.parametrize("classification", ["post", "pre"])
def test_skipping_follows_the_transfer_function_and_changes_no_pixel(kernel_history, classification):
    tf = transfer.ThreeColour(mid_position=0.5, opacity=[(0, 0), (0.15, 0), (0.3, 0.15), (0.85, 4), (1, 4)])
    skipping, marching = (phantom_scene(classification, skip, tf) for skip in (True, False))
    a, b = np.array(mi.render(skipping)), np.array(mi.render(marching))
    assert np.array_equal(a[..., :3], b[..., :3])
    assert a[..., 3].mean() < 0.75 * b[..., 3].mean()        # the air around the head is jumped over

    # Make the air visible: no brick may be skipped any more, and nothing recompiles
    params = mi.traverse(skipping)
    with kernel_history() as kernels:
        params["volume.interior_medium.transfer_function.opacity_values"] = mi.Float([0.3, 0.3, 0.15, 4, 4])
        params.update()
        a = np.array(mi.render(skipping))
    assert not new_kernels(kernels)
    params = mi.traverse(marching)
    params["volume.interior_medium.transfer_function.opacity_values"] = mi.Float([0.3, 0.3, 0.15, 4, 4])
    params.update()
    b = np.array(mi.render(marching))
    assert np.array_equal(a[..., :3], b[..., :3])
    assert a[..., 3].mean() == b[..., 3].mean()


def test_no_skipping_where_the_grid_does_not_fill_its_box():
    # A grid turned 90° about z in an axis-aligned cube has the same bounding box,
    # but its bricks are not the box's; and a grid over half the box is not either.
    tf = transfer.ThreeColour(opacity=[(0, 0), (0.15, 0), (0.3, 0.15), (0.85, 4), (1, 4)])
    fills = T().translate([-1, -1, -1]).scale(2)
    for grid in (T().rotate([0, 0, 1], 90) @ fills, T().scale([1, 1, 0.5]) @ fills):
        skipping, marching = (phantom_scene("post", skip, tf, grid_to_world=grid) for skip in (True, False))
        medium = [s for s in skipping.shapes() if s.interior_medium() is not None][0].interior_medium()
        assert medium.brick_grid(np.eye(4)) is None
        assert np.array_equal(np.array(mi.render(skipping)), np.array(mi.render(marching)))


# ---------------------------------------------------------------------- data range and bad input


def test_default_range_is_the_data_range_and_dtype_range_is_available():
    data = np.array([[[3, 40], [7, 250]]], np.uint8)
    params = mi.traverse(mi.load_dict(classified_volume(data, transfer.ThreeColour())))
    assert params["interior_medium.range_min"][0] == 3 and params["interior_medium.range_max"][0] == 250
    params = mi.traverse(mi.load_dict(classified_volume(data, transfer.ThreeColour(), value_range="dtype")))
    assert params["interior_medium.range_min"][0] == 0 and params["interior_medium.range_max"][0] == 255
    params = mi.traverse(mi.load_dict(classified_volume(data.astype(np.uint16), transfer.ThreeColour(),
                                                        value_range="dtype")))
    assert params["interior_medium.range_max"][0] == 65535


def test_data_range_ignores_nan_and_refuses_a_grid_with_no_number():
    from mitvol.media.classified import data_range

    def grid(values):
        return mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(np.asarray(values, np.float32)[..., None])})

    values = np.full((3, 5, 7), np.nan, np.float32)
    values[1, 2, 3], values[2, 4, 6] = -2.5, 9.0
    assert data_range(grid(values)) == (-2.5, 9.0)
    with warnings.catch_warnings(record=True) as record, \
            pytest.raises(ValueError, match="classified: the volume's data is empty or all NaN"):
        warnings.simplefilter("always")
        data_range(grid(np.full((2, 3, 1), np.nan)))
    assert not [w for w in record if issubclass(w.category, RuntimeWarning)]    # no numpy noise


def test_data_edits_move_an_automatic_range():
    shape = mi.load_dict(classified_volume(np.linspace(0, 1, 8).reshape(2, 2, 2), transfer.ThreeColour()))
    params = mi.traverse(shape)
    params["interior_medium.volume.data"] = mi.TensorXf(np.full((2, 2, 2, 1), 10.0, np.float32) +
                                                        np.arange(8, dtype=np.float32).reshape(2, 2, 2, 1))
    params.update()
    assert params["interior_medium.range_min"][0] == 10 and params["interior_medium.range_max"][0] == 17


@pytest.mark.parametrize("classification", ["post", "pre"])
def test_constant_data_warns_and_classifies_as_the_bottom_of_the_range(classification):
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=0.3, opacity=OPACITY)
    with pytest.warns(UserWarning, match=r"range \[0.7, 0.7\] is empty .* widened to \[0.7, 1.7\]"):
        sc = scene(classified_volume(np.full((3, 3, 3), 0.7), tf, classification=classification),
                   orthographic_along_x(), background=(0.2, 0.5, 0.9))
    img = rgb(mi.render(sc))
    assert np.all(np.isfinite(img))
    np.testing.assert_allclose(img[1, 1], closed_form_box(LOW, opacity(0.0), 2.0, (0.2, 0.5, 0.9)), rtol=1e-5)


def test_nan_intensities_classify_as_zero_and_give_no_nan_pixels():
    data = np.full((4, 4, 4), 0.5)
    data[1:3, 1:3, :] = np.nan
    data[0, 0, 0], data[3, 3, 3] = 0.0, 1.0
    tf = transfer.ThreeColour(opacity=[(0, 0), (1, 2)])
    # The data's smallest finite value is 0, so NaN (read as it, docs/volumes.md) is u = 0
    with pytest.warns(UserWarning, match="16 NaN"):
        sc = scene(classified_volume(data, tf), perspective(res=16))
    img = rgb(mi.render(sc))
    assert np.all(np.isfinite(img))
    for volpath_spp in (4,):
        with pytest.warns(UserWarning, match="16 NaN"):         # the load's one warning
            vp = scene(classified_volume(data, tf), perspective(res=16, sampler="independent", spp=volpath_spp),
                       integrator={"type": "volpath", "max_depth": 100})
        with warnings.catch_warnings():
            warnings.simplefilter("error")                      # and none while rendering
            assert np.all(np.isfinite(rgb(mi.render(vp))))


@pytest.mark.parametrize("m", [0.0, 1.0])
def test_degenerate_mid_position_renders_without_nan(m):
    data = np.linspace(0, 1, 4 * 4 * 4).reshape(4, 4, 4)       # every u from 0 to 1
    for classification in ("post", "pre"):
        tf = transfer.ThreeColour(mid_position=m, opacity=[(0, 0.5), (1, 2)])
        img = rgb(mi.render(scene(classified_volume(data, tf, classification=classification), perspective(res=16))))
        assert np.all(np.isfinite(img)) and img.std() > 1e-3


def medium_dict(**items):
    base = {"type": "classified",
            "volume": {"type": "gridvolume", "data": mi.TensorXf(np.linspace(0, 1, 8, dtype=np.float32)
                                                                  .reshape(2, 2, 2, 1))}}
    base.update(items)
    return base


@pytest.mark.parametrize("items, message", [
    ({"range_min": 0.5, "range_max": 0.5}, r"range_min = 0.5 >= range_max = 0.5"),
    ({"range_min": 2.0, "range_max": 1.0}, r"range_min = 2.0 >= range_max = 1.0"),
    ({"scale": -1.0}, r"scale = -1.0 is invalid: expected a finite value >= 0"),
    ({"scale": math.nan}, r"scale = nan is invalid"),
    ({"classification": "both"}, r'classification = "both" is invalid'),
    ({"volume": {"type": "constvolume", "value": 0.5}, "classification": "pre"},
     r'classification = "pre" needs a grid volume'),
    ({"volume": {"type": "gridvolume", "data": mi.TensorXf(np.zeros((2, 2, 2, 3), np.float32))}},
     r"the volume has 3 channels: expected one"),
    ({"transfer_function": {"type": "checkerboard"}}, r"expected one of mitvol's transfer functions"),
    ({"transfer_functon": {"type": "threecolour"}}, r'unknown nested object "transfer_functon"'),
])
def test_bad_medium_parameters_are_named(items, message):
    with raises(message):
        mi.load_dict(medium_dict(**items))


def test_bad_edits_are_refused():
    medium = mi.load_dict(medium_dict())
    params = mi.traverse(medium)
    params["range_max"] = 0.0
    with raises(r"range_min = 0.0 >= range_max = 0.0"):
        params.update()
    params["range_max"] = 1.0
    params["scale"] = -2.0
    with raises(r"scale = -2.0 is invalid"):
        params.update()


# ---------------------------------------------------------------------- XML and shipped scenes


def test_medium_builds_from_xml_with_a_grid_file(tmp_path):
    path = tmp_path / "ramp.vol"
    mi.VolumeGrid(np.linspace(0, 100, 27, dtype=np.float32).reshape(3, 3, 3, 1)).write(str(path))
    sc = mi.load_string(f"""<scene version="3.0.0">
        <integrator type="raymarch"><boolean name="jitter" value="false"/></integrator>
        <sensor type="perspective"><float name="fov" value="40"/>
            <transform name="to_world"><lookat origin="0, -4, 0" target="0, 0, 0" up="0, 0, 1"/></transform>
            <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
        </sensor>
        <shape type="cube" id="box"><bsdf type="null"/>
            <medium type="classified" name="interior">
                <volume type="gridvolume" name="volume">
                    <string name="filename" value="{path}"/>
                    <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/><scale value="2"/>
                        <translate value="-0.5, -0.5, -0.5"/></transform>
                </volume>
                <texture type="threecolour" name="transfer_function">
                    <rgb name="low" value="0, 0, 1"/><float name="mid_position" value="0.4"/>
                    <string name="opacity" value="0 0, 1 3"/>
                </texture>
                <float name="range_min" value="0"/><float name="range_max" value="200"/>
                <float name="scale" value="2"/>
            </medium>
        </shape>
        <emitter type="constant"/>
    </scene>""")
    params = mi.traverse(sc)
    assert params["box.interior_medium.range_max"][0] == 200
    assert params["box.interior_medium.transfer_function.mid_position"][0] == pytest.approx(0.4)
    img = rgb(mi.render(sc))
    assert np.all(np.isfinite(img)) and img.std() > 1e-3


MY_SCENES = ["tf_three_colour.xml", "tf_piecewise.xml", "tf_colour_map.xml"]


def test_phantom_data_matches_its_generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_tf_data", os.path.join(SCENES, "data", "make_tf_data.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--check"]) == 0


@pytest.mark.parametrize("name", MY_SCENES)
def test_transfer_function_scenes_render(name):
    sc = mi.load_file(os.path.join(SCENES, name), res="16", spp="1")
    img = rgb(mi.render(sc))
    assert np.all(np.isfinite(img)) and img.std() > 1e-3
