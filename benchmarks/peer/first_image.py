"""Time to the first image and peak memory of a large scan, mitvol against VTK
(issue 13): a uint8 Marschner–Lobb volume of ``n³`` voxels in a ``.npy`` file, shaded,
rendered at 512².

    python benchmarks/peer/first_image.py [--sizes 512,1024] [--out docs/benchmarks]

Each measurement is a fresh process, so that its peak resident memory is its own:

* **mitvol**: ``mi.load_file`` of a scene that names the file (a ``volumebox`` with a
  ``classified`` medium, Blinn–Phong, the peer's transfer function and a headlight),
  then the first frame and a second one. The first frame's time is split into what
  Dr.Jit compiled (its kernel history) and the rest (set-up: brick ranges, placement
  checks, classification; the march). Run twice: with an empty kernel cache
  (``DRJIT_CACHE_DIR`` a fresh folder), then with the cache the first run left.
* **VTK**: ``np.load`` of the same file (memory-mapped), then
  ``vtkFixedPointVolumeRayCastMapper``'s first frame (it computes its encoded normals
  there) and a second one.

Peak memory is ``VmHWM`` after the imports' high-water mark is reset (``/proc/self/
clear_refs``), reported above that baseline and per voxel. Writes ``first_image.json``
and the fragment ``32-first-image.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks.peer.peer import AMBIENT, COLOURS, DIFFUSE, EYE, FOV, OPACITY, SHININESS, SPECULAR  # noqa: E402

RES = 512

SCENE = """<scene version="3.0.0">
    <integrator type="raymarch"><boolean name="jitter" value="false"/>
        <float name="step_size" value="{step}"/>
        <float name="opacity_threshold" value="0.99"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="{fov}"/>
        <transform name="to_world"><lookat origin="{eye}" target="0.5, 0.5, 0.5" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{res}"/><integer name="height" value="{res}"/>
            <rfilter type="box"/></film>
    </sensor>
    <shape type="volumebox">
        <string name="filename" value="{path}"/>
        <float name="spacing" value="{spacing}"/><string name="anchor" value="corner"/>
        <medium type="classified" name="interior">
            <volume type="datavolume" name="volume">
                <string name="filename" value="{path}"/>
                <float name="spacing" value="{spacing}"/><string name="anchor" value="corner"/>
            </volume>
            <texture type="threecolour" name="transfer_function">
                <rgb name="low" value="{low}"/><rgb name="mid" value="{mid}"/><rgb name="high" value="{high}"/>
                <float name="mid_position" value="{mid_position}"/>
                <string name="opacity" value="{opacity}"/>
                <string name="opacity_unit" value="alpha"/>
                <float name="unit_distance" value="{spacing}"/>
            </texture>
            <float name="range_min" value="0"/><float name="range_max" value="255"/>
            <texture type="blinn_phong" name="shading">
                <float name="k_a" value="{k_a}"/><float name="k_d" value="{k_d}"/>
                <float name="k_s" value="{k_s}"/><float name="shininess" value="{shininess}"/>
            </texture>
        </medium>
    </shape>
    <emitter type="directional"><vector name="direction" value="{light}"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
</scene>
"""

# One process's measurement: prints a JSON line.
MITVOL = """
import json, sys, time
sys.path.insert(0, {root!r})
from benchmarks.accuracy.grid_probe import peak_mib, reset_peak, rss_mib
from mitvol.llvm import select_libllvm; select_libllvm()
import drjit as dr, mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import mitvol
reset_peak(); base = rss_mib()
t0 = time.perf_counter()
scene = mi.load_file({scene!r})
t1 = time.perf_counter()
scene.integrator().prepare_scene(scene)  # set-up apart: brick ranges, placement checks (kept for the render)
setup_s = time.perf_counter() - t1
t1 = time.perf_counter()
with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
    img = mi.render(scene); dr.eval(img); dr.sync_thread()
    history = dr.kernel_history()
t2 = time.perf_counter()
later = []
for seed in range(1, 4):                 # the steady frame: the median of three after the first
    t = time.perf_counter()
    img = mi.render(scene, seed=seed); dr.eval(img); dr.sync_thread()
    later.append(time.perf_counter() - t)
compile_s = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in history
                if not k.get("cache_hit", True)) / 1e3
print(json.dumps({{"load_s": t1 - t0 - setup_s, "setup_s": setup_s, "first_frame_s": t2 - t1, "compile_s": compile_s, "second_frame_s": sorted(later)[1],
                  "baseline_mib": base, "peak_mib": peak_mib()}}))
"""

VTK = """
import json, sys, time
sys.path.insert(0, {root!r})
from benchmarks.accuracy.grid_probe import peak_mib, reset_peak, rss_mib
import numpy as np
import vtk
from benchmarks.peer.vtk_peer import VtkPeer
from benchmarks.peer.peer import COLOURS, OPACITY
reset_peak(); base = rss_mib()
t0 = time.perf_counter()
data = np.load({path!r}, mmap_mode="r")
n = data.shape[0]
peer = VtkPeer(data, True, {res}, colours=[(x * 255.0, c) for x, c in COLOURS],
               opacity=[(x * 255.0, a) for x, a in OPACITY], unit_distance=1.0 / n, step=0.5 / n)
t1 = time.perf_counter()                 # the constructor renders the first frame (VtkPeer.first_frame_s)
later = sorted(peer.frame() for _ in range(3))
print(json.dumps({{"load_s": t1 - t0 - peer.first_frame_s, "first_frame_s": peer.first_frame_s,
                  "second_frame_s": later[1],
                  "baseline_mib": base, "peak_mib": peak_mib()}}))
"""


def write_volume(path: Path, n: int):
    """The Marschner–Lobb signal at ``n³`` texel centres as uint8, written slice by
    slice (a 1024³ float copy would be 4 GiB in this process)."""
    from mitvol.volumes.procedural import grid, marschner_lobb_function
    x, y, z = grid(n)
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.uint8, shape=(n, n, n))
    for k in range(n):
        out[k] = np.clip(np.rint(marschner_lobb_function(x, y, z[k]) * 255.0), 0, 255).astype(np.uint8)
    out.flush()
    del out


def scene_xml(path: Path, n: int) -> str:
    c = [" ".join(f"{v:g}" for v in rgb) for _, rgb in COLOURS]
    view = np.subtract((0.5, 0.5, 0.5), EYE)
    return SCENE.format(step=0.5 / n, fov=FOV, eye=", ".join(map(str, EYE)), res=RES, path=path, spacing=1.0 / n,
                        low=c[0], mid=c[1], high=c[2], mid_position=COLOURS[1][0],
                        opacity=", ".join(f"{x:g} {a:g}" for x, a in OPACITY),
                        k_a=AMBIENT, k_d=DIFFUSE, k_s=SPECULAR, shininess=SHININESS,
                        light=", ".join(f"{v:.6f}" for v in view / np.linalg.norm(view)))


def run(code: str, env=None) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, **(env or {})))
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(n: int, tmp: Path, with_vtk: bool) -> dict:
    path = tmp / f"marschner_lobb_{n}.npy"
    write_volume(path, n)
    scene = tmp / f"first_image_{n}.xml"
    scene.write_text(scene_xml(path, n))
    cache = {"DRJIT_CACHE_DIR": str(tmp / f"kernels_{n}")}
    row = {"n": n, "data_mib": n**3 / 2**20}
    row["mitvol_cold"] = run(MITVOL.format(root=str(ROOT), scene=str(scene)), cache)
    # Fresh processes vary (most of a large load is the first touch of fresh memory):
    # the warm row is the run of median total time of three
    warm = sorted((run(MITVOL.format(root=str(ROOT), scene=str(scene)), cache) for _ in range(3)),
                  key=lambda m: m["load_s"] + m["setup_s"] + m["first_frame_s"])
    row["mitvol_warm"] = dict(warm[1], totals_s=[m["load_s"] + m["setup_s"] + m["first_frame_s"] for m in warm])
    if with_vtk:
        row["vtk"] = run(VTK.format(root=str(ROOT), path=str(path), res=RES))
    path.unlink()
    return row


def fragment(results: dict) -> str:
    from benchmarks.common import machine
    lines = ["## Time to the first image and memory of a large scan", "", machine.markdown(results["machine"]), "",
             f"A uint8 Marschner–Lobb volume of n³ voxels in a `.npy` file, shaded (Blinn–Phong, central "
             f"differences, a headlight), the peer's transfer function, {RES}², steps of half a voxel for both. One fresh process per row: mitvol from "
             "`mi.load_file` of a scene naming the file to the first frame and three more, VTK from "
             "`np.load` (memory-mapped) to its first frame and three more. Peak memory is the resident high-water mark above the "
             "process after its imports.", "",
             "Load is `mi.load_file` (the file read into the float32 grid, the medium's set-up); set-up is "
             "the integrator's `prepare_scene` (the empty-space bricks' ranges, placement checks), which the "
             "first frame would otherwise do; the first frame is then the march with what Dr.Jit compiled. "
             "The warm-cache row is the run of median total of three fresh processes (the three totals beside it).", "",
             "| n | renderer | load | set-up | first frame | of it: compiled | to the first image | later frames (median of 3) | peak above imports | bytes/voxel |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        for key, label in (("mitvol_cold", "mitvol, empty kernel cache"), ("mitvol_warm", "mitvol, warm cache"),
                           ("vtk", "VTK fixed-point")):
            if key not in r:
                continue
            m = r[key]
            above = m["peak_mib"] - m["baseline_mib"]
            compiled = f"{m['compile_s']:.2f} s" if "compile_s" in m else "–"
            setup = m.get("setup_s", 0.0)
            total = m["load_s"] + setup + m["first_frame_s"]
            setup_text = f"{setup:.2f} s" if "setup_s" in m else "–"
            totals = f" ({', '.join(f'{t:.1f}' for t in m['totals_s'])})" if "totals_s" in m else ""
            lines.append(f"| {r['n']}³ | {label} | {m['load_s']:.2f} s | {setup_text} | {m['first_frame_s']:.2f} s | "
                         f"{compiled} | {total:.2f} s{totals} | {m['second_frame_s']:.2f} s | {above:.0f} MiB | "
                         f"{above / r['data_mib']:.2f} |")
    lines += ["", "The data itself is 1 byte per voxel; mitvol reads the file straight into its float32 grid "
              "(4 bytes per voxel, the uint8 bytes widened in place) and keeps no other copy; VTK renders from "
              "the memory-mapped file, whose pages count as resident once read, plus its encoded normals.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="512,1024", help="comma-separated n of the n³ volumes")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"))
    ap.add_argument("--no-vtk", action="store_true")
    args = ap.parse_args(argv)
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from benchmarks.common import machine
    results = {"machine": machine.describe(), "rows": []}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            row = measure(n, Path(tmp), not args.no_vtk)
            results["rows"].append(row)
            print(json.dumps(row))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "first_image.json").write_text(json.dumps(results, indent=1))
    (out / "32-first-image.md").write_text(fragment(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
