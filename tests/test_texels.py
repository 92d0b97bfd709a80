"""Compact texels (``mitvol.media.texels``): packed integer voxels, their lookups and
gradients against the float64 interpolant of ``mitvol.reference.lattice`` and the
27-voxel gradient of the float32 grid, exact on integer data and within the stated
bound on quantised data; the ``classified`` medium's choice of them, and its images."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitvol.transfer as transfer
from mitvol.geometry import box_to_index
from mitvol.io.scene_dict import classified_volume
from mitvol.media.texels import CompactTexels, choose, lattice, pack
from mitvol.reference.lattice import grid_interpolate
from mitvol.shading.gradient import grid_gradient

from conftest import new_kernels

T = mi.ScalarTransform4f


def _np(x):
    return np.array(x, np.float64)


def _box(turned):
    box = T().translate([0.3, -0.2, 0.1])
    if turned:
        box = box.rotate([0.2, 0.9, 0.4], 29)
    return np.array(box.scale([0.7, 0.4, 0.9]).matrix, np.float64)


def _points(box, n, rng, margin=1.0):
    """Points of the box ``box·[-1, 1]³``, its corners and faces (a few ulps either
    side: where the texture clamps) among them."""
    local = rng.uniform(-margin, margin, (n, 3))
    edge = local[: n // 8]
    edge[:] = np.sign(edge) * (1.0 + rng.uniform(-1e-6, 1e-6, edge.shape))
    return local @ box[:3, :3].T + box[:3, 3]


def _texels(data, box, mode):
    data32 = np.ascontiguousarray(data, np.float32)
    chosen = choose(data32, mode)
    assert chosen is not None
    res = data.shape[::-1]
    to_index = mi.Matrix4f(box_to_index(box, res).astype(np.float32))
    return CompactTexels(mi.Float(data32.ravel()), res, *chosen), to_index


def _p(points):
    return mi.Point3f(*[mi.Float(c) for c in points.astype(np.float32).T])


def _grid_to_world(box):
    return box @ np.array(T().translate(-1.0).scale(2.0).matrix, np.float64)


SHAPES = [(5, 7, 11), (1, 4, 9), (13, 2, 1), (1, 1, 1), (17, 11, 19)]


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("bits,top", [(8, 255), (16, 65535)])
@pytest.mark.parametrize("turned", [False, True])
def test_integer_data_is_looked_up_exactly(shape, bits, top, turned):
    rng = np.random.default_rng(sum(shape) * bits + turned)
    data = rng.integers(0, top + 1, shape).astype(np.float64)
    data.flat[0], data.flat[-1] = 0, top                  # the whole range: both lattices are candidates
    box = _box(turned)
    texels, to_index = _texels(data, box, "auto")
    assert (texels.bits, texels.exact, texels.max_error) == (bits, True, 0.0) or (shape == (1, 1, 1))
    points = _points(box, 3000, rng)
    expected = grid_interpolate(data, _grid_to_world(box), points)
    got = _np(texels.lookup(to_index, _p(points)))
    # float32 rounding of the voxel coordinates and of the interpolation only
    assert np.abs(got - expected).max() <= 4e-6 * top


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("bits", [8, 16])
def test_the_gradient_equals_the_float_grids_27_voxel_gradient(shape, bits):
    rng = np.random.default_rng(sum(shape) + bits)
    top = (1 << bits) - 1
    data = rng.integers(0, top + 1, shape).astype(np.float32)
    box = _box(True)
    texels, to_index = _texels(data, box, f"uint{bits}")
    assert texels.exact
    points = _points(box, 3000, rng)
    expected = _np(grid_gradient(mi.Float(data.ravel()), shape[::-1], to_index, _p(points))).T
    got = _np(texels.gradient(to_index, _p(points))).T
    scale = top * np.abs(box_to_index(box, shape[::-1])[:3, :3]).sum(0).max()
    if max(shape) > 1:
        assert np.abs(expected).max() > 0.05 * scale               # a gradient, not zero
    assert np.abs(got - expected).max() <= 2e-6 * scale


@pytest.mark.parametrize("mode,levels", [("uint16", 65535), ("uint8", 255)])
def test_float_data_is_quantised_within_the_stated_bound(mode, levels):
    rng = np.random.default_rng(levels)
    shape = (9, 14, 11)
    data = rng.uniform(-3.0, 7.0, shape)
    box = _box(True)
    texels, to_index = _texels(data, box, mode)
    span = float(np.float32(data.max())) - float(np.float32(data.min()))
    assert not texels.exact and texels.max_error == pytest.approx(span / (2 * levels))
    points = _points(box, 20000, rng)
    err = np.abs(_np(texels.lookup(to_index, _p(points))) - grid_interpolate(data, _grid_to_world(box), points))
    assert err.max() <= texels.max_error + 4e-6 * span
    assert err.max() > 0.5 * texels.max_error                     # the bound is the size of the error
    # the gradient: the differences weigh the voxels by at most 2 in all per axis
    a = np.abs(box_to_index(box, shape[::-1])[:3, :3])
    g_err = np.abs(_np(texels.gradient(to_index, _p(points))).T
                   - _np(grid_gradient(mi.Float(data.astype(np.float32).ravel()), shape[::-1], to_index,
                                       _p(points))).T)
    assert np.all(g_err <= 2 * texels.max_error * a.sum(0) + 1e-5 * span * a.sum(0))


def test_the_choice_follows_the_data():
    rng = np.random.default_rng(1)
    u8 = rng.integers(0, 256, (6, 5, 7)).astype(np.float32)
    assert choose(u8, "auto")[0] == 8 and choose(u8, "auto")[3]
    for low, high in ((0, 256), (17, 200)):                  # normalised uint8, its range full or not
        k = rng.integers(low, high, (6, 5, 7))
        assert choose((k / 255).astype(np.float32), "auto")[0] == 8
        assert choose((k / 65535).astype(np.float32), "auto")[0] == 8                 # 256 levels still
        k16 = rng.integers(low * 257, high * 257, (6, 5, 7))
        assert choose((k16 / 65535).astype(np.float32), "auto")[0] == 16
    ct = rng.integers(-1024, 3072, (6, 5, 7)).astype(np.float32)                   # 12-bit CT in HU
    assert choose(ct, "auto")[0] == 16 and lattice(ct, 16)[1] == 1.0
    assert choose(ct + 0.5, "auto")[0] == 16                                       # offset, still a lattice
    assert choose(rng.uniform(0, 1, (6, 5, 7)).astype(np.float32), "auto") is None  # float data: float texels
    assert choose(u8, "float") is None
    assert lattice(np.float32([[[0.0, 1.0, 300.0]]]), 8) is None                   # beyond 256 levels


def _packed(k, bits):
    """pack() of a (z, y, x) array of integers, back as a (z, y, x) numpy array."""
    words = pack(mi.Float(k.ravel()), k.shape[::-1], bits, 0.0, 1.0)
    return np.array(words, np.uint32).reshape([n + 5 for n in k.shape])


def test_words_hold_their_neighbours_with_edges_repeated():
    k = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)                    # (z, y, x)
    words = _packed(k, 8)
    assert words.shape == (7, 8, 9)
    # padded (2, 2, 2) is voxel (0, 0, 0); its quad (x, x+1, y, y+1) = 0, 1, 4, 5
    assert [(int(words[2, 2, 2]) >> s) & 0xFF for s in (0, 8, 16, 24)] == [0, 1, 4, 5]
    # the last voxel of a row: its x neighbour is itself (clamped), as below the grid
    assert [(int(words[2, 2, 5]) >> s) & 0xFF for s in (0, 8, 16, 24)] == [3, 3, 7, 7]
    assert [(int(words[0, 0, 0]) >> s) & 0xFF for s in (0, 8, 16, 24)] == [0, 0, 0, 0]
    assert [(int(words[6, 7, 8]) >> s) & 0xFF for s in (0, 8, 16, 24)] == [23, 23, 23, 23]    # far corner
    pairs = _packed(k * 1000, 16)
    assert [(int(pairs[3, 4, 4]) >> s) & 0xFFFF for s in (0, 16)] == [22000, 23000]


# ---------------------------------------------------------------------- in the medium


def _scene(data, texels="auto", shading=True, value_range=(0.0, 255.0), res=36, gradient="central"):
    tf = transfer.Piecewise(colour=[(0.0, (0.9, 0.6, 0.3)), (1.0, (0.3, 0.6, 0.9))],
                            opacity=[(0.0, 0.0), (0.3, 0.0), (1.0, 30.0)])
    volume = classified_volume(data, tf, to_world=T().scale([0.8, 0.6, 0.5]), value_range=value_range)
    volume["interior"]["texels"] = texels
    if shading:
        volume["interior"]["shading"] = {"type": "blinn_phong", "k_a": 0.2, "k_d": 0.7, "k_s": 0.3,
                                         "shininess": 12.0, "gradient": gradient}
    return mi.load_dict({
        "type": "scene", "volume": volume,
        "integrator": {"type": "raymarch", "jitter": False},
        "light": {"type": "directional", "direction": [-0.4, -0.6, -0.7]},
        "sensor": {"type": "perspective", "fov": 35, "to_world": T().look_at([2.4, 1.7, 1.9], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
    })


def _blob(shape, top=255):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    f = np.clip(1.2 - np.sqrt(x**2 + 1.3 * y**2 + 0.8 * z**2), 0.0, 1.0) + 0.05 * np.sin(9 * x) * np.cos(7 * z)
    return np.clip(np.rint(f * top), 0, top)


def _medium(scene):
    return scene.shapes()[0].interior_medium()


@pytest.mark.parametrize("shading,gradient", [(False, "central"), (True, "central"), (True, "forward")])
def test_uint8_data_renders_the_image_of_the_float_texels(shading, gradient):
    data = _blob((23, 17, 29))
    scenes = {t: _scene(data, t, shading, gradient=gradient) for t in ("auto", "float")}
    images = {t: _np(mi.render(s)) for t, s in scenes.items()}
    integrator = scenes["auto"].integrator()
    integrator.prepare_scene(scenes["auto"])
    texels = _medium(scenes["auto"]).compact_texels(integrator._volumes[0].to_grid)
    assert texels is not None and texels.bits == 8 and texels.exact
    assert _medium(scenes["float"]).compact_texels(integrator._volumes[0].to_grid) is None
    assert np.abs(images["float"][..., :3] - images["float"][..., :3].mean()).max() > 0.2
    assert np.abs(images["auto"] - images["float"]).max() < 2e-4


def test_quantised_float_data_stays_close_and_float_data_is_left_alone():
    noise = np.random.default_rng(4).uniform(0.0, 1.0, (19, 21, 17))
    data = 0.2 * noise + 0.8 * _blob((19, 21, 17), top=1000) / 1000
    images = {}
    for t in ("auto", "float", "uint16"):
        s = _scene(data, t, value_range=(0.0, 1.0))
        images[t] = _np(mi.render(s))
        integrator = s.integrator()
        integrator.prepare_scene(s)
        texels = _medium(s).compact_texels(integrator._volumes[0].to_grid)
        assert (texels is None) == (t != "uint16")
    np.testing.assert_array_equal(images["auto"], images["float"])
    d = np.abs(images["uint16"] - images["float"]).max()
    assert 0.0 < d < 5e-3


def test_transfer_function_edits_compile_nothing_with_compact_texels(kernel_history):
    scene = _scene(_blob((15, 16, 17)))
    first = _np(mi.render(scene))
    params = mi.traverse(scene)
    key = "volume.interior_medium.transfer_function.opacity_values"
    with kernel_history() as kernels:
        for i in range(3):
            params[key] = mi.Float(_np(params[key]) * (1.2 + 0.1 * i))
            params.update()
            image = _np(mi.render(scene, seed=i))
    assert not new_kernels(kernels)
    assert np.abs(image - first).max() > 1e-3                     # the edit reached the image


def test_differentiated_data_reads_the_float_texture():
    scene = _scene(_blob((9, 10, 11)), shading=False)
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("volume.data")][0]
    integrator = scene.integrator()
    integrator.prepare_scene(scene)
    medium, to_grid = _medium(scene), integrator._volumes[0].to_grid
    assert medium.compact_texels(to_grid) is not None
    dr.enable_grad(params[key])
    assert medium.compact_texels(to_grid) is None


def test_the_default_reads_the_float_texture():
    scene = _scene(_blob((9, 10, 11)), texels="float")
    default = mi.load_dict({"type": "classified", "volume": {"type": "gridvolume",
                            "data": mi.TensorXf(np.float32(_blob((9, 10, 11)))[..., None])}})
    assert default.texels == "float" and _medium(scene).texels == "float"


def test_an_unknown_texel_choice_is_refused_by_name():
    with pytest.raises((ValueError, RuntimeError), match=r"texels = \"int8\" is invalid: expected one of"):
        _scene(_blob((5, 5, 5)), "int8")


def test_a_data_edit_repacks_without_compiling(kernel_history):
    data = _blob((15, 16, 17))
    scene = _scene(data)
    mi.render(scene)
    params = mi.traverse(scene)
    key = "volume.interior_medium.volume.data"
    params[key] = mi.TensorXf(np.float32(np.clip(data + 3, 0, 255))[..., None])   # a first edit compiles the
    params.update()                                                  # data checks' kernels, packed or not
    dr.eval(mi.render(scene))
    dr.sync_thread()
    edited = np.clip(data[::-1] + 7, 0, 255)                      # new 8-bit data, another range
    with kernel_history() as kernels:
        params[key] = mi.TensorXf(np.float32(edited)[..., None])
        params.update()
        image = _np(mi.render(scene))
    assert not new_kernels(kernels)
    reference = _np(mi.render(_scene(edited, "float")))
    assert np.abs(image - reference).max() < 2e-4
    assert np.abs(reference - _np(mi.render(_scene(data, "float")))).max() > 0.03        # the edit shows
