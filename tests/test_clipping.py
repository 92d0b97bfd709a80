"""Crop boxes and clipping planes (raymarch's crop_min/crop_max, clip_point_i/clip_normal_i):
exact chords against float64 geometry, in every mode, without recompiling."""


import mitsuba as mi
import numpy as np
import pytest

from mitvol import reference as R
from raytools import T, march, to_matrix
from test_modes import BOX, blob, rays, scene
from conftest import new_kernels

SIGMA = 1.3


def _homogeneous(integrator):
    return mi.load_dict({"type": "scene", "integrator": integrator,
                         "box": {"type": "cube", "to_world": BOX, "bsdf": {"type": "null"},
                                 "interior": {"type": "homogeneous", "albedo": 0.0, "sigma_t": SIGMA}},
                         "env": {"type": "constant", "radiance": 1.0}})


def _chords(o, d, crop, planes):
    """Float64 ``[t0, t1]`` of each ray through the box, cut by the crop box (in the
    box's [0, 1]³) and the planes (keeping the side the normal points to)."""
    m = to_matrix(BOX)
    t0, t1, hit = R.box_chord(o, d, m)
    if crop is not None:
        lo, hi = (np.asarray(c, np.float64) for c in crop)
        sub = m @ R.translate(2 * lo - 1) @ R.scale(2 * (hi - lo)) @ R.translate(0.5) @ R.scale(0.5)
        c0, c1, _ = R.box_chord(o, d, sub)
        t0, t1 = np.maximum(t0, c0), np.minimum(t1, c1)
    for p, n in planes:
        s0 = (o - p) @ n
        sd = d @ n
        with np.errstate(divide="ignore"):
            tp = -s0 / sd
        t0 = np.where(sd > 0, np.maximum(t0, tp), t0)
        t1 = np.where(sd < 0, np.minimum(t1, tp), t1)
    t0 = np.maximum(t0, 0.0)
    return t0, t1, hit & (t1 > t0)


CROP = ((0.1, 0.25, 0.0), (0.8, 1.0, 0.6))
PLANES = [(np.array([0.1, 0.0, 0.1]), np.array([0.3, -1.0, 0.2])), (np.array([0.0, 0.2, 0.0]), np.array([-1.0, 0.1, 0.0]))]


def _clip_props(crop=CROP, planes=PLANES):
    props = {}
    if crop is not None:
        props["crop_min"], props["crop_max"] = list(crop[0]), list(crop[1])
    for i, (p, n) in enumerate(planes):
        props[f"clip_point_{i}"], props[f"clip_normal_{i}"] = p.tolist(), n.tolist()
    return props


@pytest.mark.parametrize("crop, planes", [(CROP, []), (None, PLANES[:1]), (CROP, PLANES)])
def test_clipped_chords_are_exact(crop, planes):
    sc = _homogeneous({"type": "raymarch", "aovs": "en:entry,ex:exit", **_clip_props(crop, planes)})
    o, d = rays(500)
    L, aovs = march(sc, o, d)
    t0, t1, hit = _chords(o, d, crop, planes)
    chord = np.where(hit, t1 - t0, 0.0)
    np.testing.assert_allclose(L[:, 0], np.exp(-SIGMA * chord), atol=2e-6)
    entry = np.stack(aovs[0:3], 1)
    exit_ = np.stack(aovs[3:6], 1)
    np.testing.assert_allclose(entry[hit], (o + t0[:, None] * d)[hit], atol=1e-5)
    np.testing.assert_allclose(exit_[hit], (o + t1[:, None] * d)[hit], atol=1e-5)
    assert 0.2 < hit.mean() < 0.9                       # the cuts cut


def test_a_plane_cuts_a_mip_exactly():
    data = blob(empty_rim=False)
    point, normal = np.array([0.05, 0.0, 0.0]), np.array([1.0, 0.2, 0.0])
    window = (-0.4, 3.5)
    sc = scene({"type": "raymarch", "mode": "mip", "jitter": False, "step_size": 0.001 * 2 * 0.7 / 23,
                "window_min": window[0], "window_max": window[1], **_clip_props(None, [(point, normal)])}, data)
    o, d = rays(300)
    L, _ = march(sc, o, d)
    t0, t1, hit = _chords(o, d, None, [(point, normal)])
    # The reference projects the part of each chord beyond the plane: rays re-based there
    o2 = o + np.where(hit, t0, 0.0)[:, None] * d
    value, _ = R.project(data, to_matrix(BOX), o2, d, "max", t_max=np.where(hit, t1 - t0, 0.0))
    want = np.clip((value - window[0]) / (window[1] - window[0]), 0, 1)
    assert hit.sum() > 50
    np.testing.assert_allclose(L[hit, 0], want[hit], atol=1e-5)


@pytest.mark.parametrize("mode", ["composite", "mip", "average", "iso"])
def test_skipping_with_a_crop_is_bit_identical(mode):
    images = []
    for skip in (False, True):
        sc = scene({"type": "raymarch", "mode": mode, "jitter": False, "skip_empty": skip, "iso_value": 1.0,
                    **_clip_props()})
        images.append(march(sc, *rays(200))[0])
    np.testing.assert_array_equal(images[0], images[1])


def test_editing_the_cut_compiles_nothing(kernel_history):
    sc = mi.load_dict({"type": "scene",
                       "integrator": {"type": "raymarch", "id": "integrator", **_clip_props()},
                       "sensor": {"type": "perspective", "to_world": T().look_at([0, -3, 0], [0, 0, 0], [0, 0, 1]),
                                  "film": {"type": "hdrfilm", "width": 16, "height": 16}},
                       "box": _homogeneous({"type": "raymarch"}).shapes()[0],
                       "env": {"type": "constant", "radiance": 1.0}})
    params = mi.traverse(sc)
    first = np.array(mi.render(sc, spp=1))
    with kernel_history() as kernels:          # the edit too: checking a literal value compiled a kernel
        params["integrator.crop_max"] = mi.Vector3f(0.7, 0.9, 0.5)
        params["integrator.clip_normal_0"] = mi.Vector3f(-0.3, 1.0, 0.2)
        params.update()
        second = np.array(mi.render(sc, spp=1))
    assert not new_kernels(kernels)
    assert not np.array_equal(first, second)


@pytest.mark.parametrize("props, match", [
    ({"crop_min": [0.5, 0, 0], "crop_max": [0.4, 1, 1]}, "crop box .* is invalid"),
    ({"crop_max": [1.5, 1, 1]}, "crop box .* is invalid"),
    ({"clip_point_0": [0, 0, 0]}, "clip_point_0 and clip_normal_0 go together"),
    ({"clip_point_1": [0, 0, 0], "clip_normal_1": [0, 0, 0]}, "clip plane 0 .* is invalid"),
    ({"clip_point_6": [0, 0, 0], "clip_normal_6": [0, 0, 1]}, 'unknown propert.*"clip_point_6"'),
])
def test_bad_cuts_are_refused_by_name(props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "raymarch", **props})


def test_cuts_that_keep_every_box_whole_cut_nothing():
    """The viewer keeps a crop box of [0, 1]³ and a plane far behind the volume so that
    editing them compiles nothing: such cuts cut nothing (the tolerance's bound then
    keeps its end terms at the boxes' faces), and any that reach into a box do."""
    import types
    from mitvol.integrators.segments import Clipping
    box = types.SimpleNamespace(to_world=np.array(mi.ScalarTransform4f().translate([0.2, 0, 0]).rotate(
        [0, 0, 1], 30).scale([0.5, 0.4, 0.3]).matrix, np.float64))
    whole = (mi.Vector3f(0.0), mi.Vector3f(1.0))
    far = (mi.Point3f(0.0, 0.0, -1e30), mi.Vector3f(0.0, 0.0, 1.0))
    assert not Clipping(whole, [far]).cuts_into([box])
    assert Clipping((mi.Vector3f(0.0), mi.Vector3f(1.0, 1.0, 0.99)), [far]).cuts_into([box])
    assert Clipping(whole, [(mi.Point3f(0.2, 0.0, 0.25), mi.Vector3f(0.0, 0.0, -1.0))]).cuts_into([box])
    # a plane just outside the box's rotated corner keeps it whole; moved in past it, cuts
    corner = float(np.max(np.array([[x, y, z, 1] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
                          @ box.to_world.T @ [1.0, 0.0, 0.0, 0.0]))
    assert not Clipping(whole, [(mi.Point3f(corner + 1e-3, 0, 0), mi.Vector3f(-1.0, 0, 0))]).cuts_into([box])
    assert Clipping(whole, [(mi.Point3f(corner - 1e-3, 0, 0), mi.Vector3f(-1.0, 0, 0))]).cuts_into([box])
