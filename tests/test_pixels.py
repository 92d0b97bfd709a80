"""One ray per pixel written straight into the film's block (``mitvol.integrators.pixels``):
the film is bit for bit what Mitsuba's splat makes of the same samples (RGB and RGBA
films, AOVs, a crop window of odd size, jitter), the block's expanded reduction is gone
from the frame, and what the direct write cannot take (several samples per pixel,
another filter) keeps the splat."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitvol.integrators.pixels as pixels
from blobscene import INSIDE, blob_data, blob_scene

CASES = {
    "rgb": {},
    "rgba": {"film": {"pixel_format": "rgba"}},
    "aovs": {"integrator": {"aovs": "n:steps,d:depth,o:opacity"}},
    "rgba+aovs": {"film": {"pixel_format": "rgba"}, "integrator": {"aovs": "o:opacity,e:entry"}},
    "crop": {"film": {"crop_offset_x": 5, "crop_offset_y": 3, "crop_width": 17, "crop_height": 13}},
    "jitter": {"integrator": {"jitter": True}},
    "shaded": {"shading": True},
    "inside": {"eye": INSIDE, "shading": True},
}


def _splatted(scene, monkeypatch, **kwargs):
    """The image through Mitsuba's splat (the direct write turned off), then the image
    and film bitmap through the direct write."""
    with monkeypatch.context() as m:
        m.setattr(pixels, "writes_directly", lambda film, spp: False)
        splat = np.array(mi.render(scene, seed=7, **kwargs))
        splat_bitmap = np.array(scene.sensors()[0].film().bitmap())
    direct = np.array(mi.render(scene, seed=7, **kwargs))
    return splat, direct, splat_bitmap, np.array(scene.sensors()[0].film().bitmap())


@pytest.mark.parametrize("case", CASES)
def test_the_film_is_the_splats_bit_for_bit(case, monkeypatch):
    options = dict(CASES[case])
    scene = blob_scene(blob_data(), shading=options.pop("shading", False), **options)
    assert pixels.writes_directly(scene.sensors()[0].film(), 1)
    splat, direct, splat_bitmap, bitmap = _splatted(scene, monkeypatch)
    assert splat.shape == direct.shape
    assert np.array_equal(splat, direct, equal_nan=True)
    assert np.array_equal(splat_bitmap, bitmap, equal_nan=True)
    assert np.any(direct[..., 0] != direct[0, 0, 0])        # the volume is in view
    if case.startswith("rgba"):
        alpha = direct[..., 3]
        assert np.any((alpha > 0.01) & (alpha < 0.99))      # the opacity, not the 0/1 mask


def _frame_kernels(scene, kernel_history):
    mi.render(scene)
    with kernel_history() as kernels:
        dr.eval(mi.render(scene))
    # a frame's own small memsets (counters, a few bytes) are not the block's
    return [k["type"] for k in kernels if k["type"] != dr.KernelType.Memcpy and k["size"] >= 29 * 23]


def test_the_frame_has_no_expanded_reduction(kernel_history, monkeypatch):
    """With Mitsuba's splat the LLVM backend zeroes one block per thread and sums them
    (a memset and a block reduction); the direct write has neither: the march and
    ``develop()`` are the frame."""
    scene = blob_scene(blob_data())
    with monkeypatch.context() as m:
        m.setattr(pixels, "writes_directly", lambda film, spp: False)
        splat = _frame_kernels(scene, kernel_history)
    assert dr.KernelType.BlockReduce in splat and dr.KernelType.Memset in splat
    direct = _frame_kernels(scene, kernel_history)
    assert dr.KernelType.BlockReduce not in direct and dr.KernelType.Memset not in direct
    assert direct.count(dr.KernelType.JIT) == 2


@pytest.mark.parametrize("change", ["spp", "filter"])
def test_what_the_direct_write_cannot_take_keeps_the_splat(change, monkeypatch):
    scene = blob_scene(blob_data(), sample_count=4 if change == "spp" else 1,
                       film={"rfilter": {"type": "gaussian"}} if change == "filter" else None,
                       integrator={"jitter": True})
    film = scene.sensors()[0].film()
    assert not pixels.writes_directly(film, scene.sensors()[0].sampler().sample_count())
    splat, direct, _, _ = _splatted(scene, monkeypatch)
    assert np.array_equal(splat, direct, equal_nan=True)


def test_an_spp_override_of_one_writes_directly(monkeypatch):
    """A scene sampled 4 times per pixel rendered with ``spp=1``: the same film either way."""
    scene = blob_scene(blob_data(), sample_count=4)
    splat, direct, _, _ = _splatted(scene, monkeypatch, spp=1)
    assert np.array_equal(splat, direct, equal_nan=True)


def test_develop_false_is_refused_in_one_line():
    scene = blob_scene(blob_data())
    with pytest.raises(ValueError, match=r"develop = False is invalid: expected develop = True"):
        scene.integrator().render(scene, develop=False)
