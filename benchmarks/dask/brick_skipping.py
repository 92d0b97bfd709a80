"""Sort-last frame time of a sparse volume with and without empty-space skipping inside
each brick (issue 17), and the steps the bricks' marches take.

    python benchmarks/dask/brick_skipping.py [--size 256] [--bricks 64 80] [--workers 2]
                                             [--repeats 5] [--pixels 192] [--out out/bench-dask]

A sparse ``--size``³ uint8 volume (five balls in exact zeros, 1.2 % of the voxels
non-zero at 256³) in bricks of each ``--bricks`` edge (64: a multiple of the skipping bricks' 8;
80: not), on a ``LocalCluster`` of ``--workers`` one-thread workers. Per brick size, the
same frame rendered with ``Frame.skip_empty`` on and off, alternating, ``--repeats``
times after one warm-up each (the bricks' scenes built and their march traced): best and
median wall time per frame and of the bricks' own render time summed over workers
(``FrameStats.compute − composite``: the march, without scheduling, transfers and
compositing), and the images' largest difference (0: bit for bit). The
steps, summed over bricks and pixels: each brick's own scene (``part_scene``) with the
``n:steps`` AOV, in this process (a leap counts as one step). Printed and written as
``brick_skipping.json``; docs/distributed.md quotes it.
"""

from __future__ import annotations

import argparse
import dataclasses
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

BOX = [[0.8, 0, 0, 0.0], [0, 0.8, 0, 0.0], [0, 0, 0.8, 0.0], [0, 0, 0, 1]]


def sparse_volume(n: int):
    """Five balls of radius ``n/12`` (uint8, a linear fall-off) in exact zeros."""
    import numpy as np
    data = np.zeros((n, n, n), np.uint8)
    r = n / 12
    for c in ((0.3, 0.3, 0.7), (0.7, 0.6, 0.3), (0.5, 0.5, 0.5), (0.2, 0.75, 0.25), (0.8, 0.2, 0.6)):
        lo = [max(int(ci * n - r) - 1, 0) for ci in c]
        hi = [min(int(ci * n + r) + 2, n) for ci in c]
        z, y, x = np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij")
        d = np.sqrt((z - c[0] * n) ** 2 + (y - c[1] * n) ** 2 + (x - c[2] * n) ** 2)
        block = np.clip(255 * (1 - d / r), 0, 255).astype(np.uint8)
        view = data[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        np.maximum(view, block, out=view)
    return data


def steps(data, brick, frame, to_world, skip_taskless: bool = True):
    """The steps of every brick's march (the ``n:steps`` AOV of each brick's own scene,
    ``part_scene``, in this process; a leap counts as one), summed over bricks and
    pixels; with ``skip_taskless``, not those of the bricks the transfer function empties
    (they get no task: the same with skipping or without)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    from mitvol.dask import sortlast as S
    layout = S.Layout(data.shape, brick)
    step = S.default_step(to_world, data.shape)
    total = 0
    for index in layout.indices():
        lo, hi = layout.region(index)
        b = S.Brick.of(layout, index, data[tuple(slice(a, c) for a, c in zip(lo, hi))])
        if skip_taskless and S.empty_bricks(np.array([S.brick_range(b.region, None)]), frame)[0]:
            continue
        scene = mi.load_dict(S.part_scene(b, frame, to_world, step, aovs="a:opacity,n:steps"))
        integrator = scene.integrator()
        integrator.prepare_scene(scene)
        _, sampler, ray, _, _ = S.frame_rays(frame)
        _, _, aovs, _ = integrator.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler, ray=ray,
                                          δL=None, state_in=None, active=mi.Bool(True))
        total += int(np.sum(np.array(aovs[1], np.float64)))
    return total


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--bricks", type=int, nargs="+", default=[64, 80])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--pixels", type=int, default=192)
    p.add_argument("--out", default=os.path.join(ROOT, "out", "bench-dask"))
    args = p.parse_args(argv)

    import distributed
    import mitsuba as mi
    import numpy as np
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (plugins)
    from benchmarks.common.machine import describe as describe_machine
    from mitvol.dask.sortlast import Frame, SortLastRenderer, VolumeSource

    n = args.size
    data = sparse_volume(n)
    folder = tempfile.mkdtemp(prefix="mitvol-brick-skipping-")
    path = os.path.join(folder, "v.npy")
    np.save(path, data)
    tf = {"type": "piecewise", "colour": "0 0.2 0.3 1, 0.5 1 0.8 0.4, 1 1 0.1 0.1", "opacity": "0 0, 0.1 0, 1 6"}
    frame = Frame(origin=(2.2, -3.0, 1.4), target=(0, 0, 0), up=(0, 0, 1), fov=35, width=args.pixels,
                  height=args.pixels, transfer_function=tf, value_range=(0, 255), scale=4.0)
    frames = {"on": frame, "off": dataclasses.replace(frame, skip_empty=False)}
    out = {"machine": describe_machine(), "load_average_before": os.getloadavg(), "size": n,
           "nonzero_fraction": float(np.count_nonzero(data) / data.size), "workers": args.workers,
           "pixels": args.pixels, "repeats": args.repeats, "runs": []}
    with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        for edge in args.bricks:
            r = SortLastRenderer(client, VolumeSource(path), np.array(BOX), edge)
            images, walls, march = {}, {"on": [], "off": []}, {"on": [], "off": []}
            for f in frames.values():
                r.render(f)                            # warm: scenes built, march traced
            for _ in range(args.repeats):
                for name, f in frames.items():
                    t0 = time.perf_counter()
                    images[name] = r.render(f)
                    walls[name].append(time.perf_counter() - t0)
                    march[name].append(r.last.compute - r.last.composite)
            marched = r.last.bricks
            r.close()
            counted = {name: steps(data, (edge,) * 3, f, BOX) for name, f in frames.items()}
            run = {"brick": edge, "bricks": int(np.prod([-(-n // edge)] * 3)), "marched": marched,
                   "max_difference": float(np.abs(images["on"] - images["off"]).max())}
            for name in frames:
                run[name] = dict(best_s=min(walls[name]), median_s=statistics.median(walls[name]),
                                 bricks_best_s=min(march[name]), bricks_median_s=statistics.median(march[name]),
                                 steps=counted[name])
            run["speed-up (best)"] = run["off"]["best_s"] / run["on"]["best_s"]
            run["bricks' speed-up (best)"] = run["off"]["bricks_best_s"] / run["on"]["bricks_best_s"]
            run["steps ratio"] = counted["on"] / counted["off"]
            out["runs"].append(run)
            print(json.dumps(run), flush=True)
    out["load_average_after"] = os.getloadavg()
    shutil.rmtree(folder, ignore_errors=True)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "brick_skipping.json"), "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
