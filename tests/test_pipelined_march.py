"""The software-pipelined march (``raymarch``'s ``march_pipelined``, unshaded
post-classified volumes): its images and AOVs are bit for bit those of the plain march
(float, 16- and 8-bit texels, empty-space skipping on and off, jitter, a prime-sized
grid with NaN and infinite voxels, a camera inside the volume and one outside), and
only the media that split their sample take it."""

import warnings

import mitsuba as mi
import numpy as np
import pytest

import mitvol.integrators.raymarch as raymarch
import mitvol.transfer as transfer
from mitvol.io.scene_dict import classified_volume

T = mi.ScalarTransform4f
INSIDE, OUTSIDE = [0.3, -0.2, 0.1], [3.5, 2.2, 2.6]


def _data(shape=(13, 17, 11), top=None):
    """A blob on a prime-sized grid, with NaN and infinite voxels in it (or integers to ``top``)."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    f = np.clip(1.1 - np.sqrt(x**2 + 1.4 * y**2 + 0.7 * z**2), 0.0, 1.0) + 0.05 * np.sin(7 * x) * np.cos(5 * z)
    if top is not None:
        return np.clip(np.rint(f * top), 0, top)
    f[6, 8, 5], f[2, 3, 4], f[10, 12, 9] = np.nan, np.inf, -np.inf
    return f


def _scene(data, texels="float", eye=OUTSIDE, skip_empty=True, shading=False, classification="post",
           value_range=(0.0, 1.0)):
    tf = transfer.Piecewise(colour=[(0.0, (0.9, 0.6, 0.3)), (1.0, (0.3, 0.6, 0.9))],
                            opacity=[(0.0, 0.0), (0.25, 0.0), (1.0, 40.0)])
    volume = classified_volume(data, tf, to_world=T().scale([0.8, 0.6, 0.5]), value_range=value_range)
    volume["interior"]["texels"] = texels
    volume["interior"]["classification"] = classification
    if shading:
        volume["interior"]["shading"] = {"type": "blinn_phong"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # the non-finite voxels' warning
        return mi.load_dict({
            "type": "scene", "volume": volume,
            "integrator": {"type": "raymarch", "jitter": False, "skip_empty": skip_empty},
            "light": {"type": "directional", "direction": [-0.4, -0.6, -0.7]},
            "sensor": {"type": "perspective", "fov": 70,
                       "to_world": T().look_at(eye, [0.05, 0.02, 0.0], [0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 29, "height": 23, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 1}},
        })


def _both(scene, integrator=None):
    """The image of the plain march, then of the pipelined one (the setting restored)."""
    before = raymarch.PIPELINE
    try:
        images = []
        for on in (False, True):
            raymarch.PIPELINE = on
            images.append(np.array(mi.render(scene, integrator=integrator, seed=3)))
        return images
    finally:
        raymarch.PIPELINE = before


@pytest.mark.parametrize("texels", ["float", "uint16", "uint8"])
@pytest.mark.parametrize("eye", [INSIDE, OUTSIDE], ids=["inside", "outside"])
@pytest.mark.parametrize("skip_empty", [True, False])
def test_images_are_those_of_the_plain_march(texels, eye, skip_empty):
    data, value_range = (_data(top=255), (0.0, 255.0)) if texels == "uint8" else (_data(), (0.0, 1.0))
    plain, pipelined = _both(_scene(data, texels, eye, skip_empty, value_range=value_range))
    assert np.array_equal(plain, pipelined, equal_nan=True)
    assert np.any(plain != plain[0, 0])                  # the volume is in view


@pytest.mark.parametrize("jitter", [False, True])
def test_aovs_are_those_of_the_plain_march(jitter):
    """The step count, depth, opacity, entry and exit too (the exit is where the last
    step ends: the pipelined march has planned one more when it stops)."""
    integrator = mi.load_dict({"type": "raymarch", "jitter": jitter,
                               "aovs": "n:steps,d:depth,o:opacity,e:entry,x:exit"})
    for eye in (INSIDE, OUTSIDE):
        plain, pipelined = _both(_scene(_data(), eye=eye), integrator)
        assert np.array_equal(plain, pipelined, equal_nan=True)
        assert np.sum(plain[..., 3]) > 0.0                # steps were taken


def test_only_unshaded_post_classified_media_split():
    def medium(**kw):
        return _scene(_data(), **kw).shapes()[0].interior_medium()
    assert medium().splits_ea()
    assert not medium(shading=True).splits_ea()
    assert not medium(classification="pre").splits_ea()
