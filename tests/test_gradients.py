"""Gradients by replay (radiative backpropagation): reverse and forward mode
against central finite differences of the same discrete scheme."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from raytools import T

KEY = "box.interior_medium.sigma_t.data"
DATA = np.random.default_rng(0).uniform(0.5, 2.0, (4, 4, 4, 1)).astype(np.float32)


def _scene(jitter):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "jitter": jitter, "step_size": 0.05},
        "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at([2.5, 1.5, 2], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(DATA),
                                         "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.5, 0.2]}}})


def _loss(make_scene, data, seed):
    """The mean of the image of ``make_scene()`` with the grid's data replaced."""
    scene = make_scene()
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(data)
    params.update()
    return float(np.mean(np.array(mi.render(scene, seed=seed)), dtype=np.float64))


def _reverse_gradient(scene):
    """``(image, d mean(image) / d data)``: reverse mode, the rays of seed 7 replayed."""
    params = mi.traverse(scene)
    params.keep([KEY])
    dr.enable_grad(params[KEY])
    params.update()
    image = mi.render(scene, params, seed=1, seed_grad=7)
    dr.backward(dr.mean(image, axis=None))
    return image, np.array(dr.grad(params[KEY])).ravel()


def _central_difference(make_scene, data, i, eps):
    """Central difference of :func:`_loss` in voxel ``i``, with the rays of seed 7 (the
    differential phase replays those of seed_grad)."""
    up, down = data.copy().ravel(), data.copy().ravel()
    up[i] += eps
    down[i] -= eps
    return (_loss(make_scene, up.reshape(data.shape), 7) - _loss(make_scene, down.reshape(data.shape), 7)) / (2 * eps)


@pytest.mark.parametrize("jitter", [False, True])
def test_reverse_mode_matches_finite_differences(jitter):
    _, grad = _reverse_gradient(_scene(jitter))
    for i in (0, 5, 21, 42, 63):
        fd = _central_difference(lambda: _scene(jitter), DATA, i, 1e-2)
        assert grad[i] == pytest.approx(fd, rel=2e-3, abs=2e-7), i
    assert np.all(grad < 0)           # more extinction, darker image in front of a light background


def test_forward_mode_matches_reverse_mode():
    direction = np.random.default_rng(3).normal(size=DATA.shape).astype(np.float32)
    scene = _scene(False)
    params = mi.traverse(scene)
    params.keep([KEY])
    dr.enable_grad(params[KEY])
    params.update()
    image = mi.render(scene, params, seed=1, seed_grad=7)
    dr.set_grad(params[KEY], mi.TensorXf(direction))
    forward = float(np.mean(np.array(dr.forward_to(image)), dtype=np.float64))

    scene = _scene(False)
    params = mi.traverse(scene)
    params.keep([KEY])
    dr.enable_grad(params[KEY])
    params.update()
    dr.backward(dr.mean(mi.render(scene, params, seed=1, seed_grad=7), axis=None))
    reverse = float(np.sum(np.array(dr.grad(params[KEY])) * direction, dtype=np.float64))
    assert forward == pytest.approx(reverse, rel=1e-4)


def _dense_scene(threshold):
    # Optical depth 10-30 across the box: most rays stop early at the default threshold
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "jitter": False, "step_size": 0.05,
                                        "opacity_threshold": threshold},
        "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at([2.5, 1.5, 2], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(DATA * 8.0),
                                         "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.5, 0.2]}}})


@pytest.mark.parametrize("threshold", [0.9, 0.99])
def test_gradients_with_early_termination_are_those_of_the_whole_rays(threshold):
    # The image stops rays at the threshold; its gradient is that of the image without
    # termination: central differences of the threshold-1 render (the stopped image's
    # own derivative, which counts the background let through at the stop as if nothing
    # behind absorbed it, is tens of per cent off here)
    image, grad = _reverse_gradient(_dense_scene(threshold))
    for i in (3, 11, 48, 56):                      # voxels on the faces the camera sees
        fd = _central_difference(lambda: _dense_scene(1.0), DATA * 8.0, i, 5e-2)
        assert grad[i] == pytest.approx(fd, rel=5e-3, abs=1e-7), (i, grad[i], fd)
    # and the image itself still stops its rays: darker behind than the whole-ray image
    # can differ only where rays stopped, by at most (1 - θ) of the background
    whole = np.array(mi.render(_dense_scene(1.0), seed=1))
    assert np.abs(np.array(image) - whole).max() <= (1 - threshold) * 1.0 + 1e-6
