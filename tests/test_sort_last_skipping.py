"""Empty-space skipping inside a sort-last brick (issue 17): a brick's grid is a piece of
the whole volume (``piece_offset``, ``whole_resolution``), its skipping bricks the whole
volume's, decided by the piece's voxels where their trilinear footprint lies inside it
and occupied elsewhere. The sort-last image with skipping equals the one without bit for
bit and the single-process image to 1e-5, while fewer steps are marched."""

import dataclasses

import mitsuba as mi
import numpy as np
import pytest

from benchmarks.dask.brick_skipping import steps
from mitvol.skipping import BRICK_SIZE, BrickGrid, dilated_brick_reduce, piece_brick_reduce, piece_bricks
from test_sort_last_parts import _sort_last_in_process

BOX = np.array([[0.8, 0, 0, 0.1], [0, 0.6, 0, 0.0], [0, 0, 0.7, -0.05], [0, 0, 0, 1]])
TF = {"type": "piecewise", "colour": "0 0.2 0.4 1, 0.5 1 0.6 0.2, 1 1 1 1", "opacity": "0 0, 0.1 0, 0.5 3, 1 6"}
CAMERAS = {"outside": ((2.5, -1.8, 1.1), (0.1, 0.0, -0.05)),
           "inside": ((0.15, 0.05, 0.0), (1.0, 0.3, 0.2)),
           # on the box's local planes x = 0 and z = 0, looking along them: brick faces edge-on
           "edge-on": ((0.1, -3.0, -0.05), (0.1, 0.0, -0.05))}


def sparse(shape, centres, radius=6.0):
    """Balls of uint8 intensity in exact zeros: most skipping bricks are empty. And two
    one-voxel plates on skipping-brick faces (x = 16, z = 24): the bricks before them
    have zero voxels of their own, and only their footprint's dilation sees the plate."""
    z, y, x = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    data = np.zeros(shape, np.float64)
    for c in centres:
        r = np.sqrt((z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2)
        data = np.maximum(data, np.clip(255 * (1 - r / radius), 0, 255))
    data[4:12, 20:28, 16] = 200
    data[24, 3:13, 2:12] = 200
    return data.astype(np.uint8)


def frame(camera, **kw):
    from mitvol.dask.sortlast import Frame
    origin, target = CAMERAS[camera]
    base = dict(origin=origin, target=target, up=(0, 0, 1), fov=50, width=24, height=24, transfer_function=TF,
                value_range=(0, 255), scale=4.0, background=(0.05, 0.05, 0.08))
    base.update(kw)
    return Frame(**base)


# ------------------------------------------------------------------ the pieces' bricks


@pytest.mark.parametrize("whole, offset, shape", [
    ((43, 37, 41), (0, 0, 0), (43, 37, 41)),           # the whole grid
    ((43, 37, 41), (11, 10, 9), (14, 13, 12)),        # a 12×11×10 brick with its halo
    ((43, 37, 41), (0, 21, 30), (24, 16, 11)),        # at two faces
    ((32, 32, 32), (15, 7, 0), (17, 10, 17)),         # 16³ and 8³ bricks with their halo
    ((17, 13, 23), (3, 2, 5), (1, 1, 1)),             # one voxel
    ((9, 1, 8), (0, 0, 0), (9, 1, 8)),
])
def test_a_piece_reduces_each_brick_over_its_footprint_clipped_to_the_piece(whole, offset, shape):
    """Against loops over the whole grid's float64 voxels: the bricks that meet the
    piece's exact part (voxel coordinates [o + ½, o + n − ½]), each reduced over its
    footprint [8b − 1, 8b + 8] clipped to the piece; where the footprint lies inside the
    piece, the whole grid's own reduction."""
    data = np.random.default_rng(7).normal(size=whole)
    piece = data[tuple(slice(o, o + n) for o, n in zip(offset, shape))]
    meets = [[b for b in range(-(-n // BRICK_SIZE))
              if b * BRICK_SIZE < o + r - 0.5 and (b + 1) * BRICK_SIZE > (o + 0.5 if o > 0 else 0)]
             for o, r, n in zip(offset, shape, whole)]
    for reduce in (np.minimum, np.maximum):
        first, got = piece_brick_reduce(piece, offset, BRICK_SIZE, reduce)
        assert first == tuple(m[0] for m in meets) and got.shape == tuple(len(m) for m in meets)
        assert piece_bricks(offset, shape) == (first, tuple(m[-1] + 1 for m in meets))
        whole_reduced = dilated_brick_reduce(data, BRICK_SIZE, reduce)
        for i, bz in enumerate(meets[0]):
            for j, by in enumerate(meets[1]):
                for k, bx in enumerate(meets[2]):
                    span = [(max(b * BRICK_SIZE - 1, o), min((b + 1) * BRICK_SIZE + 1, o + r))
                            for b, o, r in zip((bz, by, bx), offset, shape)]
                    assert got[i, j, k] == reduce.reduce(data[tuple(slice(*s) for s in span)], axis=None)
                    if all(lo == max(b * BRICK_SIZE - 1, 0) and hi == min((b + 1) * BRICK_SIZE + 1, n)
                           for (lo, hi), b, n in zip(span, (bz, by, bx), whole)):
                        assert got[i, j, k] == whole_reduced[bz, by, bx]


def test_a_window_of_bricks_is_occupied_outside_it():
    """A window of 2×1×3 empty bricks of a 43×37×41 grid (6×5×6 bricks): inside it the
    reach is the whole grid's of the same occupancy with every other brick occupied; at
    any point outside, 0 (a leap never leaves the window)."""
    whole = (43, 37, 41)
    grid = BrickGrid(np.zeros((2, 1, 3), bool), whole, origin=(2, 3, 1))
    occupied = np.ones((6, 5, 6), bool)
    occupied[2:4, 3:4, 1:4] = False
    truth = BrickGrid(occupied, whole)
    local = np.random.default_rng(2).uniform(-1.1, 1.1, (20000, 3))
    p = mi.Vector3f(local[:, 0], local[:, 1], local[:, 2])
    got = np.array(grid.empty_reach(grid.brick_of(p), True))
    want = np.array(truth.empty_reach(truth.brick_of(p), True))
    np.testing.assert_array_equal(got, want)
    assert 0 < np.count_nonzero(got) < len(got)
    # and the exit of the empty cube is the whole grid's
    b, r = grid.brick_of(p), grid.empty_reach(grid.brick_of(p), True)
    inv = mi.Vector3f(1.0 / 0.3, -1.0 / 0.7, 1.0 / 0.2)
    t_got = np.array(grid.exit_distance(b, r, p, inv))
    t_want = np.array(truth.exit_distance(truth.brick_of(p), r, p, inv))
    np.testing.assert_array_equal(t_got[got > 0], t_want[got > 0])


def test_a_window_outside_the_grid_is_refused():
    with pytest.raises(ValueError, match=r"^BrickGrid: a window of \(2, 1, 3\) bricks from brick \(5, 3, 1\) "
                                         r"does not lie in the \(6, 5, 6\) bricks"):
        BrickGrid(np.zeros((2, 1, 3), bool), (43, 37, 41), origin=(5, 3, 1))


def test_bad_piece_is_refused_in_one_line():
    from mitvol import classified_volume
    for extra in ({"piece_offset": [0.0, 0.0, 0.0]},
                  {"piece_offset": [0.0, 0.5, 0.0], "whole_resolution": [20.0, 20.0, 20.0]},
                  {"piece_offset": [10.0, 0.0, 0.0], "whole_resolution": [12.0, 20.0, 20.0]}):
        volume = classified_volume(np.zeros((5, 4, 3), np.float32), TF, to_world=np.eye(4))
        volume["interior"].update(extra)
        with pytest.raises(RuntimeError, match=r"classified: piece_offset = .* are invalid for a grid of "
                                               r"\[3, 4, 5\] voxels: expected both, integers, the grid inside"):
            mi.load_dict(volume)


# ------------------------------------------------------------------ images


VOLUMES = {
    # 32³ in 1, 8 and 64 bricks (multiples of 8), and 12×11×10 bricks (not)
    "32³": ((32, 32, 32), [(8, 9, 22), (23, 20, 9), (19, 20, 25)], [(32, 32, 32), (16, 16, 16), (8, 8, 8), (12, 11, 10)]),
    # a volume of prime sizes in bricks of 12×11×10 and 22×19×21
    "43×37×41": ((43, 37, 41), [(10, 8, 30), (30, 25, 12), (26, 24, 32)], [(12, 11, 10), (22, 19, 21)]),
}


@pytest.mark.parametrize("mode", ["composite", "additive"])
@pytest.mark.parametrize("volume", list(VOLUMES))
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_skipping_inside_bricks_changes_no_pixel(volume, camera, mode):
    from mitvol.dask.sortlast import single_process_scene
    shape, centres, bricks = VOLUMES[volume]
    data = sparse(shape, centres)
    f = frame(camera, mode=mode)
    want = np.array(mi.render(mi.load_dict(single_process_scene(f, data, BOX))))
    assert np.abs(want - np.array(f.background)).max() > 0.1           # the volume is seen
    for brick in bricks:
        on = _sort_last_in_process(data, brick, f, BOX)
        off = _sort_last_in_process(data, brick, dataclasses.replace(f, skip_empty=False), BOX)
        np.testing.assert_array_equal(on, off, err_msg=str(brick))
        np.testing.assert_allclose(on, want, rtol=0, atol=1e-5, err_msg=str(brick))


@pytest.mark.parametrize("brick", [(32, 32, 32), (16, 16, 16), (8, 8, 8), (12, 11, 10)])
def test_bricks_march_fewer_steps_with_skipping(brick):
    """The count the test above cannot see: with skipping the bricks' marches take
    fewer steps (a leap counts as one) over sparse data, also in bricks of 8³ (every
    skipping brick's footprint reaches into a neighbour's core: only the halo holds it)
    and of 12×11×10."""
    data = sparse((32, 32, 32), VOLUMES["32³"][1])
    f = frame("outside")
    on = steps(data, brick, f, BOX, skip_taskless=False)
    off = steps(data, brick, dataclasses.replace(f, skip_empty=False), BOX, skip_taskless=False)
    assert on < 0.8 * off, (on, off)


def test_a_transfer_function_edit_finds_the_skipping_bricks_again():
    """A worker keeps a brick's scene across frames and writes a new transfer function
    into it: one that makes the once-empty low values visible must not leap over them.
    The same bricks (held in this process) rendered for two transfer functions and back,
    each frame equal to its single-process image."""
    from mitvol.dask import sortlast as S
    data = sparse((32, 32, 32), VOLUMES["32³"][1])
    data = np.maximum(data, np.uint8(12))                  # a floor that the first TF leaves empty
    second = dict(TF, opacity="0 0, 0.03 0, 0.05 2, 1 6")   # ... and the second does not
    layout = S.Layout(data.shape, (16, 16, 16))
    step = S.default_step(BOX, data.shape)
    bricks = {}
    for index in layout.indices():
        lo, hi = layout.region(index)
        bricks[index] = S.Brick.of(layout, index, data[tuple(slice(a, b) for a, b in zip(lo, hi))])
    loads = S.LOADS["grids"]
    for tf in (TF, second, TF):
        f = frame("outside", transfer_function=tf)
        want = np.array(mi.render(mi.load_dict(S.single_process_scene(f, data, BOX))))
        acc = None
        for rank, index in enumerate(S.visibility_order(f, BOX, layout)):
            acc = S.over(acc, S.render_brick(bricks[index], f, BOX, step, rank))
        np.testing.assert_allclose(S.finish(acc, f), want, rtol=0, atol=1e-5, err_msg=str(tf))
    assert S.LOADS["grids"] - loads == len(bricks)          # each brick's scene built once, then kept
