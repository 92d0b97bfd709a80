"""Cold JIT compile times: the first render of each configuration with an empty
Dr.Jit kernel cache, in a process of its own.

Dr.Jit keeps compiled kernels in ``$HOME/.drjit``; a process started with ``HOME``
pointing at an empty directory compiles everything from scratch, as on a fresh
machine. Run by :mod:`run` as ``python benchmarks/accuracy/compile_probe.py SCENE WIDTH`` with
that environment; prints one JSON line: per configuration the compile time, the
kernels compiled and the first render's wall time, then the same configuration's
second first render in a new scene object (same process: kernels come from memory).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def main(name: str, width: int) -> dict:
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (registers the plugins)

    from benchmarks.accuracy import scenes
    from benchmarks.accuracy.sweeps import CENTRE_SAMPLER, VOLPATH
    from benchmarks.common.timing import time_frame

    scene = scenes.make(name)
    configs = {
        "raymarch": ({"type": "raymarch", "jitter": False, "step_size": scene.default_step}, CENTRE_SAMPLER),
        "raymarch_jitter": ({"type": "raymarch", "jitter": True, "step_size": scene.default_step},
                            {"type": "stratified", "sample_count": 4}),
    }
    if scene.kind == "transmittance":
        configs["volpath"] = (VOLPATH, {"type": "stratified", "sample_count": 4})
    out = {"scene": name, "width": width}
    for label, (integrator, sampler) in configs.items():
        _, cold = time_frame(scene.load(integrator, sampler, width), 0)
        _, again = time_frame(scene.load(integrator, sampler, width), 1)
        out[label] = {"cold_compile_s": cold["compile_s"], "cold_first_wall_s": cold["wall_s"],
                      "kernels_compiled": cold["kernels_compiled"], "kernels_from_disk": cold["kernels_from_disk"],
                      "reload_compile_s": again["compile_s"], "reload_wall_s": again["wall_s"]}
    return out


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: compile_probe.py SCENE WIDTH")
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]))))
