"""The volume's pose (``pose_rotation``, ``pose_translation`` of ``raymarch``): a posed
render equals the volume moved in the scene, its gradients converge to central
differences of the float64 reference, edits compile nothing, and what it cannot do
is refused by name."""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol.integrators.pose import pose_matrix, rotation_matrix, rotation_matrix_np
from conftest import new_kernels
import test_gradients_fd as G

T = mi.ScalarTransform4f


def blob(n=12) -> np.ndarray:
    """A smooth Gaussian blob that is zero (to float32) at the box's faces: the
    silhouette has no derivative the pose could miss."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    f = np.exp(-((x - 0.1) ** 2 / 0.12 + y ** 2 / 0.08 + (z + 0.05) ** 2 / 0.1))
    f[f < 1e-3] = 0.0
    return (0.9 * f).astype(np.float32).astype(np.float64)


MODEL = G.three_colour_model(data=blob(), opacity_x=np.array([0.0, 1.0]), opacity_y=np.array([0.0, 3.0]))
Ω, TRANSLATION = np.array([0.05, -0.1, 0.08]), np.array([0.03, -0.02, 0.01])
CENTRE = G.BOX[:3, 3]


def posed_scene(step, ω=Ω, t=TRANSLATION, box=G.BOX, extra=None, aovs=""):
    """``G.scene`` of the model in ``box``, with the pose on the integrator."""
    sc = G.scene(dict(MODEL, box=box), step, aovs=aovs)
    props = {"type": "raymarch", "jitter": False, "step_size": step, "opacity_threshold": 1.0}
    if ω is not None:
        props.update(pose_rotation=list(map(float, ω)), pose_translation=list(map(float, t)))
    if aovs:
        props["aovs"] = aovs
    props.update(extra or {})
    return mi.load_dict({"type": "scene", "integrator": props,
                         **{s.id(): s for s in sc.shapes()},
                         "env": {"type": "constant", "radiance": {"type": "rgb", "value": G.BACKGROUND.tolist()}}})


def camera(res=40):
    return mi.load_dict({"type": "perspective", "fov": 38,
                         "to_world": T().look_at([2.6, 1.7, 1.9], [0.05, 0.0, 0.0], [0, 0, 1]),
                         "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                         "sampler": {"type": "independent", "sample_count": 1}})


# ---------------------------------------------------------------------- the rotation


@pytest.mark.parametrize("ω", [(0.0, 0.0, 0.0), (1e-5, -2e-5, 0.5e-5), (0.004, 0.006, -0.003),
                               (0.3, -0.2, 0.9), (0.0, 0.0, math.pi - 1e-3), (2.0, 1.0, -1.5)])
def test_rotation_matrix_is_rodrigues_and_orthonormal(ω):
    got = np.array(rotation_matrix(mi.Vector3f(*ω)), np.float64).reshape(3, 3)
    np.testing.assert_allclose(got, rotation_matrix_np(ω), atol=2e-6)
    np.testing.assert_allclose(got @ got.T, np.eye(3), atol=2e-6)
    # the rotation vector is the axis of R, turned by its length
    if np.linalg.norm(ω) > 0:
        np.testing.assert_allclose(rotation_matrix_np(ω) @ np.asarray(ω), ω, atol=1e-12)
        assert math.isclose(np.trace(rotation_matrix_np(ω)), 1 + 2 * math.cos(np.linalg.norm(ω)), abs_tol=1e-12)


def test_rotation_matrix_has_a_finite_derivative_at_zero():
    ω = mi.Vector3f(0.0, 0.0, 0.0)
    dr.enable_grad(ω)
    R = rotation_matrix(ω)
    dr.backward(R[1][0] - R[0][1])          # d/dω_z of the off-diagonal pair: 2 at ω = 0
    np.testing.assert_allclose(np.array(dr.grad(ω), np.float64).ravel(), [0.0, 0.0, 2.0], atol=1e-6)


# ---------------------------------------------------------------------- the image


@pytest.mark.parametrize("ω, t", [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ((0.1, -0.2, 0.15), (0.05, -0.03, 0.02)),
                                  ((0.0, 0.0, 1.2), (-0.1, 0.2, 0.0))])
def test_a_posed_volume_renders_as_the_volume_moved(ω, t):
    step = 0.01
    moved = pose_matrix(ω, t, CENTRE) @ G.BOX
    posed = posed_scene(step, ω, t, aovs="d:depth,e:entry")
    plain = posed_scene(step, None, box=moved, aovs="d:depth,e:entry")
    a = np.array(mi.render(posed, sensor=camera()), np.float64)
    b = np.array(mi.render(plain, sensor=camera()), np.float64)
    assert np.abs(b[..., :3] - G.BACKGROUND).max() > 0.2                 # the blob is seen
    np.testing.assert_allclose(a[..., :3], b[..., :3], atol=2e-5)
    np.testing.assert_allclose(a[..., 3:], b[..., 3:], atol=2e-5)      # depth and entry in the world


def test_a_posed_odd_grid_seen_from_inside_renders_as_the_volume_moved():
    """A 13×7×11 grid (odd, prime sizes), the camera inside the posed box: the rays
    start in the volume, in the rest frame as in the world."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in (11, 7, 13)], indexing="ij")
    data = (0.8 * np.exp(-(x ** 2 / 0.3 + y ** 2 / 0.2 + z ** 2 / 0.25))).astype(np.float32).astype(np.float64)
    ω, t = (0.2, -0.1, 0.3), (0.04, 0.02, -0.03)
    moved = pose_matrix(ω, t, CENTRE) @ G.BOX
    inside = mi.load_dict({"type": "perspective", "fov": 70,
                           "to_world": T().look_at((CENTRE + np.asarray(t) + [0.05, 0.0, 0.0]).tolist(),
                                                   (CENTRE + [1.0, 0.3, 0.2]).tolist(), [0, 0, 1]),
                           "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
                           "sampler": {"type": "independent", "sample_count": 1}})

    def render(ω, t, box):
        sc = G.scene(dict(MODEL, data=data, box=box), 0.01)
        props = {"type": "raymarch", "jitter": False, "step_size": 0.01, "opacity_threshold": 1.0}
        if ω is not None:
            props.update(pose_rotation=list(ω), pose_translation=list(t))
        sc = mi.load_dict({"type": "scene", "integrator": props, **{s.id(): s for s in sc.shapes()},
                           "env": {"type": "constant", "radiance": {"type": "rgb", "value": G.BACKGROUND.tolist()}}})
        return np.array(mi.render(sc, sensor=inside), np.float64)

    a, b = render(ω, t, G.BOX), render(None, None, moved)
    assert np.abs(b - G.BACKGROUND).max() > 0.05                        # the blob is seen from inside
    np.testing.assert_allclose(a, b, atol=2e-5)


def test_pose_edits_compile_nothing_and_move_the_image(kernel_history):
    sc = posed_scene(0.01)
    params = mi.traverse(sc)
    assert params.flags("integrator.pose_rotation") & mi.ParamFlags.Differentiable.value == 0   # 0: differentiable
    first = np.array(mi.render(sc, sensor=camera()))
    with kernel_history() as kernels:
        params["integrator.pose_rotation"] = mi.Vector3f(0.2, 0.1, -0.3)
        params["integrator.pose_translation"] = mi.Vector3f(-0.05, 0.0, 0.04)
        params.update()
        second = np.array(mi.render(sc, sensor=camera()))
    assert new_kernels(kernels) == []
    moved = pose_matrix((0.2, 0.1, -0.3), (-0.05, 0.0, 0.04), CENTRE) @ G.BOX
    expected = np.array(mi.render(posed_scene(0.01, None, box=moved), sensor=camera()))
    assert np.abs(second - first).max() > 0.05
    np.testing.assert_allclose(second, expected, atol=2e-5)


# ---------------------------------------------------------------------- gradients


def reference_derivative(name, axis, ω=Ω, t=TRANSLATION, h=1e-4) -> float:
    e = np.zeros(3)
    e[axis] = h

    def radiance(dω, dt):
        return G.reference_radiance(dict(MODEL, box=pose_matrix(ω + dω, t + dt, CENTRE) @ G.BOX))
    if name == "pose_rotation":
        up, down = radiance(e, 0.0), radiance(-e, 0.0)
    else:
        up, down = radiance(0.0, e), radiance(0.0, -e)
    return float(np.sum(G.WEIGHTS * (up - down)) / (2.0 * h))


@pytest.mark.parametrize("name, axis, ω", [("pose_translation", 1, Ω), ("pose_translation", 0, Ω),
                                           ("pose_rotation", 0, Ω), ("pose_rotation", 2, Ω),
                                           ("pose_rotation", 1, np.zeros(3))])
def test_pose_gradients_agree_with_the_reference(name, axis, ω):
    """Forward and reverse mode against central differences of the float64 reference.

    The derivative is the midpoint sum of ``∂σ/∂θ`` along the ray, and ``∂σ/∂p`` of the
    trilinear field jumps at every voxel face: at a fixed lattice (jitter off) the sum's
    error is first order and uneven in the step (a translation: 0.13, 0.028, 0.0058 of 2.6
    at steps 0.01, 0.005, 0.0025), within 2e-2 at 0.0025 here. Jittered,
    the sum is an unbiased estimate of the integral's derivative: over 1024 lanes per ray
    its mean is within 2e-3."""
    expected = reference_derivative(name, axis, ω)
    tangent = mi.Vector3f(*[1.0 if i == axis else 0.0 for i in range(3)])
    key = "integrator." + name
    assert abs(expected) > 0.1
    forward = G.renderer_derivative(posed_scene(0.0025, ω), key, tangent, dr.ADMode.Forward)
    reverse = G.renderer_derivative(posed_scene(0.0025, ω), key, tangent, dr.ADMode.Backward)
    assert math.isclose(forward, reverse, rel_tol=1e-4, abs_tol=1e-6)
    assert abs(forward - expected) <= 2e-2 * max(abs(expected), 1.0), (forward, expected)
    jittered = [G.renderer_derivative(posed_scene(0.0025, ω, extra={"jitter": True}), key, tangent,
                                      dr.ADMode.Forward, spp=256, seed_grad=seed) for seed in range(4)]
    assert abs(np.mean(jittered) - expected) <= 2e-3 * abs(expected), (jittered, expected)


# ---------------------------------------------------------------------- refusals


@pytest.mark.parametrize("props, message", [
    ({"pose_rotation": [0.0, math.nan, 0.0]}, r"pose_rotation = \[0.0, nan, 0.0\] is invalid: expected three finite"),
    ({"pose_translation": [math.inf, 0.0, 0.0]}, r"pose_translation = \[inf, 0.0, 0.0\] is invalid"),
])
def test_bad_poses_are_refused_by_name(props, message):
    with pytest.raises(Exception, match=message):
        mi.load_dict({"type": "raymarch", **props})


def test_bad_pose_edits_are_refused():
    sc = posed_scene(0.01)
    params = mi.traverse(sc)
    params["integrator.pose_translation"] = mi.Vector3f(0.0, math.nan, 0.0)
    with pytest.raises(ValueError, match=r"pose_translation = \[0.0, nan, 0.0\] is invalid"):
        params.update()


@pytest.mark.parametrize("extra, model, message", [
    ({"clip_point_0": [0, 0, 0], "clip_normal_0": [0, 0, 1]}, {}, r"with clipping planes is not supported"),
    ({}, {"shading": {"k_a": 0.3, "k_d": 0.6, "k_s": 0.4, "shininess": 12.0}}, r"with a lit volume"),
])
def test_what_the_pose_cannot_do_is_refused(extra, model, message):
    sc = G.scene(dict(MODEL, **model), 0.01)
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "pose_rotation": [0.1, 0, 0], **extra},
                       **{s.id(): s for s in sc.shapes()}})
    with pytest.raises(ValueError, match=message):
        sc.integrator().prepare_scene(sc)           # what every render does first


def test_a_pose_needs_one_volume():
    a, b = G.scene(MODEL, 0.01).shapes()[0], G.scene(dict(MODEL, box=G.SHADED_BOX), 0.01).shapes()[0]
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch", "pose_rotation": [0.1, 0, 0]},
                       "a": a, "b": b})
    with pytest.raises(ValueError, match=r"move one box volume: the scene has 2 volume\(s\)"):
        sc.integrator().prepare_scene(sc)
