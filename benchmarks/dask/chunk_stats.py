"""Sort-last start-up with and without a store's per-chunk statistics (issue 17): the
bricks read, the bytes read and the wall time from a new renderer to its first image,
under a transfer function that empties most bricks.

    python benchmarks/dask/chunk_stats.py [--size 256] [--chunk 32] [--workers 2] [--repeats 3]
                                          [--pixels 64] [--out out/bench-dask]

One store written by ``zarr_store.write`` (its chunks' statistics included) and a copy of
it without the attribute (what a store from another tool is); the same frame rendered by
a fresh ``SortLastRenderer`` over each, alternating, ``--repeats`` times (median and best
of the wall times; a renderer over a third store warms the workers' march kernel first).
Also timed: ``zarr_store.write`` of the volume, ``chunk_stats.compute`` in this process
and ``mitvol.dask.stats.compute`` on the workers. Printed and written as
``chunk_stats.json``; docs/distributed.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
if __package__ in (None, ""):
    sys.path.insert(0, ROOT)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--chunk", type=int, default=32)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--pixels", type=int, default=64)
    p.add_argument("--out", default=os.path.join(ROOT, "out", "bench-dask"))
    args = p.parse_args(argv)

    import distributed
    import mitsuba as mi
    import numpy as np
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (plugins)
    from benchmarks.dask.beyond_memory import volume
    from benchmarks.common.machine import describe as describe_machine
    from mitvol.dask import stats as dask_stats
    from mitvol.dask.sortlast import Frame, SortLastRenderer, VolumeSource, worker_loads
    from mitvol.io import chunk_stats, zarr_store
    from mitvol.io.volume_data import VolumeData

    n = args.size
    data = volume((n, n, n))
    folder = tempfile.mkdtemp(prefix="mitvol-chunk-stats-")
    with_stats, without = os.path.join(folder, "with.zarr"), os.path.join(folder, "without.zarr")
    warm = os.path.join(folder, "warm.zarr")
    t0 = time.perf_counter()
    zarr_store.write(with_stats, VolumeData(data, (1.0, 1.0, 1.0)), chunks=args.chunk)
    t_write = time.perf_counter() - t0
    shutil.copytree(with_stats, without)
    shutil.copytree(with_stats, warm)
    import zarr
    del zarr.open_array(store=os.path.join(without, "0"), mode="r+").attrs[chunk_stats.KEY]
    t0 = time.perf_counter()
    chunk_stats.compute(zarr_store.open_volume(with_stats))
    t_local = time.perf_counter() - t0

    # A TF that leaves the pyramid's tip only (values above 0.8 of 255)
    tf = {"type": "piecewise", "colour": "0 0.2 0.3 1, 1 1 0.8 0.4", "opacity": "0 0, 0.8 0, 1 6"}
    frame = Frame(origin=(2.2, -3.0, 1.4), target=(0, 0, 0), up=(0, 0, 1), fov=35, width=args.pixels,
                  height=args.pixels, transfer_function=tf, value_range=(0, 255), scale=4.0)
    rows = {"with": [], "without": []}
    with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        t0 = time.perf_counter()
        dask_stats.compute(client, with_stats)
        t_workers = time.perf_counter() - t0
        r = SortLastRenderer(client, VolumeSource(warm))
        r.render(frame)                                       # the march traced on the workers
        r.close()
        images = {}
        for _ in range(args.repeats):
            for name, store in (("without", without), ("with", with_stats)):
                before = {k: sum(s[k] for s in client.run(worker_loads).values()) for k in ("bricks", "bytes")}
                t0 = time.perf_counter()
                r = SortLastRenderer(client, VolumeSource(store))
                images[name] = r.render(frame)
                wall = time.perf_counter() - t0
                after = {k: sum(s[k] for s in client.run(worker_loads).values()) for k in ("bricks", "bytes")}
                rows[name].append(dict(wall=wall, bricks_read=after["bricks"] - before["bricks"],
                                       bytes_read=after["bytes"] - before["bytes"], marched=r.last.bricks,
                                       empty=r.last.empty))
                r.close()
        diff = float(np.abs(images["with"] - images["without"]).max())
    shutil.rmtree(folder, ignore_errors=True)
    bricks = int(np.prod([-(-n // args.chunk)] * 3))
    out = {"machine": describe_machine(), "load_average": os.getloadavg(), "size": n, "chunk": args.chunk,
           "bricks": bricks, "workers": args.workers, "pixels": args.pixels, "repeats": args.repeats,
           "write_s": t_write, "stats_here_s": t_local, "stats_on_workers_s": t_workers,
           "max_difference": diff}
    for name, rs in rows.items():
        walls = [r["wall"] for r in rs]
        out[name] = dict(median_s=statistics.median(walls), best_s=min(walls), **{k: rs[-1][k] for k in
                                                                                   ("bricks_read", "bytes_read",
                                                                                    "marched", "empty")})
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "chunk_stats.json"), "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
