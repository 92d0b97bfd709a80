"""mitvol.reference: the float64 emission–absorption reference.

Checked against closed forms (to 1e-10 or better), against Mitsuba's own
``gridvolume`` interpolant and perspective sensor (to float32 round-off), against
``volpath`` on a transmittance scene (within its Monte Carlo error) and against
``raymarch``, which must converge to it at second order in the step size.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import erf

from mitvol import reference as R

ST = mi.ScalarTransform4f
BG = np.array([0.3, 0.6, 0.1])


# ------------------------------------------------------------------ helpers

def sheared_box() -> np.ndarray:
    """A box with rotation, non-uniform scale, shear and translation."""
    rot = np.array(ST().rotate(list(np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])), 37.0).matrix,
                   np.float64)
    shear = np.eye(4)
    shear[0, 1], shear[2, 0] = 0.3, -0.2
    return R.translate([0.4, -0.3, 0.2]) @ rot @ shear @ R.scale([0.7, 0.5, 1.1])


def rays_at_box(box, n, rng, inside_fraction=0.2):
    """Unit rays from a sphere around the box towards points in and around it; some
    start inside the box (the camera-inside case)."""
    centre = box[:3, 3]
    radius = 3.0 * np.linalg.norm(box[:3, :3], axis=0).max()
    u = rng.normal(size=(n, 3))
    o = centre + radius * u / np.linalg.norm(u, axis=1, keepdims=True)
    k = int(inside_fraction * n)
    o[:k] = rng.uniform(-0.9, 0.9, (k, 3)) @ box[:3, :3].T + centre
    target = rng.uniform(-1.3, 1.3, (n, 3)) @ box[:3, :3].T + centre
    d = target - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def cyrus_beck_chord(box, o, d):
    """Chord ``[t0, t1]`` (t ≥ 0) through the parallelepiped with the 8 corners
    ``box·(±1, ±1, ±1)``, clipped against its 6 world-space face planes (built from the
    corners, not from the inverse matrix: an independent check of the slab test)."""
    signs = [tuple(2 * np.array(s) - 1) for s in np.ndindex(2, 2, 2)]
    corners = {s: box[:3, :3] @ np.array(s, float) + box[:3, 3] for s in signs}
    centre = box[:3, 3]
    t0, t1 = np.zeros(len(o)), np.full(len(o), np.inf)
    for axis in range(3):
        for side in (-1, 1):
            face = [v for s, v in corners.items() if s[axis] == side]
            n = np.cross(face[1] - face[0], face[2] - face[0])
            n *= np.sign(n @ (face[0] - centre))            # outward
            denom = d @ n
            num = (face[0] - o) @ n                          # > 0: origin on the inner side
            with np.errstate(divide="ignore"):
                t = num / denom
            t0 = np.where(denom < 0, np.maximum(t0, t), t0)
            t1 = np.where(denom > 0, np.minimum(t1, t), t1)
            t1 = np.where((denom == 0) & (num < 0), -np.inf, t1)
    return t0, np.maximum(t1, t0)


def hull_grid_to_world(box, res_xyz):
    """A grid ``to_world`` whose outermost texel centres lie on the box faces, so that
    the interpolant is unclamped (and affine data stays affine) inside the box."""
    res = np.asarray(res_xyz, float)
    a = 2.0 * res / (res - 1.0)                   # box coordinate per grid coordinate
    return box @ R.translate(-1.0 - 0.5 * a / res) @ R.scale(a)


def affine_field(res_xyz, a0, grad):
    """``a0 + grad·ξ`` at the texel centres, ξ the box coordinate of a hull grid."""
    axes = [np.linspace(-1.0, 1.0, n) for n in res_xyz]
    Z, Y, X = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return a0 + grad[0] * X + grad[1] * Y + grad[2] * Z


def box_coords(box, p):
    inv = np.linalg.inv(box)
    return p @ inv[:3, :3].T + inv[:3, 3]


def interaction_at(points, kind=mi.Interaction3f):
    it = dr.zeros(kind, len(points))
    it.p = mi.Point3f(*[mi.Float(points[:, k]) for k in range(3)])
    return it


def blob_grid(n=16):
    """Two Gaussian blobs on an n³ grid with a zero border (no clamping artefacts)."""
    x = (np.arange(n) + 0.5) / n * 2 - 1
    Z, Y, X = np.meshgrid(x, x, x, indexing="ij")
    g = (np.exp(-((X - 0.2) ** 2 + (Y + 0.1) ** 2 + Z ** 2) / (2 * 0.3 ** 2))
         + 0.6 * np.exp(-((X + 0.35) ** 2 + (Y - 0.3) ** 2 + (Z + 0.2) ** 2) / (2 * 0.2 ** 2)))
    g[[0, -1]] = 0.0
    g[:, [0, -1]] = 0.0
    g[:, :, [0, -1]] = 0.0
    return g


# ------------------------------------------------------------------ Mitsuba conventions

def test_interpolant_is_mitsubas_gridvolume():
    """Trilinear, texel-centred, edge-clamped, with a general affine to_world, also
    outside [0, 1]³ -- and a vertex-centred or unclamped lookup would fail this test."""
    rng = np.random.default_rng(1)
    data = rng.random((3, 4, 5))                           # Z, Y, X: all extents distinct
    to_world = sheared_box() @ R.translate(-1.0) @ R.scale(2.0)
    vol = mi.load_dict({"type": "gridvolume", "grid": mi.VolumeGrid(data[..., None].astype(np.float32)),
                        "to_world": ST(to_world)})
    u = rng.uniform(-0.4, 1.4, (4000, 3))
    p = u @ to_world[:3, :3].T + to_world[:3, 3]
    mine = R.grid_interpolate(data.astype(np.float32), to_world, p)
    theirs = np.array(vol.eval_1(interaction_at(p)), np.float64)
    assert np.abs(mine - theirs).max() < 2e-6

    # The same points under the other common conventions are far off.
    res = np.array([5, 4, 3])
    vertex = R.grid_interpolate(data, to_world @ R.translate(-0.5 / (res - 1)) @ R.scale(res / (res - 1)), p)
    assert np.abs(vertex - theirs).max() > 0.05


def test_interpolant_of_an_rgb_grid():
    rng = np.random.default_rng(12)
    data = rng.random((3, 4, 5, 3)).astype(np.float32)
    vol = mi.load_dict({"type": "gridvolume", "grid": mi.VolumeGrid(data)})
    p = rng.uniform(-0.3, 1.3, (1000, 3))
    theirs = np.array(vol.eval(interaction_at(p)), np.float64).T
    assert np.abs(R.grid_interpolate(data, np.eye(4), p) - theirs).max() < 2e-6


def test_rgb_grid_medium_is_three_grey_ones():
    """Per-channel σ (an RGB grid) integrates each channel as its own grey medium."""
    rng = np.random.default_rng(13)
    box = sheared_box()
    data = rng.random((5, 6, 4, 3))
    o, d = rays_at_box(box, 300, rng)
    colour = np.array([0.2, 0.4, 0.8])
    rgb = R.integrate(R.GridMedium(data, box, 2.0, colour), o, d, BG)
    for k in range(3):
        grey = R.integrate(R.GridMedium(data[..., k], box, 2.0, colour), o, d, BG)
        assert np.abs(rgb.tau[:, k] - grey.tau[:, k]).max() < 1e-14
        assert np.abs(rgb.L[:, k] - grey.L[:, k]).max() < 1e-14
    assert np.abs(rgb.L - (colour * (1 - rgb.T) + rgb.T * BG)).max() < 1e-14


def test_interpolant_is_the_heterogeneous_medium_sigma_t():
    rng = np.random.default_rng(2)
    data = rng.random((6, 5, 7))
    box = sheared_box()
    medium = mi.load_dict({"type": "heterogeneous", "scale": 2.5, "albedo": 0.0,
                           "sigma_t": {"type": "gridvolume", "to_world": ST(R.default_grid_to_world(box)),
                                       "grid": mi.VolumeGrid(data[..., None].astype(np.float32))}})
    p = rng.uniform(-1.0, 1.0, (2000, 3)) @ box[:3, :3].T + box[:3, 3]
    _, _, sigma_t = medium.get_scattering_coefficients(interaction_at(p, mi.MediumInteraction3f))
    theirs = np.array(sigma_t, np.float64)[0]
    mine = 2.5 * R.grid_interpolate(data.astype(np.float32), R.default_grid_to_world(box), p)
    assert np.abs(mine - theirs).max() < 5e-6


def test_unnormalised_rotation_axis_places_grid_and_box_apart():
    """Pitfall pinned here: Mitsuba's rotate() with a non-unit axis (e.g. XML
    <rotate x="1" y="1" z="0">) builds a matrix that is not a rotation but stores
    its transpose as the inverse. Meshes use the matrix, gridvolume the stored
    inverse, so the grid is not where the box is. The reference takes matrices at face
    value; to reproduce such a grid, pass grid_to_world = inv(T.inverse().matrix)."""
    rng = np.random.default_rng(3)
    data = rng.random((4, 4, 4))
    t = ST().rotate([1, 1, 0], 30)
    m = np.array(t.matrix, np.float64)
    assert np.abs(m[:3, :3] @ m[:3, :3].T - np.eye(3)).max() > 0.2
    vol = mi.load_dict({"type": "gridvolume", "to_world": t,
                        "grid": mi.VolumeGrid(data[..., None].astype(np.float32))})
    p = rng.uniform(-0.5, 1.5, (1000, 3))
    theirs = np.array(vol.eval_1(interaction_at(p)), np.float64)
    effective = np.linalg.inv(np.array(t.inverse().matrix, np.float64))
    assert np.abs(R.grid_interpolate(data, effective, p) - theirs).max() < 2e-6
    assert np.abs(R.grid_interpolate(data, m, p) - theirs).max() > 0.1


@pytest.mark.parametrize("fov_axis", ["x", "y", "diagonal", "smaller", "larger"])
@pytest.mark.parametrize("size", [(24, 16), (15, 22)])
def test_pixel_rays_are_the_perspective_sensors(fov_axis, size):
    width, height = size
    origin, target, up = [2.2, 1.8, 2.6], [0.1, -0.2, 0.3], [0.1, 0.0, 1.0]
    sensor = mi.load_dict({"type": "perspective", "fov": 35.0, "fov_axis": fov_axis, "near_clip": 0.05,
                           "to_world": ST().look_at(origin=origin, target=target, up=up),
                           "film": {"type": "hdrfilm", "width": width, "height": height}})
    o, d = R.pixel_rays(width, height, R.look_at(origin, target, up), 35.0, fov_axis, near_clip=0.05)
    col, row = np.meshgrid(np.arange(width), np.arange(height))
    pos = np.stack([(col + 0.5) / width, (row + 0.5) / height], -1).reshape(-1, 2)
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(pos[:, 0], pos[:, 1]), mi.Point2f(0.5, 0.5))
    assert np.abs(np.array(ray.o).T.reshape(height, width, 3) - o).max() < 1e-6
    assert np.abs(np.array(ray.d).T.reshape(height, width, 3) - d).max() < 1e-6
    assert np.abs(np.linalg.norm(d, axis=-1) - 1.0).max() < 1e-14
    # Sub-pixel offsets: the same rays, one more axis.
    o4, d4 = R.pixel_rays(width, height, R.look_at(origin, target, up), 35.0, fov_axis, 0.05,
                          offsets=[[0.5, 0.5], [0.0, 0.0]])
    assert o4.shape == (height, width, 2, 3)
    assert np.abs(d4[:, :, 0] - d).max() < 1e-15


# ------------------------------------------------------------------ closed forms

def test_homogeneous_box_against_an_independent_chord():
    rng = np.random.default_rng(4)
    box = sheared_box()
    o, d = rays_at_box(box, 3000, rng)
    sigma, color = np.array([0.7, 1.3, 2.1]), np.array([0.2, 0.5, 0.9])
    res = R.integrate(R.HomogeneousMedium(box, sigma, color), o, d, BG)
    t0, t1 = cyrus_beck_chord(box, o, d)
    ell = t1 - t0
    assert 0.05 < res.hit.mean() < 0.95 and (ell > 0).sum() == res.hit.sum()
    T = np.exp(-sigma * ell[:, None])
    assert np.abs(res.T - T).max() < 1e-12
    assert np.abs(res.L - (color * (1.0 - T) + T * BG)).max() < 1e-12
    assert np.array_equal(res.L[~res.hit], np.broadcast_to(BG, res.L[~res.hit].shape))

    # t_max per ray cuts the chord.
    t_max = rng.uniform(0.0, 8.0, len(o))
    cut = R.integrate(R.HomogeneousMedium(box, sigma, color), o, d, BG, t_max=t_max)
    ell_cut = np.maximum(np.minimum(t1, t_max) - t0, 0.0)
    assert np.abs(cut.tau - sigma * ell_cut[:, None]).max() < 1e-12


def test_axis_parallel_face_and_grazing_rays_give_no_nan():
    box = np.eye(4)
    o = np.array([[-3.0, 1.0, 0.0],    # in the face plane y = 1: outside (as raymarch's slab test)
                  [-3.0, -1.0, 0.5],   # in the face plane y = -1
                  [-3.0, 0.5, 0.5],    # parallel to two faces, inside their slabs
                  [-3.0, 1.0, 1.0],    # along an edge
                  [1.0, 0.0, 0.0],     # on the exit face, leaving
                  [0.0, 0.0, 0.0]])    # inside
    d = np.tile([1.0, 0.0, 0.0], (len(o), 1))
    res = R.integrate(R.HomogeneousMedium(box, 2.0, 1.0), o, d, 0.5)
    assert np.all(np.isfinite(res.L)) and np.all(np.isfinite(res.T))
    assert res.hit.tolist() == [False, False, True, False, False, True]
    assert res.tau[2, 0] == pytest.approx(4.0, abs=1e-15) and res.tau[5, 0] == pytest.approx(2.0, abs=1e-15)
    grid = R.ClassifiedMedium(np.ones((3, 3, 3)), box, R.TransferFunction([0.0], [2.0], [0.0], [[1, 1, 1]]))
    res_g = R.integrate(grid, o, d, 0.5)
    assert np.abs(res_g.L - res.L).max() < 1e-14


@pytest.mark.parametrize("path", ["grid", "classified"])
def test_linear_ramp_optical_depth(path):
    """σ affine in space is affine along every ray: τ = D (σ_f + σ_b)/2."""
    rng = np.random.default_rng(5)
    box = sheared_box()
    res_xyz = (5, 7, 4)
    a0, grad = 2.5, np.array([0.5, -0.7, 0.9])
    data = affine_field(res_xyz, a0, grad)
    gw = hull_grid_to_world(box, res_xyz)
    if path == "grid":
        medium = R.GridMedium(data, box, scale=1.5, grid_to_world=gw)
    else:
        # Opacity affine in s over the data's range, with a collinear interior control point
        # so that the TF-crossing splits run without changing the function.
        lo, hi = a0 - 2.5, a0 + 2.5                      # s in [0.08, 0.92]
        tf = R.TransferFunction([0.0, 0.37, 1.0], [lo, 0.37 * 5 + lo, 5 + lo], [0.0], [[1.0, 1.0, 1.0]])
        medium = R.ClassifiedMedium(data, box, tf, (lo, hi), scale=1.5, grid_to_world=gw)
    o, d = rays_at_box(box, 2000, rng)
    res = R.integrate(medium, o, d, BG)
    t0, t1 = cyrus_beck_chord(box, o, d)
    sig = lambda t: 1.5 * (a0 + box_coords(box, o + t[:, None] * d) @ grad)   # noqa: E731
    tau = (t1 - t0) * (sig(t0) + sig(t1)) / 2.0
    assert np.abs(res.tau[:, 0] - tau).max() < 1e-11
    assert np.abs(res.tau[:, 0] - tau).max() / tau.max() < 1e-13


def test_constant_colour_with_any_sigma():
    """With constant colour, L = c (1 - T) + T L_bg for any σ: the quadrature of the
    emission term must agree with the exact optical depth."""
    rng = np.random.default_rng(6)
    box = sheared_box()
    data = rng.random((9, 7, 8)) * 4.0 - 1.0
    colour = np.array([0.8, 0.3, 0.55])
    tf = R.TransferFunction([0.1, 0.25, 0.3, 0.6, 0.61, 0.9], [0.0, 5.0, 0.2, 3.0, 0.0, 9.0],
                            [0.0, 1.0], [colour, colour])
    o, d = rays_at_box(box, 1500, rng)
    for scale in (0.3, 3.0, 300.0, 1e7):      # nearly transparent to opaque within a voxel
        res = R.integrate(R.ClassifiedMedium(data, box, tf, (-1.0, 3.0), scale), o, d, BG)
        assert np.abs(res.L - (colour * (1.0 - res.T) + res.T * BG)).max() < 1e-13


@pytest.mark.parametrize("sigma", [0.4, 3.0, 150.0])
def test_constant_sigma_and_linear_colour(sigma):
    """Constant σ, colour linear from L_f to L_b along the ray (dvr-references §1.2):
    L = L_f (1 - T) + (L_b - L_f) [(1 - T)/τ - T] + T L_bg, with expm1 for 1 - T."""
    rng = np.random.default_rng(7)
    box = sheared_box()
    res_xyz = (4, 6, 5)
    a0, grad = 0.5, np.array([0.2, 0.15, -0.1])           # s in [0.05, 0.95]
    data = affine_field(res_xyz, a0, grad)
    c0, c1 = np.array([0.1, 0.9, 0.4]), np.array([1.0, 0.2, 0.7])
    tf = R.TransferFunction([0.5], [1.0], [0.0, 1.0], [c0, c1])
    medium = R.ClassifiedMedium(data, box, tf, (0.0, 1.0), sigma, hull_grid_to_world(box, res_xyz))
    o, d = rays_at_box(box, 1500, rng)
    res = R.integrate(medium, o, d, BG)
    t0, t1 = cyrus_beck_chord(box, o, d)
    hit = t1 > t0
    colour = lambda t: c0 + (a0 + box_coords(box, o + t[:, None] * d) @ grad)[:, None] * (c1 - c0)  # noqa: E731
    Lf, Lb = colour(t0), colour(t1)
    tau = (sigma * (t1 - t0))[:, None]
    T = np.exp(-tau)
    one_minus_T = -np.expm1(-tau)
    with np.errstate(invalid="ignore", divide="ignore"):
        bracket = np.where(tau > 0, one_minus_T / tau - T, 0.0)
    L = Lf * one_minus_T + (Lb - Lf) * bracket + T * BG
    assert np.abs(res.L[hit] - L[hit]).max() < 1e-12
    assert np.abs(res.T - T).max() < 1e-12


def test_transfer_function_step():
    """A step in the TF (two control points at one position) is split at exactly,
    so a ray along an intensity ramp sees τ = σ × (length above the step)."""
    box = np.eye(4)
    res_xyz = (6, 3, 3)
    data = affine_field(res_xyz, 0.5, np.array([0.5, 0.0, 0.0]))        # s = (1 + x)/2
    tf = R.TransferFunction([0.3, 0.3], [0.0, 2.0], [0.3, 0.3], [[0, 0, 0], [1.0, 0.5, 0.25]])
    medium = R.ClassifiedMedium(data, box, tf, (0.0, 1.0), 1.0, hull_grid_to_world(box, res_xyz))
    y = np.linspace(-0.9, 0.9, 7)
    o = np.stack([np.full(7, -2.0), y, 0.3 * y], axis=1)
    res = R.integrate(medium, o, np.tile([1.0, 0.0, 0.0], (7, 1)), BG)
    ell = 1.0 - (2 * 0.3 - 1.0)                                          # x from -0.4 to 1
    assert np.abs(res.tau - 2.0 * ell).max() < 1e-14
    T = math.exp(-2.0 * ell)
    assert np.abs(res.L - (np.array([1.0, 0.5, 0.25]) * (1 - T) + T * BG)).max() < 1e-14


def test_implicit_gaussian_blob_against_erf():
    """τ of a Gaussian blob along a ray has a closed form (dvr-references §1.2)."""
    rng = np.random.default_rng(8)
    box = R.scale(1.5)
    centre, s, s0 = np.array([0.2, -0.1, 0.3]), 0.35, 4.0
    colour = np.array([0.6, 0.2, 0.9])
    medium = R.ImplicitMedium(box, lambda p: s0 * np.exp(-((p - centre) ** 2).sum(-1) / (2 * s * s)),
                              lambda p: np.broadcast_to(colour, p.shape), panels=24)
    o, d = rays_at_box(box, 500, rng, inside_fraction=0.1)
    res = R.integrate(medium, o, d, BG, order=16)
    t0, t1 = cyrus_beck_chord(box, o, d)
    tc = np.einsum("ij,ij->i", centre - o, d)                # closest approach
    b2 = ((o + tc[:, None] * d - centre) ** 2).sum(-1)
    tau = (s0 * np.exp(-b2 / (2 * s * s)) * s * math.sqrt(math.pi / 2)
           * (erf((t1 - tc) / (math.sqrt(2) * s)) - erf((t0 - tc) / (math.sqrt(2) * s))))
    assert np.abs(res.tau[:, 0] - tau).max() < 1e-10
    T = np.exp(-tau)[:, None]
    assert np.abs(res.L - (colour * (1 - T) + T * BG)).max() < 1e-10


# ------------------------------------------------------------------ general classified media

def classified_random_medium(rng, scale=2.0):
    box = sheared_box()
    data = rng.random((6, 5, 7))
    tf = R.TransferFunction([0.2, 0.35, 0.5, 0.7, 0.9], [0.0, 3.0, 0.5, 4.0, 1.0],
                            [0.0, 0.4, 0.6, 1.0], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
    return R.ClassifiedMedium(data, box, tf, (0.0, 1.0), scale), box


def test_classified_agrees_with_an_adaptive_ode_solve():
    """On random data with a multi-point TF, against a pointwise evaluation of the
    interpolant and TF integrated as an ODE (DOP853, rtol 1e-13): an independent path
    through the same field that knows nothing of pieces or crossings."""
    rng = np.random.default_rng(9)
    medium, box = classified_random_medium(rng)
    o, d = rays_at_box(box, 6, rng, inside_fraction=0.2)
    res = R.integrate(medium, o, d, 0.3)
    t0, t1 = cyrus_beck_chord(box, o, d)
    for i in np.flatnonzero(t1 > t0):
        def rhs(t, y):
            s = R.grid_interpolate(medium.data, medium.grid_to_world, (o[i] + t * d[i])[None])[0, 0]
            sig = medium.scale * medium.tf.opacity(s)
            return np.concatenate([[sig], np.exp(-y[0]) * sig * medium.tf.colour(s)])
        sol = solve_ivp(rhs, (t0[i], t1[i]), np.zeros(4), method="DOP853", rtol=1e-13, atol=1e-15)
        tau, emitted = sol.y[0, -1], sol.y[1:, -1]
        assert abs(res.tau[i, 0] - tau) < 1e-9
        assert np.abs(res.L[i] - (emitted + math.exp(-tau) * 0.3)).max() < 1e-9


def test_quadrature_is_converged_to_round_off():
    rng = np.random.default_rng(10)
    medium, box = classified_random_medium(rng, scale=40.0)
    o, d = rays_at_box(box, 300, rng)
    fine = R.integrate(medium, o, d, BG, order=24, tau_max=0.25)
    for order, tau_max in ((12, 1.0), (16, 1.0), (12, 0.5)):
        res = R.integrate(medium, o, d, BG, order=order, tau_max=tau_max)
        assert np.abs(res.L - fine.L).max() < 1e-14
    assert np.abs(R.integrate(medium, o, d, BG, chunk=7).L - fine.L).max() < 1e-14


def test_implicit_medium_reproduces_a_smooth_grid_field():
    """Same smooth field as callables and as a classified grid (constant TF opacity
    slope, so σ is the interpolant): panels converge to the exact grid result."""
    rng = np.random.default_rng(11)
    box = sheared_box()
    res_xyz = (5, 6, 4)
    data = affine_field(res_xyz, 0.5, np.array([0.2, -0.2, 0.1]))
    gw = hull_grid_to_world(box, res_xyz)
    tf = R.TransferFunction([0.0, 1.0], [0.0, 3.0], [0.0, 1.0], [[1, 0, 0], [0, 0, 1]])
    grid = R.ClassifiedMedium(data, box, tf, (0.0, 1.0), 1.0, gw)
    field = lambda p: R.grid_interpolate(data, gw, p)                         # noqa: E731
    implicit = R.ImplicitMedium(box, lambda p: 3.0 * field(p), lambda p: tf.colour(field(p)), panels=3)
    o, d = rays_at_box(box, 400, rng)
    a, b = R.integrate(grid, o, d, BG), R.integrate(implicit, o, d, BG)
    assert np.abs(a.L - b.L).max() < 1e-13


def test_bad_input_is_refused_with_the_parameter_named():
    box = np.eye(4)
    tf = R.TransferFunction([0.0], [1.0], [0.0], [[1, 1, 1]])
    medium = R.ClassifiedMedium(np.ones((2, 2, 2)), box, tf)
    o, d = np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 2.0, 0]])
    with pytest.raises(ValueError, match=r"\|directions\[1\]\| = 2\.0"):
        R.integrate(medium, o, d)
    with pytest.raises(ValueError, match="directions.shape"):
        R.integrate(medium, o, d[:1])
    with pytest.raises(ValueError, match="opacity_x .*non-decreasing"):
        R.TransferFunction([0.5, 0.2], [0, 1], [0.0], [[0, 0, 0]])
    with pytest.raises(ValueError, match="colour_y.shape"):
        R.TransferFunction([0.0], [1.0], [0.0, 1.0], [[0, 0, 0]])
    with pytest.raises(ValueError, match="opacity_y .*>= 0"):
        R.TransferFunction([0.0], [-1.0], [0.0], [[0, 0, 0]])
    with pytest.raises(ValueError, match="data_range"):
        R.ClassifiedMedium(np.ones((2, 2, 2)), box, tf, (1.0, 1.0))
    with pytest.raises(ValueError, match="min\\(data\\)"):
        R.GridMedium(-np.ones((2, 2, 2)), box)
    with pytest.raises(ValueError, match="det\\(to_world\\)"):
        R.HomogeneousMedium(np.diag([1.0, 1.0, 0.0, 1.0]), 1.0)
    with pytest.raises(ValueError, match="fov_axis"):
        R.pixel_rays(4, 4, np.eye(4), 30.0, "z")
    with pytest.raises(ValueError, match="t_max.shape"):
        R.integrate(medium, np.zeros((2, 3)), np.tile([1.0, 0, 0], (2, 1)), t_max=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="background.shape"):
        R.integrate(medium, np.zeros((2, 3)), np.tile([1.0, 0, 0], (2, 1)), np.zeros((3, 3)))


# ------------------------------------------------------------------ against Mitsuba's integrators

RES = 32
CAMERA = dict(origin=[2.2, 1.8, 2.6], target=[0.0, 0.0, 0.0], up=[0.0, 0.0, 1.0])
FOV = 35.0
ENV = np.array([1.0, 0.9, 0.8])
SIGMA_SCALE = 3.0


@pytest.fixture(scope="module")
def blob_scene():
    """A rotated, scaled box holding the blob grid (albedo 0) before a constant
    environment, as a scene factory for any integrator and sampler, and its reference medium."""
    box_t = ST().rotate(list(np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)), 30.0) @ ST().scale([0.7, 0.5, 0.6])
    box = np.array(box_t.matrix, np.float64)
    data = blob_grid(16)

    def make(integrator, sampler):
        return mi.load_dict({
            "type": "scene", "integrator": integrator,
            "sensor": {"type": "perspective", "fov": FOV, "to_world": ST().look_at(**CAMERA), "sampler": sampler,
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "box": {"type": "cube", "to_world": box_t, "bsdf": {"type": "null"},
                    "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": SIGMA_SCALE,
                                 "sigma_t": {"type": "gridvolume", "to_world": ST(R.default_grid_to_world(box)),
                                             "grid": mi.VolumeGrid(data[..., None].astype(np.float32))}}},
            "env": {"type": "constant", "radiance": {"type": "rgb", "value": ENV.tolist()}}})
    return make, R.GridMedium(data.astype(np.float32), box, scale=SIGMA_SCALE)


def test_volpath_transmittance_within_monte_carlo_error(blob_scene):
    """volpath (albedo 0) estimates E[T]·L_bg per pixel, averaged over the pixel (box
    filter, random positions): compare with the reference averaged over the pixel by
    4×4 Gauss points. K independent passes give each pixel's sample variance."""
    make, medium = blob_scene
    offsets, weights = R.gauss_pixel_offsets(4)
    o, d = R.pixel_rays(RES, RES, R.look_at(**CAMERA), FOV, offsets=offsets)
    ref = np.einsum("hwsc,s->hwc", R.integrate(medium, o, d, ENV).L, weights)
    # The sub-pixel quadrature itself is far below the Monte Carlo error (checked at 8×8).
    offsets8, weights8 = R.gauss_pixel_offsets(8)
    o8, d8 = R.pixel_rays(RES, RES, R.look_at(**CAMERA), FOV, offsets=offsets8)
    assert np.abs(np.einsum("hwsc,s->hwc", R.integrate(medium, o8, d8, ENV).L, weights8) - ref).max() < 1e-5

    scene = make({"type": "volpath", "max_depth": 1000}, {"type": "independent", "sample_count": 64})
    K = 32
    passes = np.array([np.array(mi.render(scene, spp=64, seed=k), np.float64) for k in range(K)])
    mean, var = passes.mean(0), passes.var(0, ddof=1)
    diff = mean - ref
    # (1) The image mean, per channel, within 4 standard errors.
    se = np.sqrt(var.sum(axis=(0, 1)) / K) / diff[..., 0].size
    assert np.all(np.abs(diff.mean(axis=(0, 1))) < 4.0 * se), (diff.mean(axis=(0, 1)), se)
    # (2) Per pixel, the residual over its standard error is Student-t with K-1 degrees of
    # freedom: the mean of t² over P pixels is ν/(ν-2) with spread √(Var(t²)/P).
    sel = (ref[..., 0] > 0.05) & (ref[..., 0] < 0.95) & (var[..., 0] > 0)
    t2 = diff[..., 0][sel] ** 2 / (var[..., 0][sel] / K)
    nu = K - 1
    mean_t2 = nu / (nu - 2)
    sd = math.sqrt((3 * nu ** 2 / ((nu - 2) * (nu - 4)) - mean_t2 ** 2) / t2.size)
    assert t2.size > 100
    assert abs(t2.mean() - mean_t2) < 5.0 * sd, (t2.mean(), mean_t2, sd)


def test_raymarch_converges_to_the_reference_at_second_order(blob_scene):
    """raymarch with jitter off, no early termination, pixel-centre rays (stratified
    sampler without jitter at 1 spp): RMSE over the box's pixels against the reference
    falls as h², down to float32 round-off. The fitted log-log slope over four
    halvings is the order (pairwise ratios wander, ±0.3, as the steps fall differently
    on the lattice's kinks)."""
    make, medium = blob_scene
    o, d = R.pixel_rays(RES, RES, R.look_at(**CAMERA), FOV)
    ref = R.integrate(medium, o, d, ENV)
    steps = 0.05 / 2.0 ** np.arange(5)
    rmse = []
    for h in steps:
        scene = make({"type": "raymarch", "step_size": float(h), "jitter": False, "opacity_threshold": 1.0},
                     {"type": "stratified", "sample_count": 1, "jitter": False})
        err = np.array(mi.render(scene, spp=1), np.float64) - ref.L
        rmse.append(float(np.sqrt((err[ref.hit] ** 2).mean())))
    rmse = np.array(rmse)
    slope = np.polyfit(np.log(steps[:4]), np.log(rmse[:4]), 1)[0]
    assert 1.8 < slope < 2.2, (steps, rmse)
    assert rmse[-1] < 5e-6, rmse           # the float32 floor is about 1e-6


def test_raymarch_emission_converges_to_the_reference_on_a_classified_medium():
    """The emission term: mitvol's ``classified`` medium with a ``piecewise`` TF
    (several colour and opacity points, all in [0, 1], where its clamping of the
    normalised intensity and ours agree) against the reference's classified medium
    with the same control points. Second order down to float32 round-off."""
    from mitvol.io.scene_dict import classified_volume
    from mitvol.transfer import Piecewise

    n = 24
    x = (np.arange(n) + 0.5) / n * 2 - 1
    Z, Y, X = np.meshgrid(x, x, x, indexing="ij")
    r = np.sqrt(X ** 2 + Y ** 2)
    data = ((1 - np.sin(np.pi * Z / 2) + 0.25 * (1 + np.cos(6 * np.pi * np.cos(np.pi * r / 2)))) / 2.5
            ).astype(np.float32)                         # a Marschner–Lobb-like signal at f_M = 3
    c_pos, c_val = [0.0, 0.4, 0.6, 1.0], [[0.1, 0.2, 1.0], [0.2, 1.0, 0.3], [1.0, 0.9, 0.1], [1.0, 0.2, 0.1]]
    o_pos, o_val = [0.0, 0.3, 0.5, 0.7, 1.0], [0.0, 0.5, 4.0, 1.0, 6.0]
    box_t = ST().rotate(list(np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)), 30.0) @ ST().scale([0.7, 0.5, 0.6])
    box = np.array(box_t.matrix, np.float64)
    env = np.array([0.2, 0.2, 0.25])
    volume = classified_volume(data, Piecewise(colour=list(zip(c_pos, c_val)), opacity=list(zip(o_pos, o_val))),
                               box_t, (0.0, 1.0), 2.0)
    medium = R.ClassifiedMedium(data, box, R.TransferFunction(o_pos, o_val, c_pos, c_val), (0.0, 1.0), 2.0)
    o, d = R.pixel_rays(RES, RES, R.look_at(**CAMERA), FOV)
    ref = R.integrate(medium, o, d, env)
    assert ref.T[ref.hit].min() < 0.01 and np.ptp(ref.L[ref.hit]) > 0.5    # opaque parts and colour

    steps = 0.05 / 2.0 ** np.arange(5)
    rmse = []
    for h in steps:
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "raymarch", "step_size": float(h), "jitter": False, "opacity_threshold": 1.0},
            "sensor": {"type": "perspective", "fov": FOV, "to_world": ST().look_at(**CAMERA),
                       "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "box": volume, "env": {"type": "constant", "radiance": {"type": "rgb", "value": env.tolist()}}})
        err = np.array(mi.render(scene, spp=1), np.float64) - ref.L
        rmse.append(float(np.sqrt((err[ref.hit] ** 2).mean())))
    slope = np.polyfit(np.log(steps), np.log(rmse), 1)[0]
    assert 1.8 < slope < 2.2, (steps, rmse)
    assert rmse[-1] < 3e-5, rmse


def test_reference_imports_numpy_and_the_standard_library_only():
    """The reference shares no code with the renderer: loaded on its own in a fresh
    interpreter (as a top-level package, so ``mitvol/__init__``, which imports Mitsuba,
    does not run), it pulls in numpy and the standard library only — neither Dr.Jit nor
    Mitsuba nor any other part of mitvol — and integrates."""
    import subprocess
    import sys
    import textwrap
    from pathlib import Path

    package = Path(R.__file__).parent
    code = textwrap.dedent(f"""
        import importlib.util, sys
        before = set(sys.modules)
        spec = importlib.util.spec_from_file_location(
            "standalone_reference", {str(package / "__init__.py")!r},
            submodule_search_locations=[{str(package)!r}])
        ref = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = ref
        spec.loader.exec_module(ref)
        r = ref.integrate(ref.HomogeneousMedium(ref.scale(1.0), 2.0, 0.5), [[0.0, 0.0, -3.0]], [[0.0, 0.0, 1.0]])
        assert abs(r.T[0, 0] - 2.718281828459045 ** -4.0) < 1e-15, r.T
        new = {{name.split(".")[0] for name in set(sys.modules) - before}}
        print(sorted(new - set(sys.stdlib_module_names) - {{"numpy", "standalone_reference"}}))
        print(sorted(name for name in sys.modules if name.split(".")[0] in ("drjit", "mitsuba", "mitvol")))
    """)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == ["[]", "[]"], run.stdout
