"""One grid resolution, in a process of its own: time and peak memory of ``raymarch``
on the Marschner–Lobb scene at ``n³`` voxels.

Run by :mod:`scaling` as ``python benchmarks/accuracy/grid_probe.py N WIDTH FIXED_STEP``
and prints one JSON line. A fresh process per resolution makes the peak resident size
this resolution's alone: after the imports (whose transient peak, LLVM's start-up
among it, is not the volume's) the kernel's high-water mark is reset (``5`` written
to ``/proc/self/clear_refs``), and ``VmHWM`` then measures from the resident size at
that moment (``baseline_mib``). ``ru_maxrss`` would not do: Linux carries it over
from the parent across ``fork``, so a child of a big benchmark process starts with
the parent's peak. It is the fallback where ``/proc`` is missing (not Linux). The
volume comes from :func:`mitvol.volumes.procedural.marschner_lobb`, which generates
it slice by slice straight into float32, so that the peak is the renderer's, not the
generator's float64 temporaries. The process also times the 64³ scene (after the
memory is read, so it does not count): time ratios against it are free of the load
that other processes put on the machine at the moment this one runs.
"""

from __future__ import annotations

import json
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _status_mib(field: str) -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def reset_peak() -> bool:
    """Resets the resident high-water mark to the current resident size (Linux ≥ 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_mib() -> float:
    """Peak resident size: since the last :func:`reset_peak`, else since the start."""
    hwm = _status_mib("VmHWM")
    return hwm if hwm is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mib() -> float | None:
    return _status_mib("VmRSS")


def main(n: int, width: int, fixed_step: float) -> dict:
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (registers the plugins)

    from mitvol.volumes import procedural

    from benchmarks.accuracy import scenes
    from benchmarks.accuracy.sweeps import CENTRE_SAMPLER
    from benchmarks.common.timing import time_render

    import gc
    gc.collect()
    out = {"n": n, "width": width, "fixed_step": fixed_step, "import_peak_mib": peak_mib(),
           "peak_reset": reset_peak(), "baseline_mib": rss_mib() or peak_mib()}
    t0 = time.perf_counter()
    data = procedural.marschner_lobb(n)
    out["generate_s"] = time.perf_counter() - t0
    out["data_mib"] = data.nbytes / 2**20
    out["after_data_mib"] = peak_mib()

    tiny = scenes.make("marschner_lobb", 8)
    scene = replace(tiny, medium=replace(tiny.medium, data=data), title=f"Marschner–Lobb ({n}³)")
    t0 = time.perf_counter()
    s = scene.load({"type": "raymarch", "jitter": False, "step_size": fixed_step}, CENTRE_SAMPLER, width)
    out["load_s"] = time.perf_counter() - t0
    del data, scene
    out["after_load_mib"] = peak_mib()

    params = mi.traverse(s)
    for label, step in (("fixed", fixed_step), ("half_voxel", 1.0 / n)):    # box side 2: half a voxel = 1/n
        params["integrator.step_size"] = step
        params.update()
        _, t = time_render(s, runs=None, budget_s=1.5)
        out[f"{label}_step"] = step
        out[f"{label}"] = {k: t[k] for k in ("wall_s", "wall_min_s", "compile_s", "first_wall_s", "runs",
                                             "samples_per_s")}
    out["peak_mib"] = peak_mib()
    del s, params

    base = scenes.make("marschner_lobb", 64).load(
        {"type": "raymarch", "jitter": False, "step_size": fixed_step}, CENTRE_SAMPLER, width)
    out["baseline_64"] = {k: v for k, v in time_render(base, runs=None, budget_s=1.5)[1].items()
                          if k in ("wall_s", "wall_min_s", "runs")}
    return out


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: grid_probe.py N WIDTH FIXED_STEP")
    print(json.dumps(main(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]))))
