"""Sort-last rendering of a volume larger than a worker's memory (issue 17): a 640×512×512
uint8 volume in Zarr, 640 MiB as the float32 grid a single process renders, on four
worker processes of 512 MiB each. The bricks stay resident in uint8 and each worker
converts a brick to float32 when it renders it (keeping PART_SHARE of its limit of such
grids: one brick here); the images of two frames equal the single-process render to
1e-5, no worker's peak resident memory (VmHWM, over its whole life) reaches 80 % of its
limit (where Dask would pause it), none restarts, none spills a brick to disk. Measured:
peaks of 250-268 MiB (a mitsuba + mitvol worker that has traced a march holds about
200 MiB before any brick).

The heavier variant the issue names (1024³ uint8 on 768 MiB workers) is
benchmarks/dask/beyond_memory.py."""

import dask
import distributed
import mitsuba as mi
import numpy as np

from benchmarks.dask.beyond_memory import peak_rss, spilled, volume
from mitvol.dask.sortlast import PART_SHARE, Frame, SortLastRenderer, VolumeSource, single_process_scene
from mitvol.io import zarr_store
from mitvol.io.volume_data import VolumeData

SHAPE = (640, 512, 512)                 # z, y, x: 160 MiB of uint8
LIMIT = 512 * 2 ** 20                   # per worker
BRICK = (128, 256, 256)                 # 20 bricks: 8 MiB of uint8, 32 MiB as float32 grids
TF = {"type": "piecewise", "colour": "0 0.2 0.3 1, 0.5 1 0.8 0.4, 1 1 0.1 0.1",
      "opacity": "0 0, 0.25 0, 0.6 3, 1 8"}


def test_a_volume_beyond_each_worker_s_memory(tmp_path):
    data = volume(SHAPE)                                # the benchmark's volume, smaller
    assert 4 * data.size > LIMIT                         # the float32 grid: beyond any one worker
    store = str(tmp_path / "big.zarr")
    zarr_store.write(store, VolumeData(data, (1.0, 1.0, 1.0)), chunks=128)
    box = np.diag([0.8, 0.8, 1.0, 1.0])                  # x, y, z half-extents follow the voxel counts
    frames = [Frame(origin=(2.2, -3.0, 1.4), target=(0, 0, 0), up=(0, 0, 1), fov=35, width=40, height=40,
                    transfer_function=TF, value_range=(0, 255), scale=2.0, background=(0.05, 0.05, 0.08)),
              Frame(origin=(-1.5, 2.8, -2.0), target=(0, 0, 0.1), up=(0, 0, 1), fov=40, width=40, height=40,
                    transfer_function=dict(TF, opacity="0 0, 0.3 0, 0.7 4, 1 8"), value_range=(0, 255),
                    scale=3.0, background=(0.05, 0.05, 0.08))]
    # Work stealing on (Dask's default): a stolen brick is fetched by its thief, whose march
    # kernel is the one every brick launches
    with dask.config.set({"distributed.scheduler.work-stealing": True}), \
            distributed.LocalCluster(n_workers=4, threads_per_worker=1, processes=True, memory_limit=LIMIT,
                                     dashboard_address=None, silence_logs=40) as cluster, \
            distributed.Client(cluster) as client:
        pids = client.run(lambda: __import__("os").getpid())
        renderer = SortLastRenderer(client, VolumeSource(store), box, BRICK)
        images, stats = [], []
        for f in frames:
            images.append(renderer.render(f))
            stats.append(renderer.last)
        renderer.close()
        peaks = client.run(peak_rss)
        assert client.run(lambda: __import__("os").getpid()) == pids       # no worker was restarted
        assert sum(client.run(spilled).values()) == 0                     # the bricks stayed in memory
    assert len(peaks) == 4 and stats[0].bricks == 20
    assert stats[1].new_kernels == 0, stats[1]
    for address, peak in peaks.items():
        assert peak < 0.8 * LIMIT, (address, peak / 2 ** 20)
    # a worker keeps at most one brick as a float32 grid: the others are converted per frame
    assert PART_SHARE * LIMIT < 2 * 4 * np.prod(BRICK)

    for f, got in zip(frames, images):
        want = np.array(mi.render(mi.load_dict(single_process_scene(f, data, box)), seed=f.seed))
        assert np.abs(want - np.array(f.background)).max() > 0.1          # the volume is seen
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
