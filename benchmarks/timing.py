"""Timing renders honestly: compilation apart from execution, medians over runs.

Every measurement brackets the work with ``dr.eval`` and ``dr.sync_thread`` and reads
Dr.Jit's kernel history, which tells apart the kernels compiled for this render
(``cache_hit`` false: codegen + LLVM backend time) from those re-used.
"""

from __future__ import annotations

import statistics
import time

import drjit as dr
import mitsuba as mi


def _timed_render(scene, seed: int, spp: int = 0, integrator=None):
    dr.kernel_history()  # clear
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        t0 = time.perf_counter()
        image = mi.render(scene, seed=seed, spp=spp, integrator=integrator)
        dr.eval(image)
        dr.sync_thread()
        wall = time.perf_counter() - t0
        history = dr.kernel_history()
    jit = [k for k in history if k["type"] == dr.KernelType.JIT]
    compiled = [k for k in jit if not k.get("cache_hit", True)]
    return image, {
        "wall_s": wall,
        "exec_s": sum(k.get("execution_time", 0.0) for k in history) * 1e-3,
        "compile_s": sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in compiled) * 1e-3,
        "kernels": len(jit),
        "kernels_compiled": len(compiled),
    }


def time_render(scene, runs: int = 5, spp: int = 0, integrator=None, seed0: int = 0) -> dict:
    """First render (with its compilation) and the median of ``runs`` steady-state ones.

    Returns the image of the last run and a dict: ``first_wall_s``, ``compile_s``
    (time spent compiling kernels in the first render), ``wall_s`` and ``exec_s``
    (medians over the steady-state runs, seconds), ``wall_runs_s``, and
    ``kernels_compiled_steady`` (must be 0: a steady render compiles nothing).
    """
    _, first = _timed_render(scene, seed0, spp, integrator)
    walls, execs, compiled = [], [], 0
    image = None
    for i in range(runs):
        image, r = _timed_render(scene, seed0 + 1 + i, spp, integrator)
        walls.append(r["wall_s"])
        execs.append(r["exec_s"])
        compiled += r["kernels_compiled"]
    return image, {
        "first_wall_s": first["wall_s"],
        "compile_s": first["compile_s"],
        "wall_s": statistics.median(walls),
        "exec_s": statistics.median(execs),
        "wall_runs_s": walls,
        "kernels_compiled_steady": compiled,
    }
