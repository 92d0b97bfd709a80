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


def _loss(jitter, data, seed):
    scene = _scene(jitter)
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(data)
    params.update()
    return float(np.mean(np.array(mi.render(scene, seed=seed)), dtype=np.float64))


@pytest.mark.parametrize("jitter", [False, True])
def test_reverse_mode_matches_finite_differences(jitter):
    scene = _scene(jitter)
    params = mi.traverse(scene)
    params.keep([KEY])
    dr.enable_grad(params[KEY])
    params.update()
    # The differential phase replays the rays of seed_grad: finite differences use them too.
    image = mi.render(scene, params, seed=1, seed_grad=7)
    dr.backward(dr.mean(image, axis=None))
    grad = np.array(dr.grad(params[KEY])).ravel()
    eps = 1e-2
    for i in (0, 5, 21, 42, 63):
        up, down = DATA.copy().ravel(), DATA.copy().ravel()
        up[i] += eps
        down[i] -= eps
        fd = (_loss(jitter, up.reshape(DATA.shape), 7) - _loss(jitter, down.reshape(DATA.shape), 7)) / (2 * eps)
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
