"""Unmasked gathers (``mitvol.gathers``): the march's images are bit for bit those of
masked gathers (float, 16- and 8-bit texels, pre-classification, shaded and not,
empty-space skipping on and off, a prime-sized grid with NaN and infinite voxels, a
camera inside the volume and one outside whose rays mostly miss it), the march
kernel's gathers carry no mask, and the masks stay where they must (outside symbolic
code, on differentiated data, and when disabled)."""

import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from blobscene import INSIDE, OUTSIDE, blob_data, blob_scene
from mitvol import gathers

T = mi.ScalarTransform4f


@pytest.fixture
def masked_and_unmasked():
    """Renders ``scene`` with masked and with unmasked gathers (the setting restored)."""
    def render(scene):
        images = []
        before = gathers.enabled()
        try:
            for on in (False, True):
                gathers.set_enabled(on)
                images.append(np.array(mi.render(scene)))
        finally:
            gathers.set_enabled(before)
        return images
    return render


def _data(shape=(13, 17, 11), top=None):
    return blob_data(shape, top)


def _scene(data, texels, shading, eye, skip_empty=True, **kw):
    return blob_scene(data, texels=texels, shading=shading, eye=eye, skip_empty=skip_empty, **kw)


@pytest.mark.parametrize("texels", ["float", "uint16"])
@pytest.mark.parametrize("shading", [False, True])
@pytest.mark.parametrize("eye", [INSIDE, OUTSIDE], ids=["inside", "outside"])
def test_images_are_those_of_masked_gathers(masked_and_unmasked, texels, shading, eye):
    masked, unmasked = masked_and_unmasked(_scene(_data(), texels, shading, eye))
    assert np.abs(masked[..., :3] - masked[..., :3].mean()).max() > 0.05      # something is seen
    assert np.array_equal(masked, unmasked, equal_nan=True)


@pytest.mark.parametrize("skip_empty", [False, True])
def test_uint8_texels_and_no_skipping_too(masked_and_unmasked, skip_empty):
    scene = _scene(_data((11, 7, 13), top=255), "uint8", True, OUTSIDE, skip_empty, value_range=(0.0, 255.0))
    masked, unmasked = masked_and_unmasked(scene)
    assert np.array_equal(masked, unmasked, equal_nan=True)


@pytest.mark.parametrize("eye", [INSIDE, OUTSIDE], ids=["inside", "outside"])
def test_pre_classification_too(masked_and_unmasked, eye):
    masked, unmasked = masked_and_unmasked(_scene(_data(), "float", True, eye, classification="pre"))
    assert np.abs(masked[..., :3] - masked[..., :3].mean()).max() > 0.05
    assert np.array_equal(masked, unmasked, equal_nan=True)


@pytest.mark.parametrize("mode", ["mip", "average", "iso"])
def test_the_projection_and_iso_modes_too(masked_and_unmasked, mode):
    scene = _scene(_data(), "float", False, OUTSIDE)
    extra = {"iso_value": 0.5} if mode == "iso" else {}
    integrator = mi.load_dict({"type": "raymarch", "jitter": False, "mode": mode, **extra})
    images = []
    before = gathers.enabled()
    try:
        for on in (False, True):
            gathers.set_enabled(on)
            images.append(np.array(mi.render(scene, integrator=integrator)))
    finally:
        gathers.set_enabled(before)
    assert np.abs(images[0][..., :3] - images[0][..., :3].mean()).max() > 0.05
    assert np.array_equal(images[0], images[1], equal_nan=True)


def _gather_masks(ir: str):
    """Per ``llvm.masked.gather`` call of the IR: whether its mask is a splat of true."""
    splats = set(re.findall(r"(%p\w+) = shufflevector <\d+ x i1> (%p\w+)_1, ", ir))
    trues = set(re.findall(r"(%p\w+)_1 = insertelement <\d+ x i1> undef, i1 1, i32 0", ir))
    masks = re.findall(r"call <\d+ x \w+> @llvm\.masked\.gather\.[^(]+\([^,]+, i32 \d+, <\d+ x i1> (%p\w+)", ir)
    return [m in {s for s, _ in splats} and m in trues for m in masks]


def _march_ir(scene):
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.eval(mi.render(scene))
        history = dr.kernel_history()
    kernels = [k for k in history if k["type"] == dr.KernelType.JIT and "ir" in k]
    ir = max(kernels, key=lambda k: len(k["ir"].getvalue()))["ir"].getvalue()   # the march
    return ir


@pytest.mark.parametrize("texels,gathers_per_step", [("float", 1 + 8 + 27), ("uint16", 1 + 4 + 18)])
def test_the_march_gathers_without_masks(texels, gathers_per_step):
    """Every gather of the shaded march (brick distance, lookup, gradient) carries the
    constant true mask, which LLVM's AVX2 targets load without per-lane branches; with
    the setting off, none does."""
    scene = _scene(_data(), texels, True, OUTSIDE)
    before = gathers.enabled()
    try:
        unmasked = _gather_masks(_march_ir(scene))
        gathers.set_enabled(False)
        masked = _gather_masks(_march_ir(scene))
    finally:
        gathers.set_enabled(before)
    assert len(unmasked) == len(masked) == gathers_per_step
    assert all(unmasked) and not any(masked)


def test_masks_stay_outside_symbolic_code_and_on_differentiated_data():
    data = mi.Float(np.arange(10, dtype=np.float32))
    diff = mi.Float(data)
    dr.enable_grad(diff)
    with gathers.unmasked(mi.Bool(False), data) as mask:         # not in a loop: kept
        assert isinstance(mask, mi.Bool) and dr.width(mask) == 1
    seen = []

    def body(i, acc):
        with gathers.unmasked(i < 2, data) as mask:
            seen.append(mask is True)
            v = dr.gather(mi.Float, data, mi.UInt32(dr.clip(mi.Int32(i) * 3, 0, 9)), mask)
        with gathers.unmasked(i < 2, diff) as mask:              # attached to AD: kept
            seen.append(mask is True)
        return i + 1, acc + v

    with gathers.allowed():
        _, acc = dr.while_loop((mi.UInt32(0), mi.Float(0.0)), lambda i, acc: i < 4, body)
    assert seen == [True, False]
    assert float(acc[0]) == 0.0 + 3.0 + 6.0 + 9.0
    dr.while_loop((mi.UInt32(0), mi.Float(0.0)), lambda i, acc: i < 4, body)   # not allowed(): kept
    assert seen == [True, False, False, False]


@pytest.mark.parametrize("classification", ["post", "pre"])
def test_volpath_keeps_its_masks(classification):
    """Mitsuba's volpath reaches the medium through a symbolic virtual call, whose body
    reads the texture's address per lane (null outside the call): there the gathers keep
    their masks (an unmasked one crashed the process) and the images are the same."""
    scene = _scene(_data(), "float", False, OUTSIDE, classification=classification)
    vp = mi.load_dict({"type": "volpath", "max_depth": 64})
    images = []
    before = gathers.enabled()
    try:
        for on in (False, True):
            gathers.set_enabled(on)
            images.append(np.array(mi.render(scene, integrator=vp, spp=4, seed=3)))
    finally:
        gathers.set_enabled(before)
    assert np.array_equal(images[0], images[1], equal_nan=True)


_EIGHT_LANES = r"""
import json, sys
from mitvol.llvm import select_libllvm
select_libllvm()
import drjit as dr, mitsuba as mi
mi.set_variant("llvm_ad_rgb")
from benchmarks.common.width import force_vector_width
force_vector_width(8)
sys.path.insert(0, "tests")
import test_gathers as t
ir = t._march_ir(t._scene(t._data(), sys.argv[1], True, t.OUTSIDE))
print(json.dumps({"masks": t._gather_masks(ir), "width8": "<8 x float>" in ir and "<16 x float>" not in ir}))
"""


@pytest.mark.parametrize("texels", ["float", "uint16"])
def test_the_8_lane_march_gathers_without_masks(texels):
    """At 8 lanes (the AVX2 target ``haswell``, forced in a process of its own) the
    march's gathers carry the constant true mask too: the kernel LLVM scalarizes into
    loads without per-lane branches."""
    import json
    import os
    import pathlib
    import subprocess
    import sys
    root = pathlib.Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", _EIGHT_LANES, texels], cwd=root, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["width8"]
    assert len(got["masks"]) == (36 if texels == "float" else 23) and all(got["masks"])
