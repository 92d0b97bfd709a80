"""Peak memory of a gradient step against the number of steps per ray (issue 18):
``raymarch`` (radiative backpropagation: the adjoint pass replays the march, so its
memory should not grow with the steps) against ``prbvolpath``.

The scene is the density fit's (:mod:`benchmarks.inverse.density_fit`: a 16³ grid of
extinction in a cube, a constant environment) seen from one 256² view at 8 samples per
pixel. One fresh process per row: it loads the scene and renders it once (so that the
kernels exist), releases Dr.Jit's memory cache, resets the kernel's resident high-water
mark, then renders with gradients on the grid and runs ``dr.backward`` of the mean
squared error against a zero image. Reported: the resident peak above the moment of the
reset, the mean steps per ray (``raymarch``'s ``n:steps`` AOV) and the seconds of the
step.

    python benchmarks/inverse/backward_memory.py [--out docs/benchmarks]

Writes ``inverse_backward_memory.json`` and the fragment ``62-inverse-memory.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):
    sys.path.insert(0, str(ROOT))

RES, SPP = 256, 8
#: raymarch's step sizes (the cube is 2 wide: 2/16 is a voxel of the 16³ grid)
STEPS = (2 / 16 / 2, 2 / 16 / 8, 2 / 16 / 32, 2 / 16 / 128)

CHILD = """
import json, sys, time
sys.path.insert(0, {root!r})
from benchmarks.accuracy.grid_probe import peak_mib, reset_peak, rss_mib
from mitvol.llvm import select_libllvm; select_libllvm()
import drjit as dr, mitsuba as mi, numpy as np
mi.set_variant("llvm_ad_rgb")
import mitvol
from benchmarks.inverse.density_fit import KEY, scene_dict, sensors, start_grid
sensor = sensors({res})[0]
scene = mi.load_dict(scene_dict({integrator}, start_grid()))
params = mi.traverse(scene)
img = mi.render(scene, sensor=sensor, spp={spp}); dr.eval(img); dr.sync_thread()
steps = None
if {integrator}["type"] == "raymarch":
    counting = mi.load_dict({{**{integrator}, "aovs": "n:steps"}})
    steps = float(np.array(mi.render(scene, sensor=sensor, spp=1, integrator=counting))[..., -1].mean())
dr.flush_malloc_cache()
reset_peak(); base = rss_mib()
t0 = time.perf_counter()
dr.enable_grad(params[KEY]); params.update()
img = mi.render(scene, params, sensor=sensor, spp={spp}, seed=1)
dr.backward(dr.mean(dr.square(img)))
g = dr.grad(params[KEY]); dr.eval(g); dr.sync_thread()
seconds = time.perf_counter() - t0
print(json.dumps({{"peak_above_mib": peak_mib() - base, "baseline_mib": base, "mean_steps": steps,
                  "seconds": seconds, "grad_max": float(dr.max(dr.abs(g.array))[0])}}))
"""


def measure(integrator: dict) -> dict:
    code = CHILD.format(root=str(ROOT), res=RES, spp=SPP, integrator=repr(integrator))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return {"integrator": integrator, **json.loads(out.stdout.strip().splitlines()[-1])}


def fragment(results: dict) -> str:
    from benchmarks.common.machine import markdown
    rays = RES * RES * SPP
    lines = ["## Memory of a gradient step", "", markdown(results["machine"]), "",
             f"The density fit's scene (16³ grid of extinction) from one {RES}² view at {SPP} samples per pixel "
             f"({rays:,} rays): one render with gradients on the grid and `dr.backward` of its mean squared "
             "error, in a fresh process after a first render; the resident peak above the moment before it.", "",
             "| integrator | step | mean steps per ray | peak above | per ray | seconds |", "|---|---|---|---|---|---|"]
    for r in results["rows"]:
        it = r["integrator"]
        step = f"{it['step_size']:.5f}" if "step_size" in it else "–"
        steps = f"{r['mean_steps']:.0f}" if r["mean_steps"] is not None else "–"
        lines.append(f"| `{it['type']}` | {step} | {steps} | {r['peak_above_mib']:.0f} MiB | "
                     f"{r['peak_above_mib'] * 2**20 / rays:.0f} B | {r['seconds']:.2f} s |")
    return "\n".join(lines + [""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"))
    args = ap.parse_args(argv)
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from benchmarks.common.machine import describe
    rows = [measure({"type": "raymarch", "step_size": s}) for s in STEPS]
    rows.append(measure({"type": "prbvolpath"}))
    results = {"machine": describe(), "res": RES, "spp": SPP, "rows": rows}
    for r in rows:
        print(json.dumps(r))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "inverse_backward_memory.json").write_text(json.dumps(results, indent=1))
    (out / "62-inverse-memory.md").write_text(fragment(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
