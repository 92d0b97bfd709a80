"""Sort-last rendering on Dask (issue 17): one volume split into 1, 8 and 64 bricks,
rendered by the workers that hold them and composited front to back by a reduction tree
on the workers, equals the single-process image of the whole volume to 1e-5 (float32)
for cameras outside and inside the volume and cameras that see brick faces edge-on."""

import os
import signal
import threading
import time

import distributed
import mitsuba as mi
import numpy as np
import pytest

from mitvol.dask.sortlast import (Frame, Layout, SortLastRenderer, VolumeSource, default_step, finish, over,
                                  render_brick, single_process_scene, visibility_order, worker_loads)
from mitvol.io import zarr_store
from mitvol.io.volume_data import VolumeData

TF = {"type": "piecewise", "colour": "0 0.2 0.3 1, 0.5 1 0.8 0.4, 1 1 0.1 0.1",
      "opacity": "0 0, 0.2 0, 0.5 2, 1 6"}
#: The box: not centred, not a cube; its local planes x = 0 and z = 0 lie at world x = 0.1, z = -0.05
BOX = np.array([[0.8, 0, 0, 0.1], [0, 0.6, 0, 0.0], [0, 0, 0.7, -0.05], [0, 0, 0, 1]])


@pytest.fixture(scope="module")
def volume(tmp_path_factory):
    """A 32³ uint8 blob with noise, as a .npy file and as an OME-Zarr store of 16³ chunks."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, 32)] * 3, indexing="ij")
    data = (255 * np.clip(1.2 - np.sqrt(x ** 2 + 1.5 * y ** 2 + z ** 2), 0, 1)).astype(np.uint8)
    data = np.clip(data.astype(int) + np.random.default_rng(3).integers(0, 40, data.shape), 0, 255)
    data = data.astype(np.uint8)
    folder = tmp_path_factory.mktemp("sortlast")
    np.save(folder / "v.npy", data)
    zarr_store.write(str(folder / "v.zarr"), VolumeData(data, (1.0, 1.0, 1.0)), chunks=16)
    return data, str(folder / "v.npy"), str(folder / "v.zarr")


def frame(**kw) -> Frame:
    base = dict(origin=(2.2, -3.0, 1.4), target=(0, 0, 0), up=(0, 0, 1), fov=35, width=20, height=20,
                transfer_function=TF, value_range=(0, 255), scale=2.0, background=(0.05, 0.05, 0.08))
    base.update(kw)
    return Frame(**base)


def single_process(f: Frame, data) -> np.ndarray:
    return np.array(mi.render(mi.load_dict(single_process_scene(f, data, BOX)), seed=f.seed))


CAMERAS = {
    "outside": dict(),
    "outside, jittered, 2 spp": dict(origin=(-2.0, 2.5, -1.8), jitter=True, spp=2, seed=5),
    "inside": dict(origin=(0.05, -0.1, 0.02), target=(1.0, 1.0, 0.3), fov=80),
    # on the local planes x = 0 and z = 0, looking along them: brick faces seen edge-on
    "edge-on": dict(origin=(0.1, -3.0, -0.05), target=(0.1, 0.0, -0.05), fov=30),
}


@pytest.mark.parametrize("bricks", [1, 8, 64])
def test_sort_last_equals_the_single_process_image(client, volume, bricks):
    data, npy, _ = volume
    edge = {1: 32, 8: 16, 64: 8}[bricks]
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, edge)
    try:
        assert len(renderer.bricks) == bricks
        for name, kw in CAMERAS.items():
            f = frame(**kw)
            got = renderer.render(f)
            want = single_process(f, data)
            assert got.shape == want.shape == (20, 20, 3)
            assert np.abs(want - np.array(f.background)).max() > 0.1, name       # the volume is seen
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-5, err_msg=name)
            stats = renderer.last
            assert stats.bricks + stats.empty == bricks
            # a tree, not a chain, over the bricks marched
            assert stats.levels == int(np.ceil(np.log2(max(stats.bricks, 1)))), stats
    finally:
        renderer.close()


@pytest.mark.parametrize("mode", ["mip", "minip", "average"])
def test_sort_last_projections_equal_the_single_process_image(client, volume, mode):
    """The projections reduce the bricks' values (max, min, the sum of each brick's share
    of the average) on the workers' tree, then window and colour them: equal to the
    single-process image to 1e-5 for 1, 8 and 64 bricks, cameras outside (with jitter at
    2 spp), inside and edge-on; the default window (the volume's value range, here not
    [0, 1]: the intensity range is wider than the data's) and a window given."""
    data, npy, _ = volume
    for bricks, edge in ((1, 32), (8, 16), (64, 8)):
        renderer = SortLastRenderer(client, VolumeSource(npy), BOX, edge)
        try:
            for name, kw in CAMERAS.items():
                for extra in (dict(value_range=(-20, 300)), dict(window=(0.25, 0.8))):
                    f = frame(mode=mode, **kw, **extra)
                    got = renderer.render(f)
                    want = single_process(f, data)
                    assert np.abs(want - np.array(f.background)).max() > 0.1, name
                    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5, err_msg=f"{bricks} bricks, {name}, {extra}")
                    assert renderer.last.bricks == bricks and renderer.last.empty == 0
        finally:
            renderer.close()


def test_sort_last_additive_equals_the_single_process_image(client, volume):
    """``additive`` (Σ α·c and Σ α, each brick's over the samples it owns, added up on
    the tree; the background behind 1 − min(Σα, 1) last): equal to the single-process
    image to 1e-5 for 1, 8 and 64 bricks, cameras outside (with jitter at 2 spp), inside
    and edge-on; a transfer function that empties bricks gives them no task (α = 0)."""
    data, npy, _ = volume
    sparse = dict(TF, opacity="0 0, 0.75 0, 0.85 3, 1 6")
    for bricks, edge in ((1, 32), (8, 16), (64, 8)):
        renderer = SortLastRenderer(client, VolumeSource(npy), BOX, edge)
        try:
            for name, kw in CAMERAS.items():
                for extra in (dict(), dict(transfer_function=sparse, scale=0.5)):
                    f = frame(mode="additive", **kw, **extra)
                    got = renderer.render(f)
                    want = single_process(f, data)
                    assert np.abs(want - np.array(f.background)).max() > 0.1, name
                    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5, err_msg=f"{bricks} bricks, {name}, {extra}")
                    assert renderer.last.bricks + renderer.last.empty == bricks
                    if extra and bricks == 64:
                        assert renderer.last.empty > 0, renderer.last
        finally:
            renderer.close()


def test_modes_sort_last_does_not_render_are_refused_by_name(client, volume):
    _, npy, _ = volume
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, 16)
    try:
        for mode in ("attenuated_mip", "iso"):
            with pytest.raises(ValueError, match=f'^sort-last: mode = "{mode}" is invalid: expected one of '
                                                 r'composite, mip, minip, average, additive \(attenuated_mip'):
                renderer.render(frame(mode=mode))
        distributed.wait(list(renderer.bricks.values()))    # its reads done before the next test counts reads
    finally:
        renderer.close()


def test_bricks_stay_resident_and_follow_the_zarr_chunks(client, volume):
    """The bricks are the store's chunks, read once by the workers; a camera and a
    transfer-function change read nothing again; bricks the transfer function makes
    empty are left out of the tree and the image is still the single-process one."""
    data, _, store = volume
    before = sum(s["bricks"] for s in client.run(worker_loads).values())
    renderer = SortLastRenderer(client, VolumeSource(store), BOX)
    try:
        assert renderer.layout.brick == (16, 16, 16)
        f1 = frame()
        np.testing.assert_allclose(renderer.render(f1), single_process(f1, data), atol=1e-5)
        assert len(renderer.bricks) == 8            # read when the frame needed them (the store has statistics)
        # only the dense core: the outer bricks' values stay below the opacity ramp
        sparse = dict(TF, opacity="0 0, 0.69 0, 0.8 3, 1 6")
        f2 = frame(origin=(0.5, -3.5, 2.0), transfer_function=sparse, scale=4.0)
        img = renderer.render(f2)
        np.testing.assert_allclose(img, single_process(f2, data), atol=1e-5)
        loads = sum(s["bricks"] for s in client.run(worker_loads).values()) - before
        assert loads == 8, loads                      # each brick read once, for both frames
    finally:
        renderer.close()


def test_one_march_kernel_for_every_brick_also_when_bricks_move(client, volume):
    """Every brick's grid has an opaque placement (and a texture's resolution is a kernel
    input), so a worker traces one march, whichever bricks it renders, of whatever shape
    (here cores of 12 or 8, 11 or 10, 10 or 2 voxels along z, y, x, with a halo clamped at
    the faces: 27 grid shapes): the first frame of 36 bricks launches at most one new march kernel per worker (none where an earlier
    test traced it), and a new camera, transfer-function values, scale, jitter and sample
    count after it launch none. Work stealing is on (the fixture's cluster), and each
    brick is also rendered on the worker that does not hold it (its brick fetched, as a
    stolen task's): no new kernel either."""
    data, npy, _ = volume
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, (12, 11, 10))   # 3 × 3 × 4 bricks
    try:
        first = frame()
        np.testing.assert_allclose(renderer.render(first), single_process(first, data), atol=1e-5)
        workers = sorted(client.scheduler_info()["workers"])
        assert len(renderer.bricks) == 36 and len(workers) == 2
        assert renderer.last.new_kernels <= len(workers), renderer.last
        later = [frame(origin=(-2.0, 2.5, -1.8)),
                 frame(origin=(0.3, -2.8, 2.0), transfer_function=dict(TF, opacity="0 0, 0.3 0, 0.6 4, 1 8"),
                       scale=3.0),
                 frame(origin=(0.05, -0.1, 0.02), target=(1.0, 1.0, 0.3), fov=80, jitter=True, spp=2, seed=4)]
        for f in later:
            np.testing.assert_allclose(renderer.render(f), single_process(f, data), atol=1e-5)
            assert renderer.last.new_kernels == 0, (f, renderer.last)
        # Each brick on the worker that does not hold it
        f = later[0]
        step = default_step(BOX, data.shape)
        holders = client.who_has(list(renderer.bricks.values()))
        moved = []
        for rank, index in enumerate(visibility_order(f, BOX, renderer.layout)):
            brick = renderer.bricks[index]
            other = [w for w in workers if w not in holders[brick.key]]
            moved.append(client.submit(render_brick, brick, f, BOX, step, rank, renderer.fill,
                                       workers=other, allow_other_workers=False, pure=False))
        parts = client.gather(moved)
        assert sum(p.new_kernels for p in parts) == 0, [p.new_kernels for p in parts]
        acc = None
        for p in parts:
            acc = over(acc, p)
        np.testing.assert_allclose(finish(acc, f), single_process(f, data), atol=1e-5)
    finally:
        renderer.close()


def test_empty_bricks_are_left_out(client, volume):
    data, npy, _ = volume
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, 8)
    try:
        f = frame(transfer_function=dict(TF, opacity="0 0, 0.75 0, 0.85 3, 1 6"), scale=4.0)
        np.testing.assert_allclose(renderer.render(f), single_process(f, data), atol=1e-5)
        assert renderer.last.empty > 0 and renderer.last.bricks > 0, renderer.last
    finally:
        renderer.close()


def test_bricks_the_transfer_function_empties_get_no_task(client, volume):
    """The transfer function's emptiness is decided on the client, once per frame, from
    the value ranges the workers found when they read the bricks: an empty brick gets no
    task, is neither read again nor converted to a grid nor marched. Which bricks are empty is
    known here from the voxels themselves: a brick whose region (core and halo) stays
    below the opacity ramp's foot."""
    data, npy, _ = volume
    layout = Layout(data.shape, (8, 8, 11))
    foot = 0.75                                          # no opacity at or below u = 0.75
    sparse = dict(TF, opacity=f"0 0, {foot} 0, 0.85 3, 1 6")
    empty_here = set()
    for index in layout.indices():
        lo, hi = layout.region(index)
        if data[tuple(slice(a, b) for a, b in zip(lo, hi))].max() / 255.0 <= foot:
            empty_here.add(index)
    assert 0 < len(empty_here) < len(layout.indices())   # the test tests
    totals = lambda: {k: sum(s[k] for s in client.run(worker_loads).values()) for k in ("bricks", "grids")}
    before = totals()
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, layout.brick)
    try:
        f1 = frame(transfer_function=sparse, scale=4.0)
        with distributed.get_task_stream(client) as stream:
            image = renderer.render(f1)
        np.testing.assert_allclose(image, single_process(f1, data), atol=1e-5)
        assert renderer.last.empty == len(empty_here), renderer.last
        marched = [t for t in stream.data if str(t["key"]).startswith("render_brick")]
        assert len(marched) == len(layout.indices()) - len(empty_here)          # no task for an empty one
        after_sparse = totals()
        assert after_sparse["bricks"] - before["bricks"] == len(layout.indices())       # each read once
        assert after_sparse["grids"] - before["grids"] == len(layout.indices()) - len(empty_here)
        f2 = frame(origin=(-2.0, 2.5, -1.8))                  # every brick seen: the rest converted now
        np.testing.assert_allclose(renderer.render(f2), single_process(f2, data), atol=1e-5)
        after_dense = totals()
        assert after_dense["bricks"] == after_sparse["bricks"]                          # nothing read again
        assert after_dense["grids"] - after_sparse["grids"] == len(empty_here)
        assert renderer.last.empty == 0
    finally:
        renderer.close()


def test_non_finite_voxels_are_filled_as_the_whole_volume_fills_them(client, tmp_path):
    """A float32 volume with NaN, +inf and -inf voxels and one brick NaN over its whole
    region: the fill is the volume's (its smallest and largest finite values, found from
    the workers' counts of their bricks), the same as the single process's, for 8 bricks,
    outside and inside; the client warns once with the volume's counts."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, 29)] * 3, indexing="ij")
    data = (220.0 * np.clip(1.1 - np.sqrt(x ** 2 + 1.3 * y ** 2 + z ** 2), 0, 1)).astype(np.float32)
    data[14:29, 14:29, 0:16] = np.nan                       # brick (1, 1, 0) of 15³ with its halo
    data[3:6, 20:22, 25:27] = np.nan
    data[20, 4, 22] = np.inf
    data[5, 5, 5] = -np.inf
    data[28, 0, 28] = -7.0                                  # the volume's smallest finite value
    npy = str(tmp_path / "nan.npy")
    np.save(npy, data)
    tf = {"type": "piecewise", "colour": "0 1 1 1, 1 1 0.1 0.1", "opacity": "0 6, 0.1 0, 1 6"}
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, 15)
    try:
        for i, kw in enumerate((dict(), dict(origin=(0.05, -0.1, 0.02), target=(1.0, 1.0, 0.3), fov=80))):
            f = frame(transfer_function=tf, value_range=(-7, 230), **kw)
            with pytest.warns(UserWarning, match="not finite") as whole:
                want = single_process(f, data)
            if i == 0:
                with pytest.warns(UserWarning, match=r"^sort-last: .*nan\.npy: ") as parts:
                    got = renderer.render(f)
                counts = [str(w.message).split(": ", 2)[2].split(":")[0] for w in (parts[0], whole[0])]
                assert counts[0] == counts[1], counts
            else:
                got = renderer.render(f)
            assert np.all(np.isfinite(want)) and np.abs(want - np.array(f.background)).max() > 0.1
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    finally:
        renderer.close()


def test_a_killed_worker_s_bricks_are_read_again(client, volume):
    data, npy, _ = volume
    client.wait_for_workers(2, timeout=60)
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, 16)
    try:
        f = frame()
        want = single_process(f, data)
        np.testing.assert_allclose(renderer.render(f), want, atol=1e-5)
        pids = client.run(os.getpid)
        holders = client.who_has(list(renderer.bricks.values()))
        victim = next(iter(next(iter(holders.values()))))
        os.kill(pids[victim], signal.SIGKILL)
        np.testing.assert_allclose(renderer.render(f), want, atol=1e-5)       # recomputed elsewhere
    finally:
        renderer.close()
        client.wait_for_workers(2, timeout=60)


def test_a_worker_killed_in_the_middle_of_a_frame(client, volume):
    """The worker is killed while it marches bricks of the frame: its bricks and partial
    images are recomputed elsewhere and the frame is still the single-process image."""
    data, npy, _ = volume
    client.wait_for_workers(2, timeout=60)
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, 8)
    try:
        f = frame(width=48, height=48)
        want = single_process(f, data)
        renderer.render(frame())                     # bricks read, kernels traced
        pids = client.run(os.getpid)
        out = {}
        worker = threading.Thread(target=lambda: out.update(image=renderer.render(f)))
        worker.start()
        victim = None
        deadline = time.monotonic() + 60
        while victim is None and worker.is_alive() and time.monotonic() < deadline:
            for address, keys in client.processing().items():
                if any(str(k).startswith("render_brick") for k in keys):
                    victim = address
                    break
            time.sleep(0.001)
        assert victim is not None, "no brick was being rendered: the test did not test"
        os.kill(pids[victim], signal.SIGKILL)
        worker.join(300)
        np.testing.assert_allclose(out["image"], want, atol=1e-5)
    finally:
        renderer.close()
        client.wait_for_workers(2, timeout=60)


def test_visibility_order_is_front_to_back_along_every_ray():
    """Along any ray from the camera the bricks it crosses come in increasing order."""
    layout = Layout((32, 32, 32), (8, 8, 8))
    rng = np.random.default_rng(0)
    for origin in ((2.2, -3.0, 1.4), (0.05, -0.1, 0.02), (0.1, -3.0, -0.05)):
        f = frame(origin=origin)
        rank = {b: i for i, b in enumerate(visibility_order(f, BOX, layout))}
        inv = np.linalg.inv(BOX)
        o = (inv @ np.append(origin, 1.0))[:3]
        for d in rng.normal(size=(200, 3)):
            d /= np.linalg.norm(d)
            ts = np.linspace(0, 6, 3000)
            pts = o + ts[:, None] * (inv[:3, :3] @ d)
            inside = np.all(np.abs(pts) < 1, axis=1)
            cells = np.floor((pts[inside] + 1) * 16 / 8).astype(int)[:, ::-1]
            seq = [rank[tuple(c)] for c in cells]
            assert seq == sorted(seq)


def test_bad_input_is_refused_in_one_line(client, volume):
    data, npy, _ = volume
    with pytest.raises(ValueError, match=r"^sort-last: brick = \(8, 0, 8\) is invalid"):
        SortLastRenderer(client, VolumeSource(npy), BOX, (8, 0, 8))
    with pytest.raises(ValueError, match=r"^sort-last: to_world has shape \(3, 3\)"):
        SortLastRenderer(client, VolumeSource(npy), np.eye(3), 16)
    renderer = SortLastRenderer(client, VolumeSource(npy), BOX, 32)
    try:
        with pytest.raises(ValueError, match=r"^sort-last: value_range = \(5, 5\) is invalid"):
            renderer.render(frame(value_range=(5, 5)))
    finally:
        renderer.close()


def test_a_cluster_without_workers_is_waited_for_then_refused_in_one_line(volume, monkeypatch):
    """A renderer made while the cluster has no worker (starting, or a nanny restarting
    the last one) waits for one through Dask (``Client.wait_for_workers``); a cluster
    that gets none in time is refused in one line."""
    import threading

    import distributed

    import mitvol.dask.sortlast as sortlast

    data, npy, _ = volume
    monkeypatch.setattr(sortlast, "WAIT_FOR_WORKERS_S", 0.5)
    with distributed.LocalCluster(n_workers=0, processes=True, dashboard_address=":0", silence_logs=40) as cluster, \
            distributed.Client(cluster) as empty:
        with pytest.raises(ValueError, match=r"^sort-last: the cluster has no worker after 0.5 s: "
                                             r"expected at least one$"):
            SortLastRenderer(empty, VolumeSource(npy), BOX, 32)
        monkeypatch.setattr(sortlast, "WAIT_FOR_WORKERS_S", 120.0)
        threading.Timer(1.0, cluster.scale, args=(1,)).start()         # a worker joins a second later
        renderer = SortLastRenderer(empty, VolumeSource(npy), BOX, 32)
        try:
            assert len(set(renderer._place.values())) == 1
            f = frame()
            np.testing.assert_allclose(renderer.render(f), single_process(f, data), atol=1e-5)
        finally:
            renderer.close()


def _counted(client):
    return {k: sum(s[k] for s in client.run(worker_loads).values()) for k in ("bricks", "grids")}


def test_with_chunk_statistics_a_brick_the_transfer_function_empties_is_never_read(client, volume, tmp_path):
    """A store with mitvol's per-chunk statistics (zarr_store.write's): no brick is read
    when the renderer starts; a frame whose transfer function empties most bricks reads
    only the others (counted on the workers; which are empty is found here from the
    voxels of each brick's region); a later frame
    that needs every brick reads exactly the rest; images equal the single process's.
    Bricks of 12×11×10 (not whole chunks) are bounded by their chunks: at least the
    bricks their own voxels need are read, not all, and the image is still equal.
    Statistics that do not match the array are ignored with a warning: every brick is
    read first, as without them."""
    import zarr
    from mitvol.io import chunk_stats
    data, _, _ = volume
    store = str(tmp_path / "stats.zarr")
    zarr_store.write(store, VolumeData(data, (1.0, 1.0, 1.0)), chunks=8)           # 64 chunks: 64 bricks
    layout = Layout(data.shape, (8, 8, 8))
    foot = 0.8
    sparse = dict(TF, opacity=f"0 0, {foot} 0, 0.9 3, 1 6")
    nonempty = set()
    for index in layout.indices():
        lo, hi = layout.region(index)              # core and halo: the statistics' haloed chunk
        if data[tuple(slice(a, b) for a, b in zip(lo, hi))].max() / 255.0 > foot:
            nonempty.add(index)
    assert 0 < len(nonempty) < len(layout.indices()) // 2, len(nonempty)     # most bricks empty: the test tests
    before = _counted(client)
    renderer = SortLastRenderer(client, VolumeSource(store), BOX)
    try:
        assert renderer.from_stats and renderer.layout.brick == (8, 8, 8)
        assert _counted(client) == before and not renderer.bricks                # nothing read yet
        f1 = frame(transfer_function=sparse, scale=4.0)
        np.testing.assert_allclose(renderer.render(f1), single_process(f1, data), rtol=0, atol=1e-5)
        assert renderer.last.bricks == len(nonempty) and renderer.last.empty == 64 - len(nonempty), renderer.last
        after = _counted(client)
        assert after["bricks"] - before["bricks"] == len(nonempty)                # only those read
        assert set(renderer.bricks) == nonempty
        for kw in (dict(origin=(-2.0, 2.5, -1.8)), dict(origin=(0.05, -0.1, 0.02), target=(1.0, 1.0, 0.3), fov=80),
                   dict(mode="mip", window=(0.3, 0.9))):
            f2 = frame(**kw)
            np.testing.assert_allclose(renderer.render(f2), single_process(f2, data), rtol=0, atol=1e-5, err_msg=str(kw))
        assert _counted(client)["bricks"] - after["bricks"] == 64 - len(nonempty)    # the rest, once
    finally:
        renderer.close()
    # Bricks that are not whole chunks: the chunks' bounds are wider, never narrower
    layout = Layout(data.shape, (12, 11, 10))
    left = sum(data[tuple(slice(a, b) for a, b in zip(*layout.region(i)))].max() / 255.0 > foot
               for i in layout.indices())
    before = _counted(client)
    renderer = SortLastRenderer(client, VolumeSource(store), BOX, layout.brick)
    try:
        f1 = frame(transfer_function=sparse, scale=4.0)
        np.testing.assert_allclose(renderer.render(f1), single_process(f1, data), rtol=0, atol=1e-5)
        read = _counted(client)["bricks"] - before["bricks"]
        assert left <= renderer.last.bricks == read < len(layout.indices()), (left, renderer.last)
    finally:
        renderer.close()
    # Stale: written for another chunking
    attrs = zarr.open_array(store=store + "/0", mode="r+").attrs
    attrs[chunk_stats.KEY] = dict(attrs[chunk_stats.KEY], chunks=[16, 16, 16])
    before = _counted(client)
    with pytest.warns(UserWarning, match=r"^sort-last: .*stats\.zarr: its mitvol_chunk_stats are ignored \(written "
                                         r"for shape \[32, 32, 32\] and chunks \[16, 16, 16\], the array has "
                                         r"\[32, 32, 32\] and \[8, 8, 8\]\): every brick is read once first"):
        renderer = SortLastRenderer(client, VolumeSource(store), BOX)
    try:
        assert not renderer.from_stats
        f1 = frame(transfer_function=sparse, scale=4.0)
        np.testing.assert_allclose(renderer.render(f1), single_process(f1, data), rtol=0, atol=1e-5)
        assert _counted(client)["bricks"] - before["bricks"] == 64
    finally:
        renderer.close()


def test_chunk_statistics_of_non_finite_data_counted_on_the_workers(client, tmp_path):
    """A float32 store written by zarr itself (no statistics) with NaN, ±inf and a chunk
    all NaN: mitvol.dask.stats counts its chunks on the workers (each chunk read once
    there, none in this process) into the counts numpy finds; with them the sort-last
    image takes the volume's fill (its warning's counts the single process's), reads only
    the bricks the transfer function leaves, and equals the single-process image."""
    import zarr
    from mitvol.dask import stats
    from mitvol.io import chunk_stats
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, 29)] * 3, indexing="ij")
    # the blob in the corner of chunk (0, 0, 0): the transfer function below empties the others
    data = (220.0 * np.clip(1.1 - 2.0 * np.sqrt((x + 0.5) ** 2 + 1.3 * (y + 0.5) ** 2 + (z + 0.5) ** 2), 0, 1))
    data = data.astype(np.float32)
    data[14:29, 14:29, 0:15] = np.nan                  # chunk (1, 1, 0) of 15³: all NaN
    data[3:6, 20:22, 25:27] = np.nan
    data[20, 4, 22] = np.inf
    data[5, 5, 5] = -np.inf
    data[28, 0, 28] = -7.0
    store = str(tmp_path / "foreign.zarr")
    array = zarr.create_array(store, shape=data.shape, chunks=(15, 15, 15), dtype=data.dtype)
    array[:] = data
    local_before = stats.worker_reads()["chunks"]
    workers_before = sum(r["chunks"] for r in client.run(stats.worker_reads).values())
    counts = stats.write_on_workers(client, store)
    assert stats.worker_reads()["chunks"] == local_before                       # no chunk read here
    assert sum(r["chunks"] for r in client.run(stats.worker_reads).values()) - workers_before == 8
    assert counts == chunk_stats.compute(zarr_store.open_volume(store))
    assert chunk_stats.read(zarr_store.open_volume(store))[0] == counts
    tf = {"type": "piecewise", "colour": "0 1 1 1, 1 1 0.1 0.1", "opacity": "0 0, 0.75 0, 1 6"}
    before = _counted(client)
    renderer = SortLastRenderer(client, VolumeSource(store), BOX)
    try:
        assert renderer.from_stats
        f = frame(transfer_function=tf, value_range=(-7, 230))
        with pytest.warns(UserWarning, match="not finite") as whole:
            want = single_process(f, data)
        with pytest.warns(UserWarning, match=r"^sort-last: .*foreign\.zarr: ") as parts:
            got = renderer.render(f)
        message = [str(w.message).split(": ", 2)[2].split(":")[0] for w in (parts[0], whole[0])]
        assert message[0] == message[1], message
        assert np.all(np.isfinite(want)) and np.abs(want - np.array(f.background)).max() > 0.1
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
        assert 0 < renderer.last.bricks < 8
        assert _counted(client)["bricks"] - before["bricks"] == renderer.last.bricks
    finally:
        renderer.close()
