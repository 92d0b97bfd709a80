"""Sort-last rendering of a volume beyond each worker's memory, at the issue's size
(issue 17): 1024³ uint8 in Zarr (1 GiB; 4 GiB as the float32 grid one process renders)
on a LocalCluster of 4 worker processes of 768 MiB each.

    python benchmarks/dask/beyond_memory.py [--size 1024] [--limit-mib 768] [--brick 128]
                                            [--pixels 64] [--frames 3] [--no-reference]
                                            [--no-stealing] [--out out/bench-dask]

Printed and written as ``beyond_memory.json``: the frame times (the first traces a march
per brick), each worker's peak resident memory (VmHWM, over its whole life) against its
limit, what Dask spilled to disk, how often it paused a worker (at 80 % of its limit),
and the largest difference of the first frame from the single-process render of the same
volume (``--no-reference`` skips it: it needs about 10 GiB here).
tests/test_dask_beyond_memory.py is the small variant that runs in ``make test``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
if __package__ in (None, ""):
    sys.path.insert(0, ROOT)


def volume(shape):
    """A pyramid of three tent profiles with a tiled 16³ noise block, built in uint8 (no
    float64 volume on the way); ``shape`` in multiples of 16. tests/test_dask_beyond_memory.py
    renders it too."""
    import numpy as np
    tents = [np.minimum(np.arange(n), np.arange(n)[::-1]) * 215 // (n // 2) for n in shape]
    data = np.minimum(np.minimum(tents[0][:, None, None], tents[1][None, :, None]),
                      tents[2][None, None, :]).astype(np.uint8)
    noise = np.random.default_rng(1).integers(0, 40, (16, 16, 16), dtype=np.uint8)
    data.reshape(shape[0] // 16, 16, shape[1] // 16, 16, shape[2] // 16, 16)[...] += \
        noise[None, :, None, :, None, :]
    return data


def peak_rss() -> int:
    """This process's peak resident memory (Linux: VmHWM, exact, since the process began)."""
    with open("/proc/self/status") as f:
        return int(re.search(r"VmHWM:\s+(\d+) kB", f.read()).group(1)) * 1024


def spilled(dask_worker) -> int:
    """How many keys this Dask worker has spilled to disk."""
    return len(dask_worker.data.disk) if hasattr(dask_worker.data, "disk") else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=1024)
    p.add_argument("--limit-mib", type=int, default=768)
    p.add_argument("--brick", type=int, default=128)
    p.add_argument("--pixels", type=int, default=64)
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--no-reference", action="store_true")
    p.add_argument("--no-stealing", action="store_true",
                   help="turn Dask's work stealing off (a stolen brick task fetches its brick)")
    p.add_argument("--out", default=os.path.join(ROOT, "out", "bench-dask"))
    args = p.parse_args(argv)

    import dask
    import numpy as np
    from distributed import Client, LocalCluster

    import mitvol  # libLLVM before drjit
    from mitvol.dask.sortlast import Frame, SortLastRenderer, VolumeSource, single_process_scene
    from mitvol.io import zarr_store
    from mitvol.io.volume_data import VolumeData

    shape = (args.size,) * 3
    limit = args.limit_mib * 2 ** 20
    tf = {"type": "piecewise", "colour": "0 0.2 0.3 1, 0.5 1 0.8 0.4, 1 1 0.1 0.1",
          "opacity": "0 0, 0.25 0, 0.6 3, 1 8"}
    frames = [Frame(origin=(3.0 * np.cos(a), 3.0 * np.sin(a), 1.2), target=(0, 0, 0), up=(0, 0, 1), fov=35,
                    width=args.pixels, height=args.pixels, transfer_function=tf, value_range=(0, 255), scale=2.0,
                    background=(0.05, 0.05, 0.08))
              for a in np.linspace(0, 2 * np.pi, args.frames, endpoint=False)]
    out = {"shape": shape, "limit_mib": args.limit_mib, "brick": args.brick, "pixels": args.pixels,
           "work_stealing": not args.no_stealing}
    dask.config.set({"distributed.scheduler.work-stealing": not args.no_stealing})
    os.makedirs(args.out, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mitvol-beyond-") as tmp:
        t0 = time.perf_counter()
        data = volume(shape)
        store = os.path.join(tmp, "big.zarr")
        zarr_store.write(store, VolumeData(data, (1.0, 1.0, 1.0)), chunks=args.brick)
        out["write_s"] = time.perf_counter() - t0
        with LocalCluster(n_workers=4, threads_per_worker=1, processes=True, memory_limit=limit,
                          dashboard_address=None, silence_logs=30) as cluster, Client(cluster) as client:
            pids = client.run(os.getpid)
            renderer = SortLastRenderer(client, VolumeSource(store), np.eye(4))
            images, stats = [], []
            for f in frames:
                images.append(renderer.render(f))
                stats.append(renderer.last)
                print(f"frame {len(stats)}: {stats[-1]}", flush=True)
            renderer.close()
            out["peak_rss_mib"] = {a: v / 2 ** 20 for a, v in client.run(peak_rss).items()}
            out["spilled_keys"] = sum(client.run(spilled).values())
            out["restarted"] = client.run(os.getpid) != pids
            # Dask's memory monitor logs each pause (at 80 % of the limit) as a warning
            out["pauses"] = sum(sum("Pausing worker" in message for _, message in log)
                                for log in client.get_worker_logs().values())
        out["frames"] = [dict(s.__dict__) for s in stats]
        if not args.no_reference:
            import mitsuba as mi
            mi.set_variant(mitvol.DEFAULT_VARIANT)
            t0 = time.perf_counter()
            want = np.array(mi.render(mi.load_dict(single_process_scene(frames[0], data, np.eye(4)))))
            out["reference_s"] = time.perf_counter() - t0
            out["max_abs_difference"] = float(np.abs(want - images[0]).max())
    print(json.dumps(out, indent=1))
    with open(os.path.join(args.out, "beyond_memory.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
