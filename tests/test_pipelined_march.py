"""The software-pipelined march (``raymarch``'s ``march_pipelined``, unshaded
post-classified volumes): its images and AOVs are bit for bit those of the plain march
(float, 16- and 8-bit texels, empty-space skipping on and off, jitter, a prime-sized
grid with NaN and infinite voxels, a camera inside the volume and one outside), and
only the media that split their sample take it."""


import mitsuba as mi
import numpy as np
import pytest

import mitvol.integrators.raymarch as raymarch
from blobscene import INSIDE, OUTSIDE, blob_data, blob_scene
from conftest import traces_of

_data, _scene = blob_data, blob_scene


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
    plain, pipelined = _both(_scene(data, texels, eye=eye, skip_empty=skip_empty, value_range=value_range))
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


def _traced_once_per_render(scene, calls):
    """``calls`` (:func:`conftest.traces_of`) grows by one per render of ``scene``, with
    and without the steps AOV (which adds the step counter to the loop's state)."""
    for integrator in (None, mi.load_dict({"type": "raymarch", "jitter": False, "aovs": "n:steps"})):
        calls.clear()
        np.array(mi.render(scene, integrator=integrator))
        assert len(calls) == 1


def test_the_loop_is_traced_once_per_render(monkeypatch):
    """What the loop only reads stays out of its state (``march_pipelined``'s namespace),
    so Dr.Jit has no redundant loop variable to drop and records the loop body once, not
    twice: the composite step is traced once per render (it was twice)."""
    scene = _scene(_data())
    mi.render(scene)
    calls = traces_of(monkeypatch, raymarch, "step_terms")
    _traced_once_per_render(scene, calls)


def test_the_plain_march_is_traced_once_too(monkeypatch):
    """The plain march (here: shaded) keeps its invariants, the integrator included, out
    of its loop state, and ``δL`` too where backward mode only reads it: the composite
    step is traced once per render, primal with and without the steps AOV, and in a
    gradient's differential phase (twice before: Dr.Jit recorded the loop again to drop
    the variables that never change)."""
    import drjit as dr

    scene = _scene(_data(), shading=True)
    mi.render(scene)
    calls = traces_of(monkeypatch, raymarch, "step_terms")
    _traced_once_per_render(scene, calls)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith(".data"))
    params.keep([key])
    dr.enable_grad(params[key])
    params.update()
    calls.clear()
    # The image, then render_backward's primal pass and its replay: one trace each
    image = mi.render(scene, params, seed=1, seed_grad=7)
    dr.backward(dr.mean(image, axis=None))
    assert len(calls) == 3
    assert np.any(np.array(dr.grad(params[key])) != 0.0)
