"""``mitvol render-many SPEC --scheduler tcp://HOST:PORT|local[:N] -o DIR [--turntable N]``.

Kept apart from :mod:`mitvol.dask.batch` so that the ``mitvol`` command imports Dask only
when this subcommand runs. Errors are one line: a wrong command line or spec exits with
status 2 (``mitvol: …``), a failing render or an unreachable scheduler with 1.
"""

from __future__ import annotations

import os
import re
import time

from ..io import chunk_stats, zarr_store

#: ``local`` or ``local:N`` (N worker processes), else a scheduler's address.
_LOCAL = re.compile(r"^local(?::(\d+))?$")
_ADDRESS = re.compile(r"^(tcp|tls)://[^\s/:]+:\d{1,5}$")


def add_render_many_parser(sub) -> None:
    p = sub.add_parser("render-many", help="render a batch of frames (a JSON or TOML spec) on a Dask cluster")
    p.add_argument("spec", help="batch spec, .json or .toml (see docs/distributed.md)")
    p.add_argument("--scheduler", default="local",
                   help="tcp://HOST:PORT of a running Dask scheduler, or local[:N] for a LocalCluster of N "
                        "worker processes, one thread each (default: local, one per core)")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="folder for the frames (created if missing); frames already there are not rendered again")
    p.add_argument("--turntable", type=int, default=None, metavar="N",
                   help="N frames of a turntable of the scene's camera (sets the spec's turntable frames)")
    p.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba variant on the workers (default: llvm_ad_rgb)")
    p.add_argument("--threads", type=int, default=None,
                   help="Dr.Jit threads per worker (default: the worker's share of its host's cores)")
    p.set_defaults(func=cmd_render_many, render_many_parser=p)


def parse_scheduler(value: str):
    """``("local", n)`` (n None: one worker per core) or ``("address", value)``; None if neither."""
    m = _LOCAL.match(value)
    if m is not None:
        n = None if m.group(1) is None else int(m.group(1))
        return None if n == 0 else ("local", n)
    if _ADDRESS.match(value) and 0 < int(value.rsplit(":", 1)[1]) < 65536:
        return ("address", value)
    return None


def cmd_render_many(args) -> int:
    parser = args.render_many_parser

    def usage(message):
        parser.error(message)                # one line, exit status 2

    scheduler = parse_scheduler(args.scheduler)
    if scheduler is None:
        usage(f"--scheduler {args.scheduler!r} is invalid: expected tcp://HOST:PORT (a running Dask scheduler) "
              "or local[:N] with N >= 1")
    if args.turntable is not None and not 1 <= args.turntable <= 100_000:
        usage(f"--turntable {args.turntable} is invalid: expected a number of frames from 1 to 100000")
    if args.threads is not None and args.threads < 1:
        usage(f"--threads {args.threads} is invalid: expected an integer >= 1")
    out_dir = args.output
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        usage(f"-o {out_dir!r} is invalid: it exists and is not a folder: expected a folder for the frames")
    parent = os.path.dirname(os.path.abspath(out_dir))
    if not os.path.isdir(parent):
        usage(f"-o {out_dir!r} is invalid: the folder {parent} does not exist")

    from .spec import load_spec
    try:
        batch = load_spec(args.spec, args.turntable)
    except ValueError as e:
        usage(str(e))
    try:
        from distributed import Client, LocalCluster

        from .batch import render_many
    except ImportError as e:
        raise SystemExit(f"mitvol render-many: needs Dask ({e.name}): pip install 'mitvol[dask]'")
    import mitsuba as mi

    import mitvol
    if args.variant not in mi.variants() or not mitvol.supports(args.variant):
        usage(f"--variant {args.variant!r} is invalid: expected a JIT variant with AD in RGB or mono, "
              "e.g. 'llvm_ad_rgb'")
    os.makedirs(out_dir, exist_ok=True)

    t0 = time.perf_counter()
    cluster = None
    try:
        if scheduler[0] == "local":
            n = scheduler[1] or max(1, os.cpu_count() or 1)
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler[1], timeout="20s")
    except OSError as e:
        if cluster is not None:
            cluster.close()
        raise SystemExit(f"mitvol render-many: --scheduler {args.scheduler}: cannot connect: "
                         f"{' '.join(str(e).split())}")
    try:
        report = render_many(batch.jobs, client, out_dir, videos=batch.videos, variant=args.variant,
                             threads=args.threads)
    except ValueError as e:
        raise SystemExit(f"mitvol render-many: {' '.join(str(e).split())}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    videos = f"; wrote {', '.join(report.videos)}" if report.videos else ""
    print(f"mitvol: render-many: {len(report.written)} frame(s) rendered, {len(report.skipped)} already in "
          f"{out_dir}, in {time.perf_counter() - t0:.1f} s{videos}")
    return 0


def add_stats_parser(sub) -> None:
    p = sub.add_parser("stats", help="compute a Zarr store's per-chunk statistics and write them into it",
                       description=chunk_stats.__doc__.split("\n\n")[0])
    p.add_argument("store", help="a Zarr array or OME-Zarr image (.zarr)")
    p.add_argument("--level", type=int, help="OME-Zarr: the resolution level (default 0)")
    p.add_argument("--scheduler", default=None,
                   help="tcp://HOST:PORT or local[:N]: compute on Dask workers (default: in this process)")
    p.set_defaults(func=cmd_stats, stats_parser=p)


def cmd_stats(args) -> int:
    scheduler = None if args.scheduler is None else parse_scheduler(args.scheduler)
    if args.scheduler is not None and scheduler is None:      # one line, exit status 2
        args.stats_parser.error(f"--scheduler {args.scheduler!r} is invalid: expected tcp://HOST:PORT "
                                "(a running Dask scheduler) or local[:N] with N >= 1")
    if scheduler is None:
        counts = zarr_store.write_chunk_stats(args.store, level=args.level)
    else:
        from .stats import write_on_workers
        import distributed
        if scheduler[0] == "local":
            with distributed.LocalCluster(n_workers=scheduler[1], threads_per_worker=1, dashboard_address=None,
                                          silence_logs=40) as cluster, distributed.Client(cluster) as client:
                counts = write_on_workers(client, args.store, level=args.level)
        else:
            with distributed.Client(scheduler[1]) as client:
                counts = write_on_workers(client, args.store, level=args.level)
    total = chunk_stats.volume_counts(counts)
    print(f"{args.store}: statistics of {len(counts)} chunks written ({total.size} voxels, {total.bad} not finite, "
          f"finite values {total.low:.7g} to {total.high:.7g})" if total.low is not None else
          f"{args.store}: statistics of {len(counts)} chunks written ({total.size} voxels, none finite)")
    return 0
