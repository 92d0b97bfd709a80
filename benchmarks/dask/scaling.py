"""Dask scaling on this machine (issue 17): batch throughput and sort-last frame time
against the number of workers (1, 2, 4 LocalCluster worker processes, one thread each).

    python benchmarks/dask/scaling.py [--workers 1,2,4] [--frames 24] [--size 64] [--out out/bench-dask]

Printed and written as ``scaling.json``:

* **batch**: ``--frames`` turntable frames of ``scenes/tf_three_colour.xml`` at
  ``--size``² pixels, after a warm-up frame per worker (scene loaded, kernels traced);
  frames per second, efficiency against ``workers ×`` the one-worker rate, and the
  workers' own render time (``compute``) against the wall time (the rest is scheduling,
  transport and writing).
* **sort-last**: a ``2·size``³ uint8 volume in an OME-Zarr store of ``size``³ chunks
  (8 bricks), ``size``² pixels, after a warm-up frame: frame time, the bricks' and the
  tree's compute (summed over workers), the compositing part, bytes of partial images
  sent into the tree per frame (``bytes_partial``, what the tree would move if no ``over``
  ran where its inputs are) and bytes the workers actually sent per frame
  (``bytes_moved``: Dask's own count of what each worker sent to other workers and to
  the client, the image included), the median brick's time, tree depth.

This machine has two cores shared with other work: beyond two workers the ideal is two,
not four (the efficiency is reported against both).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
if __package__ in (None, ""):
    sys.path.insert(0, ROOT)


def batch_run(client, n_frames: int, size: int, out: str) -> dict:
    from mitvol.dask.batch import render_many
    from mitvol.dask.spec import parse_spec
    scene = os.path.join(ROOT, "scenes", "tf_three_colour.xml")
    workers = list(client.scheduler_info()["workers"])
    warm = parse_spec({"scene": scene, "defines": {"res": size},
                       "jobs": [{"name": f"warm_{i}"} for i in range(2 * len(workers))]}, ROOT, "warm")
    render_many(warm.jobs, client, out, progress=False)
    batch = parse_spec({"scene": scene, "defines": {"res": size},
                        "turntable": {"frames": n_frames}}, ROOT, "bench")
    t0 = time.perf_counter()
    report = render_many(batch.jobs, client, out, progress=False)
    wall = time.perf_counter() - t0
    compute = sum(r.seconds for r in report.results.values())
    return {"frames": len(report.written), "wall_s": wall, "frames_per_s": len(report.written) / wall,
            "compute_s": compute, "new_render_kernels": sum(r.new_render_kernels for r in report.results.values())}


def sortlast_run(client, store: str, size: int) -> dict:
    import numpy as np

    from mitvol.dask.sortlast import Frame, SortLastRenderer, VolumeSource
    tf = {"type": "piecewise", "colour": "0 0.2 0.3 1, 0.5 1 0.8 0.4, 1 1 0.1 0.1",
          "opacity": "0 0, 0.2 0, 0.5 2, 1 6"}
    renderer = SortLastRenderer(client, VolumeSource(store), np.eye(4))
    frames = [Frame(origin=(3.0 * np.cos(a), 3.0 * np.sin(a), 1.2), target=(0, 0, 0), up=(0, 0, 1), fov=35,
                    width=size, height=size, transfer_function=tf, value_range=(0, 255), scale=2.0)
              for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    renderer.render(frames[0])                    # warm-up: bricks read, kernels traced
    stats, moved = [], []
    for f in frames[1:]:
        before = sum(client.run(sent).values())
        renderer.render(f)
        moved.append(sum(client.run(sent).values()) - before)
        stats.append(renderer.last)
    renderer.close()

    def median(key):
        return float(np.median([getattr(s, key) for s in stats]))
    return {"bricks": len(renderer.layout.indices()), "frame_s": median("seconds"), "compute_s": median("compute"),
            "composite_s": median("composite"), "bytes_partial": int(median("bytes_partial")),
            "bytes_moved": int(np.median(moved)), "brick_s": median("brick_median"), "levels": stats[-1].levels}


def sent(dask_worker) -> int:
    """Bytes this worker has sent to other processes (workers and the client)."""
    return int(dask_worker.transfer_outgoing_bytes_total)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", default="1,2,4")
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--out", default=os.path.join(ROOT, "out", "bench-dask"))
    args = p.parse_args(argv)

    import numpy as np
    from distributed import Client, LocalCluster

    import mitvol  # noqa: F401  (libLLVM before drjit)
    from mitvol.io import zarr_store
    from mitvol.io.volume_data import VolumeData

    os.makedirs(args.out, exist_ok=True)
    n = 2 * args.size
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    data = (255 * np.clip(1.2 - np.sqrt(x ** 2 + 1.5 * y ** 2 + z ** 2), 0, 1)).astype(np.uint8)
    results = {"machine_cores": os.cpu_count(), "size": args.size, "runs": []}
    with tempfile.TemporaryDirectory(prefix="mitvol-bench-dask-") as tmp:
        store = os.path.join(tmp, "v.zarr")
        zarr_store.write(store, VolumeData(data, (1.0, 1.0, 1.0)), chunks=args.size)
        for w in (int(v) for v in args.workers.split(",")):
            frames_dir = os.path.join(tmp, f"frames_{w}")
            os.makedirs(frames_dir)
            with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=40) as cluster, Client(cluster) as client:
                run = {"workers": w, "batch": batch_run(client, args.frames, args.size, frames_dir),
                       "sortlast": sortlast_run(client, store, args.size)}
            results["runs"].append(run)
            print(json.dumps(run))
    base = results["runs"][0]["batch"]["frames_per_s"] / results["runs"][0]["workers"]
    cores = os.cpu_count() or 1
    print(f"\n{'workers':>7} {'frames/s':>9} {'eff(ideal w)':>12} {'eff(ideal min(w,cores))':>23} "
          f"{'compute/wall':>12} | {'sort-last s':>11} {'compute s':>9} {'composite s':>11} {'brick s':>8} "
          f"{'bytes in':>9} {'bytes sent':>10}")
    for run in results["runs"]:
        b, s, w = run["batch"], run["sortlast"], run["workers"]
        run["batch"]["efficiency"] = b["frames_per_s"] / (base * w)
        run["batch"]["efficiency_cores"] = b["frames_per_s"] / (base * min(w, cores))
        print(f"{w:>7} {b['frames_per_s']:>9.2f} {b['efficiency']:>12.2f} {b['efficiency_cores']:>23.2f} "
              f"{b['compute_s'] / b['wall_s']:>12.2f} | {s['frame_s']:>11.3f} {s['compute_s']:>9.3f} "
              f"{s['composite_s']:>11.4f} {s['brick_s']:>8.4f} {s['bytes_partial']:>9} {s['bytes_moved']:>10}")
    with open(os.path.join(args.out, "scaling.json"), "w") as f:
        json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
