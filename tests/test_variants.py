"""Registration across variant switches, and the same code on another variant."""

import mitsuba as mi
import numpy as np

import mitvol


def _render(res=8):
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raymarch", "jitter": False},
        "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": res, "height": res},
                   "to_world": mi.ScalarTransform4f().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}},
        "env": {"type": "constant"}})
    return np.array(mi.render(scene))


def test_switching_variants_reregisters_the_plugins():
    try:
        mi.set_variant("llvm_ad_mono")
        mono = _render()
        mi.set_variant("llvm_ad_rgb")
        rgb = _render()
    finally:
        mi.set_variant("llvm_ad_rgb")
    # An orthographic view along z through the unit cube: T = exp(-0.5·2) in every pixel.
    np.testing.assert_allclose(mono[..., 0], np.exp(-1.0), rtol=1e-6)
    np.testing.assert_allclose(rgb[..., :3], np.exp(-1.0), rtol=1e-6)


def test_register_refuses_unsupported_variants():
    try:
        mi.set_variant("scalar_rgb")        # the callback skips it silently
        try:
            mitvol.register()
        except RuntimeError as e:
            assert "scalar_rgb" in str(e) and "not supported" in str(e)
        else:
            raise AssertionError("register() accepted scalar_rgb")
    finally:
        mi.set_variant("llvm_ad_rgb")
