"""own_min/own_max: parts of one volume rendered apart on the whole volume's step
lattice, composited front to back, equal the single render (the hook of sort-last
rendering)."""

import itertools

import mitsuba as mi
import numpy as np
import pytest

from mitvol import classified_volume
from mitvol import reference as R
from raytools import march, to_matrix
from test_modes import BOX, blob, rays

TF = {"type": "piecewise", "colour": "0 0.2 0.4 1, 0.5 1 0.6 0.2, 1 1 1 1", "opacity": "0 0, 0.3 1, 1 3"}


def _scene(extra=None, jitter=False):
    volume = classified_volume(blob((17, 19, 23), empty_rim=False), TF, to_world=BOX, scale=4.0)
    return mi.load_dict({"type": "scene",
                         "integrator": {"type": "raymarch", "jitter": jitter, "opacity_threshold": 1.0,
                                        "hide_emitters": True, "aovs": "a:opacity", **(extra or {})},
                         "box": volume})


def _parts(cuts):
    """The boxes [lo, hi) of the partition of [0, 1]³ by the cut positions per axis."""
    edges = [np.concatenate([[0.0], np.asarray(c, np.float64), [1.0]]) for c in cuts]
    for i, j, k in itertools.product(*(range(len(e) - 1) for e in edges)):
        yield ((edges[0][i], edges[1][j], edges[2][k]), (edges[0][i + 1], edges[1][j + 1], edges[2][k + 1]))


@pytest.mark.parametrize("cuts", [([], [], []), ([0.5], [0.5], [0.5]), ([0.3, 0.71], [0.25, 0.5, 0.77], [0.5])])
@pytest.mark.parametrize("jitter", [False, True])
def test_parts_composited_front_to_back_equal_the_whole(cuts, jitter):
    o, d = rays(300)
    whole_L, (whole_a,) = march(_scene(jitter=jitter), o, d, seed=7)
    m = to_matrix(BOX)
    L = np.zeros_like(whole_L)
    T_acc = np.ones(len(o))
    pieces = []
    for lo, hi in _parts(cuts):
        L_k, (a_k,) = march(_scene({"own_min": list(lo), "own_max": list(hi)}, jitter=jitter), o, d, seed=7)
        # The part's box in the world: its entry along each ray orders the parts (they are convex)
        sub = m @ R.translate(2 * np.array(lo) - 1) @ R.scale(np.array(hi) - np.array(lo)) @ R.translate(1.0)
        t_enter, _, hit = R.box_chord(o, d, sub)
        pieces.append((np.where(hit, np.maximum(t_enter, 0.0), np.inf), L_k, 1.0 - a_k))
    order = np.argsort(np.stack([p[0] for p in pieces]), axis=0)
    for rank in range(len(pieces)):
        for ray in range(len(o)):
            _, L_k, T_k = pieces[order[rank, ray]]
            L[ray] += T_acc[ray] * L_k[ray]
            T_acc[ray] *= T_k[ray]
    assert whole_L.max() > 0.1
    np.testing.assert_allclose(L, whole_L, atol=1e-5)
    np.testing.assert_allclose(1.0 - T_acc, whole_a, atol=1e-5)


def test_bad_parts_are_refused():
    with pytest.raises(Exception, match="own box .* is invalid"):
        mi.load_dict({"type": "raymarch", "own_min": [0.5, 0, 0], "own_max": [0.5, 1, 1]})
    for mode in ("attenuated_mip", "iso"):
        with pytest.raises(Exception, match=f'need one box volume and mode = composite, mip, minip, average, '
                                            f'additive: '
                                            f'the scene has 1 volume\\(s\\), mode = "{mode}"'):
            extra = {"iso_value": 1.0} if mode == "iso" else {}
            sc = _scene({"mode": mode, "own_min": [0, 0, 0], "own_max": [0.5, 1, 1], **extra})
            march(sc, *rays(4))


def test_a_part_marches_only_the_steps_around_it():
    """A part takes the whole lattice's steps from one before its entry to one past its
    exit (the own box widened by Clipping.OWN_MARGIN bounds them): at most its chord over
    the step plus four steps per ray, none for a ray that misses it; the whole volume
    marches its whole chord."""
    from mitvol.integrators.segments import Clipping
    o, d = rays(300)
    whole = _scene({"aovs": "n:steps"})
    _, (n_whole,) = march(whole, o, d)
    step = float(mi.traverse(whole)["integrator.step_size"][0])      # the default, resolved by the render
    t0, t1, hit = R.box_chord(o, d, to_matrix(BOX))
    chord = np.where(hit, t1 - np.maximum(t0, 0.0), 0.0)
    np.testing.assert_allclose(n_whole, np.ceil(chord / step), atol=1)
    m = to_matrix(BOX)
    margin = Clipping.OWN_MARGIN
    for lo, hi in _parts(([0.5], [0.5], [0.5])):
        _, (n_part,) = march(_scene({"own_min": list(lo), "own_max": list(hi), "aovs": "n:steps"}), o, d)
        wide_lo, wide_hi = np.array(lo) - margin, np.array(hi) + margin
        sub = m @ R.translate(2 * wide_lo - 1) @ R.scale(wide_hi - wide_lo) @ R.translate(1.0)
        t_enter, t_exit, hit_part = R.box_chord(o, d, sub)
        bound = np.where(hit_part, (t_exit - np.maximum(t_enter, 0.0)) / step + 4.0, 0.0)
        assert np.all(n_part <= bound + 1e-3), np.max(n_part - bound)
        assert np.all(n_part[~hit_part] == 0)
        assert n_part.sum() < 0.75 * n_whole.sum()       # a part of an eighth of the box


def _sort_last_in_process(data, brick, frame, to_world, source="<array>", stats=None):
    """mitvol.dask.sortlast's bricks (core and clamped halo) rendered and composited in
    this process, without Dask, as SortLastRenderer assembles them: the volume's fill
    from the bricks' summaries, the bricks the transfer function empties (a projection:
    that cannot change it) left out, their number in ``stats["skipped"]``."""
    from mitvol.dask import sortlast as S
    layout = S.Layout(data.shape, brick)
    step = S.default_step(to_world, data.shape)
    bricks = {}
    for index in layout.indices():
        lo, hi = layout.region(index)
        bricks[index] = S.Brick.of(layout, index, data[tuple(slice(a, b) for a, b in zip(lo, hi))])
    fill = S.volume_fill([b.summary() for b in bricks.values()], f"sort-last: {source}")
    order = S.visibility_order(frame, to_world, layout)
    ranges = [S.brick_range(bricks[i].region, fill) for i in order]
    empty, window = S.left_out(ranges, frame)
    if stats is not None:
        stats["skipped"] = int(np.count_nonzero(empty))
    acc = None
    for rank, index in enumerate(order):
        if not empty[rank]:
            acc = S.combine(acc, S.render_brick(bricks[index], frame, to_world, step, rank, fill))
    return S.finish(acc, frame, window)


@pytest.mark.parametrize("mode", ["composite", "mip", "minip", "average", "additive"])
@pytest.mark.parametrize("origin, target", [((2.5, -1.8, 1.1), (0.1, 0.0, -0.05)),     # outside
                                            ((0.15, 0.05, 0.0), (1.0, 0.3, 0.2))])     # inside the volume
def test_sort_last_bricks_of_a_prime_sized_volume(origin, target, mode):
    """A 17×13×23 volume in bricks of 8×4×11: the last brick along every axis is one voxel
    thick (its halo clamped at the volume's face); the bricks composited (or their
    projections reduced) equal the whole."""
    from mitvol.dask.sortlast import Frame, single_process_scene
    box = np.array([[0.8, 0, 0, 0.1], [0, 0.6, 0, 0.0], [0, 0, 0.7, -0.05], [0, 0, 0, 1]])
    data = np.clip(80 * blob((17, 13, 23), empty_rim=False), 0, 255).astype(np.uint8)
    frame = Frame(origin=origin, target=target, up=(0, 0, 1), fov=50, width=12, height=12,
                  transfer_function=TF, value_range=(0, 255), scale=2.0, background=(0.05, 0.05, 0.08), mode=mode)
    got = _sort_last_in_process(data, (8, 4, 11), frame, box)
    want = np.array(mi.render(mi.load_dict(single_process_scene(frame, data, box))))
    assert np.abs(want - 0.05).max() > 0.1                         # the volume is seen
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


@pytest.mark.parametrize("mode, window", [("mip", None), ("mip", (0.3, 0.9)), ("minip", (0.0, 0.06)),
                                          ("average", None), ("composite", None),
                                          ("additive", None)])
@pytest.mark.parametrize("origin, target", [((2.5, -1.8, 1.1), (0.1, 0.0, -0.05)),     # outside
                                            ((0.15, 0.05, 0.0), (1.0, 0.3, 0.2)),      # inside
                                            ((0.1, -3.0, -0.05), (0.1, 0.0, -0.05))])  # brick faces edge-on
def test_bricks_that_cannot_change_a_projection_are_left_out(origin, target, mode, window):
    """A 17×13×23 field, exact zeros near its faces, in 64 bricks of 5×4×6: a MIP leaves
    out the bricks whose largest value is at most the window's minimum (the default
    window's minimum is the volume's smallest value: the zero bricks), a MinIP those whose
    smallest is at least its maximum, an average the all-zero bricks; the image still
    equals the single-process one (which marches every brick's steps)."""
    from mitvol.dask.sortlast import Frame, single_process_scene
    box = np.array([[0.8, 0, 0, 0.1], [0, 0.6, 0, 0.0], [0, 0, 0.7, -0.05], [0, 0, 0, 1]])
    data = np.clip(80 * blob((17, 13, 23), empty_rim=True), 0, 255).astype(np.uint8)
    frame = Frame(origin=origin, target=target, up=(0, 0, 1), fov=50, width=12, height=12, transfer_function=TF,
                  value_range=(0, 255), scale=2.0, background=(0.05, 0.05, 0.08), mode=mode, window=window)
    stats = {}
    got = _sort_last_in_process(data, (5, 4, 6), frame, box, stats=stats)
    want = np.array(mi.render(mi.load_dict(single_process_scene(frame, data, box))))
    assert np.abs(want - 0.05).max() > 0.1                         # the volume is seen
    assert 0 < stats["skipped"] < 64, stats                          # the test tests
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


def test_a_projection_every_brick_of_which_could_go_keeps_one():
    """A MIP whose window's minimum is above every value: each brick could go, but the
    rays that cross the volume still take the colour of 0 (not the background): one
    brick is kept, and the image equals the single process's."""
    from mitvol.dask.sortlast import Frame, single_process_scene
    data = np.clip(80 * blob((9, 8, 7), empty_rim=False), 0, 100).astype(np.uint8)
    frame = Frame(origin=(2.5, -1.8, 1.1), target=(0, 0, 0), up=(0, 0, 1), fov=50, width=10, height=10,
                  transfer_function=TF, value_range=(0, 255), background=(0.05, 0.05, 0.08), mode="mip",
                  window=(0.5, 0.9))
    stats = {}
    got = _sort_last_in_process(data, (3, 3, 3), frame, np.eye(4), stats=stats)
    want = np.array(mi.render(mi.load_dict(single_process_scene(frame, data, np.eye(4)))))
    assert stats["skipped"] == 3 * 3 * 3 - 1
    assert np.abs(want - 0.05).max() > 0.1
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


def _warned_counts(record):
    """The counts of the one non-finite warning recorded (``"9 of 432 voxels ... (…)"``)."""
    import re
    found = [re.search(r"\d+ of \d+ voxels are not finite \([^)]*\)", str(w.message)) for w in record]
    found = [m.group(0) for m in found if m]
    assert len(found) == 1, [str(w.message) for w in record]
    return found[0]


@pytest.mark.parametrize("origin, target", [((2.5, -1.8, 1.1), (0.0, 0.0, 0.0)),       # outside
                                            ((0.15, 0.05, 0.0), (1.0, 0.3, 0.2))])     # inside the volume
def test_sort_last_bricks_with_non_finite_voxels(origin, target):
    """Float data with NaN, +inf and −inf voxels, one brick NaN over its whole region
    (core and halo): the whole volume reads NaN and −inf as its smallest finite value
    (−5 here, in a corner of another brick) and +inf as its largest; the bricks get the
    same fill from the volume's counts (a brick's own smallest value would be another:
    measured up to 0.046 apart when each brick filled its own), warn once with the
    volume's counts, and equal the whole."""
    from mitvol.dask.sortlast import Frame, single_process_scene
    box = np.diag([0.8, 0.6, 0.7, 1.0])
    data = np.clip(80 * blob((17, 13, 23), empty_rim=False), 0, 255)
    data[3:5, 2:4, 20:23] = np.nan
    data[7:17, 3:9, 0:12] = np.nan            # brick (1, 1, 0) of 8×4×11 and its halo: all NaN
    data[12, 10, 15] = np.inf
    data[2, 11, 5] = -np.inf
    data[0, 0, 0] = -5.0
    tf = {"type": "piecewise", "colour": "0 1 1 1, 1 1 0.1 0.1", "opacity": "0 8, 0.1 0, 1 6"}
    frame = Frame(origin=origin, target=target, up=(0, 0, 1), fov=50, width=12, height=12,
                  transfer_function=tf, value_range=(-5, 255), scale=2.0)
    with pytest.warns(UserWarning, match="not finite") as whole_warnings:
        want = np.array(mi.render(mi.load_dict(single_process_scene(frame, data, box))))
    with pytest.warns(UserWarning, match="not finite") as part_warnings:
        got = _sort_last_in_process(data, (8, 4, 11), frame, box)
    assert _warned_counts(part_warnings) == _warned_counts(whole_warnings)
    assert np.all(np.isfinite(want)) and want.max() > 0.1
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


def test_sort_last_refuses_a_volume_with_no_finite_voxel():
    from mitvol.dask.sortlast import Frame
    data = np.full((5, 3, 7), np.nan, np.float32)
    data[0, 0, :3] = np.inf
    frame = Frame(origin=(3, 0, 0), target=(0, 0, 0), up=(0, 0, 1), fov=40, width=4, height=4,
                  transfer_function=TF, value_range=(0, 1))
    with pytest.raises(ValueError, match=r"^sort-last: v\.npy: all 105 voxels are NaN or infinite: "
                                         r"expected at least one finite value$"):
        _sort_last_in_process(data, (2, 2, 2), frame, np.eye(4), source="v.npy")


def test_project_is_for_parts_of_a_projection():
    from mitvol.dask.sortlast import frame_rays, Frame
    f = Frame(origin=(3, 0, 0), target=(0, 0, 0), up=(0, 0, 1), fov=40, width=4, height=4,
              transfer_function=TF, value_range=(0, 1))
    _, sampler, ray, _, _ = frame_rays(f)
    for extra, why in (({"own_min": [0, 0, 0], "own_max": [0.5, 1, 1]}, 'mode = "composite"'),
                       ({"mode": "mip"}, 'mode = "mip" and no own box')):
        sc = _scene(extra)
        with pytest.raises(ValueError, match=f"^raymarch: project\\(\\) renders a part .*: the integrator has {why}$"):
            sc.integrator().project(sc, sampler, ray)
