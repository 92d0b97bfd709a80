"""Timing renders honestly: compilation apart from execution, medians over runs.

Every measurement brackets the work with ``dr.eval`` and ``dr.sync_thread`` and reads
Dr.Jit's kernel history, which tells apart the kernels compiled for this render
(``cache_hit`` false: codegen + LLVM backend time) from those re-used. Kernels that
Dr.Jit found in its on-disk cache (``~/.drjit``, ``cache_disk``) cost only their
codegen and a load; a cold compile (empty cache) is measured by running in a process
whose ``HOME`` points at an empty directory (see :mod:`benchmarks.accuracy.compile_probe`).

On a shared machine single timings are noisy: :func:`time_render` takes the median
of several steady-state runs after a warm-up (the first render, which also
compiles), and chooses how many from a time budget when asked to. :func:`time_frame`
is one such render, for callers that interleave frames with something else (the
peer suite alternates them with VTK's) or time an edit with its frame.

Every suite times its renders here, so that all benchmarks measure the same thing.
"""

from __future__ import annotations

import statistics
import time

import drjit as dr
import mitsuba as mi


def time_frame(scene, seed: int = 0, spp: int = 0, integrator=None, update=None):
    """One render, timed: the benchmarks' only timer of a frame (:func:`time_render`
    builds its medians from it).

    ``update``: a callable run first, inside the timed window and the kernel history
    (e.g. a parameter edit and its ``params.update()``, timed together with the frame
    it causes). Returns the image and a dict: ``wall_s`` (until the image is evaluated
    and the thread synchronised), ``trace_s`` (until ``mi.render`` returns: the update
    and Python's tracing of the kernels, before they run), ``exec_s`` (the kernels'
    execution), ``compile_s`` (codegen + backend of the kernels compiled for this
    render), ``kernels``, ``kernels_compiled``, ``kernels_from_disk``, and
    ``slowest_kernel_s`` and ``slowest_kernel_ops`` (the execution time and IR
    operation count of the longest-running kernel: the march, in a ``raymarch`` render).
    The kernel history itself is not kept (its entries hold the kernels' source).
    """
    dr.kernel_history()  # clear
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        t0 = time.perf_counter()
        if update is not None:
            update()
        image = mi.render(scene, seed=seed, spp=spp, integrator=integrator)
        traced = time.perf_counter()
        dr.eval(image)
        dr.sync_thread()
        wall = time.perf_counter() - t0
        history = dr.kernel_history()
    jit = [k for k in history if k["type"] == dr.KernelType.JIT]
    compiled = [k for k in jit if not k.get("cache_hit", True)]
    slowest = max(jit, key=lambda k: k.get("execution_time", 0.0), default={})
    return image, {
        "wall_s": wall,
        "trace_s": traced - t0,
        "exec_s": sum(k.get("execution_time", 0.0) for k in history) * 1e-3,
        "compile_s": sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in compiled) * 1e-3,
        "kernels": len(jit),
        "kernels_compiled": len(compiled),
        # Dr.Jit marks a kernel loaded from its disk cache as a hit (cache_hit and cache_disk)
        "kernels_from_disk": sum(1 for k in jit if k.get("cache_disk", False)),
        "slowest_kernel_s": slowest.get("execution_time", 0.0) * 1e-3,
        "slowest_kernel_ops": slowest.get("operation_count"),
    }


def samples_of(scene, image, spp: int = 0) -> int:
    """Camera samples of one render: pixels × samples per pixel."""
    spp = spp or scene.sensors()[0].sampler().sample_count()
    return int(image.shape[0]) * int(image.shape[1]) * int(spp)


def time_render(scene, runs: int | None = 5, spp: int = 0, integrator=None, seed0: int = 0,
                budget_s: float = 1.0, min_runs: int = 3, max_runs: int = 31) -> tuple:
    """First render (with its compilation) and the median of steady-state ones.

    ``runs``: the number of steady-state runs, or None to choose it from
    ``budget_s`` (seconds for all of them, judged by the first steady run, within
    ``[min_runs, max_runs]``): short renders get more runs, whose median is then as
    stable as that of a few long ones.

    Returns the image of the last run and a dict: ``first_wall_s``, ``compile_s``
    (time spent compiling kernels in the first render), ``kernels_compiled`` and
    ``kernels_from_disk`` (of the first render), ``wall_s`` and ``exec_s`` (medians over
    the steady-state runs, seconds), ``wall_min_s``, ``wall_runs_s``, ``runs``,
    ``samples`` and ``samples_per_s`` (camera samples per second of steady-state wall
    time), and ``kernels_compiled_steady`` (must be 0: a steady render compiles nothing).
    """
    _, first = time_frame(scene, seed0, spp, integrator)
    walls, execs, compiled = [], [], 0
    image = None
    i = 0
    while True:
        image, r = time_frame(scene, seed0 + 1 + i, spp, integrator)
        walls.append(r["wall_s"])
        execs.append(r["exec_s"])
        compiled += r["kernels_compiled"]
        i += 1
        if runs is None and i == 1:
            runs = int(min(max(budget_s / max(walls[0], 1e-9), min_runs), max_runs))
        if i >= runs:
            break
    wall = statistics.median(walls)
    samples = samples_of(scene, image, spp)
    return image, {
        "first_wall_s": first["wall_s"],
        "compile_s": first["compile_s"],
        "kernels_compiled": first["kernels_compiled"],
        "kernels_from_disk": first["kernels_from_disk"],
        "wall_s": wall,
        "exec_s": statistics.median(execs),
        "wall_min_s": min(walls),
        "wall_runs_s": walls,
        "runs": len(walls),
        "samples": samples,
        "samples_per_s": samples / wall,
        "kernels_compiled_steady": compiled,
    }
