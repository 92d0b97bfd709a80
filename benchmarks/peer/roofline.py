"""Where the peer frame's time goes, and the best this machine could do (issue 13).

    python benchmarks/peer/roofline.py [--out docs/benchmarks]

The work of the peer scene (:mod:`benchmarks.peer.peer`) is a count of steps (the
``n:steps`` AOV summed over the image) times what each step costs. Each part of a step
is timed on its own, in a kernel that does only that part ``K`` times for every one of
the frame's rays (one symbolic loop, as the march), less the same loop doing nothing:

* **lookup**: one trilinear lookup of the 256³ grid (Mitsuba's ``gridvolume``, the
  march's own) at points walking along the real rays;
* **gradient**: the shading gradient from the 27 voxels around the point
  (:func:`mitvol.shading.gradient.grid_gradient`);
* **lookup** and **gradient** from 16-bit packed texels (the same grid quantised, two
  voxels per 32-bit word: :mod:`mitvol.media.texels`), 4 and 18 gathers instead of 8
  and 27;
* **classify**: the peer's three-colour transfer function on a value, alpha to
  extinction included;
* **shade**: Blinn–Phong of one directional light;
* **composite**: the step's opacity, emission and transmittance
  (:func:`mitvol.compositing.step_terms`).

The sum of the parts a frame needs, times its steps over the machine's cores, is the
frame time of a march with no other cost (no loop control, empty-space leaps, masks or
divergence): the roofline. Measured beside it, the real frame, with the march's gathers
unmasked (the default, :mod:`mitvol.gathers`) and masked, alternating, and whether the
two images are bit for bit the same. Run once per SIMD
width, each in a fresh process (:mod:`benchmarks.common.width`). Writes
``roofline.json`` and the fragment ``31-roofline.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

K = 64            # repetitions of a part per ray in its kernel
RUNS = 9
ROUNDS = 5        # the parts are timed in rounds, RUNS // 3 runs each: the least of all


def _timed(fn, runs: int = RUNS // 3) -> float:
    """The least seconds of ``fn()`` (evaluated, synchronised) over ``runs`` after a
    warm-up run: the best case is what a shared machine lets through unchanged."""
    import drjit as dr
    dr.eval(fn())
    dr.sync_thread()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        dr.eval(fn())
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    return min(times)


def measure(width: str) -> dict:
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from benchmarks.common.width import force_vector_width, vector_width
    lanes = vector_width() if width == "native" else force_vector_width(int(width))

    import mitvol  # noqa: F401
    from mitvol import gathers
    from mitvol.compositing import step_terms
    from mitvol.media import EAContext
    from mitvol.media.texels import CompactTexels, choose
    from mitvol.shading.gradient import grid_gradient
    from mitvol.volumes.procedural import marschner_lobb

    from benchmarks.common import machine
    from benchmarks.common.timing import time_frame
    from benchmarks.peer.peer import RES
    from benchmarks.peer.peer_compare import shaded_peer_scene
    from benchmarks.peer.peer_mitvol import peer_scene

    data = marschner_lobb(256)
    unshaded, shaded = peer_scene(data), shaded_peer_scene(data, RES)
    frames, steps = {}, {}
    scenes = {"unshaded": unshaded, "shaded": shaded,
              "unshaded, 16-bit texels": peer_scene(data, texels="uint16"),
              "shaded, 16-bit texels": shaded_peer_scene(data, RES, texels="uint16"),
              # uint8 quads: 2 gathers a lookup (the float data quantised to 256 levels), a frame only
              "unshaded, 8-bit texels": peer_scene(data, texels="uint8")}
    import mitvol.integrators.raymarch as raymarch
    masked, identical, plain, plain_identical = {}, {}, {}, {}
    # (gathers unmasked, march pipelined): the default, masked gathers, and the plain
    # march (unshaded scenes only: the shaded march is not pipelined)
    variants = {name: [(True, True), (False, True)] + ([(True, False)] if name.startswith("unshaded") else [])
                for name in scenes}
    variants["unshaded, 8-bit texels"] = [(True, True)]

    def setting(on, pipelined):
        gathers.set_enabled(on)
        raymarch.PIPELINE = pipelined

    for name, scene in scenes.items():           # the march with its gathers masked, and not
        images = {}
        for v in variants[name]:
            setting(*v)
            images[v] = time_frame(scene)[0].numpy()
        if (False, True) in images:
            identical[name] = bool(np.array_equal(images[True, True], images[False, True], equal_nan=True))
        if (True, False) in images:
            plain_identical[name] = bool(np.array_equal(images[True, True], images[True, False], equal_nan=True))
    for i in range(RUNS):                        # frames alternate: each scene sees the same load
        for name, scene in scenes.items():
            for v in (variants[name][::-1] if i % 2 else variants[name]):
                setting(*v)
                t = time_frame(scene, seed=i)[1]["wall_s"]
                into = frames if v == (True, True) else (masked if v == (False, True) else plain)
                into[name] = min(into.get(name, float("inf")), t)
    setting(True, True)
    for name, scene in scenes.items():
        counting = mi.load_dict({"type": "raymarch", "step_size": 1 / 512, "jitter": False,
                                 "opacity_threshold": 0.99, "aovs": "n:steps"})
        img = mi.render(scene, integrator=counting)
        steps[name] = float(dr.sum(dr.ravel(img[..., -1]))[0])

    medium = unshaded.shapes()[0].interior_medium()
    volume = medium.volume
    tf = medium.transfer_function
    shading = shaded.shapes()[0].interior_medium().shading
    n = RES * RES
    it = unshaded.integrator()
    it.prepare_scene(unshaded)
    to_grid = medium.grid_frame(it._volumes[0].to_world)
    voxels = mi.traverse(volume)["data"].array
    packed = CompactTexels(voxels, medium.voxel_resolution(),
                           *choose(mi.traverse(volume)["data"].numpy()[..., 0], "uint16"))
    lights = shaded.integrator()._lights

    idx = dr.arange(mi.UInt32, n)
    # Points along rays through the volume: a diagonal walk, different per lane
    fx = mi.Float(idx % RES) / RES
    fy = mi.Float(idx // RES) / RES

    def loop(body):
        def run():
            i = mi.UInt32(0)
            acc = mi.Float(0.0)

            def cond(i, acc):
                return i < K

            def step(i, acc):
                t = mi.Float(i) * (1.0 / K)
                p = mi.Point3f(0.1 + 0.8 * fx, 0.1 + 0.8 * fy, 0.05 + 0.9 * t)
                with gathers.allowed():                    # as in the march: clamped gathers unmasked
                    return i + 1, acc + body(p, t)
            return dr.while_loop((i, acc), cond, step)[1]
        return run

    ctx = EAContext(mi.Vector3f(0.0, 0.0, 1.0), mi.Color0f(), shaded, lights, to_grid)

    def lookup(p, t):
        si = dr.zeros(mi.Interaction3f)
        si.p = p
        with gathers.unmasked(True, voxels) as mask:      # as the march looks up
            return volume.eval_1(si, mask)

    def gradient(p, t):
        return grid_gradient(voxels, medium.voxel_resolution(), to_grid, p).x

    def lookup16(p, t):
        return packed.lookup(to_grid, p)

    def gradient16(p, t):
        return packed.gradient(to_grid, p).x

    def classify(p, t):
        u = dr.fma(fx, 0.5, t * 0.5)
        return tf.eval_extinction(u) + tf.eval_colour(u).x

    def shade(p, t):
        n_ = dr.normalize(mi.Vector3f(fx - 0.5, fy - 0.5, t + 0.1))
        return shading.shade(mi.Color3f(0.5, 0.6, 0.7), -n_ * 3.0, p, ctx, True).x

    def composite(p, t):
        emitted, tr = step_terms(mi.Float(1.0) - t * 0.5, t + fx, mi.Color3f(fy, 0.5, t), 1 / 512)
        return emitted.x + tr

    kernels = {"nothing": loop(lambda p, t: p.x + t)}
    for name, body in (("lookup", lookup), ("gradient", gradient), ("lookup16", lookup16),
                       ("gradient16", gradient16), ("classify", classify), ("shade", shade),
                       ("composite", composite)):
        kernels[name] = loop(body)
    best = {}
    for _ in range(ROUNDS):                      # rounds over all parts: each sees the same load
        for name, run in kernels.items():
            best[name] = min(best.get(name, float("inf")), _timed(run))
    nothing = best.pop("nothing")
    parts = {name: max(t - nothing, 0.0) / (n * K) for name, t in best.items()}   # per sample, all cores
    cores = os.cpu_count() or 1
    need = {"unshaded": ("lookup", "classify", "composite"),
            "shaded": ("lookup", "classify", "gradient", "shade", "composite"),
            "unshaded, 16-bit texels": ("lookup16", "classify", "composite"),
            "shaded, 16-bit texels": ("lookup16", "classify", "gradient16", "shade", "composite")}
    rows = {}
    for name in need:
        per_step = sum(parts[p] for p in need[name])
        rows[name] = {"steps": steps[name], "frame_s": frames[name], "roofline_s": steps[name] * per_step,
                      "per_step_ns": frames[name] / steps[name] * 1e9, "parts_ns": per_step * 1e9,
                      "masked_frame_s": masked[name], "identical": identical[name]}
        if name in plain:
            rows[name].update(plain_frame_s=plain[name], plain_identical=plain_identical[name])
    return {"machine": machine.describe(), "lanes": lanes, "cores": cores, "loop_s": nothing / (n * K),
            "parts_s": parts, "rows": rows, "frames_s": frames}


def fragment(results: list[dict]) -> str:
    from benchmarks.common.machine import markdown
    lines = ["## The limit: a roofline of the peer frame", "", markdown(results[0]["machine"]), "",
             "Each part of a march step timed alone (a kernel doing only that part 64 times for every ray of "
             "the 512² frame, less the same loop doing nothing; the best of 15 runs in 5 rounds over all "
             "parts, frames the best of 9 alternating between the scenes, as the machine is shared), in nanoseconds per sample of the whole "
             "machine (2 cores: a core takes twice as long). The roofline is the frame's steps (the "
             "`n:steps` AOV summed) times the parts it needs: the frame time of a march with no loop control, "
             "empty-space leaps, masks or divergence. Width 8 is forced on the same CPU "
             "(`benchmarks/common/width.py`), standing in for an AVX2 CPU.", "",
             "| lanes | lookup | gradient (27 voxels) | lookup, 16-bit texels | gradient, 16-bit texels | "
             "classify | shade | composite | empty loop |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        p = r["parts_s"]
        lines.append(f"| {r['lanes']} | " + " | ".join(f"{p[k] * 1e9:.2f} ns" for k in
                                                       ("lookup", "gradient", "lookup16", "gradient16", "classify",
                                                        "shade", "composite"))
                     + f" | {r['loop_s'] * 1e9:.2f} ns |")
    lines += ["", "| lanes | frame | steps | measured | per step | roofline | measured / roofline |",
              "|---|---|---|---|---|---|---|"]
    for r in results:
        for name, row in r["rows"].items():
            lines.append(f"| {r['lanes']} | {name} | {row['steps'] / 1e6:.1f} M | {row['frame_s'] * 1e3:.0f} ms | "
                         f"{row['per_step_ns']:.2f} ns | {row['roofline_s'] * 1e3:.0f} ms | "
                         f"{row['frame_s'] / row['roofline_s']:.2f}× |")
    wide = max(results, key=lambda r: r["lanes"])["rows"]
    lines += ["", f"**Reading it.** At {max(r['lanes'] for r in results)} lanes the unshaded march runs at "
              f"{wide['unshaded']['frame_s'] / wide['unshaded']['roofline_s']:.1f}× the sum of its parts and "
              f"the shaded one at {wide['shaded']['frame_s'] / wide['shaded']['roofline_s']:.1f}× "
              "(the roofline counts shading on every step; the march shades only where "
              "σ > 0). At 8 lanes an iteration of the march cost about what it costs at 16 before its gathers "
              "went unmasked (one core: about 163 ns against 147 ns, measured on the march kernel's own time), "
              "so a step cost twice as much. "
              "The cause, in the compiled code: for the 8-lane AVX2 target (`haswell`; LLVM gives `broadwell`, "
              "`znver2` and `znver3` the same treatment) LLVM turns every masked gather into per-lane branches "
              "and loads, as its cost model rates those CPUs' gather instructions slow: with masked gathers the "
              "unshaded loop is 1128 instructions with 125 conditional branches at 8 lanes against 450 with 3 at "
              "16 (shaded: 3576 and 499 against 1043 and 4; LLVM 19's `opt -O3` and `llc` on the march kernel's "
              "IR, the blocks of the march loop). Compiled for `skylake` or `alderlake` the same IR keeps real "
              "gathers (about 550 instructions, 4 branches); adding `+fast-gather` to the forced target, a "
              "diagnostic only, made the 8-lane frames 11 % (unshaded) and 25 % (shaded) faster. Register spills "
              "(36 per iteration at 8 lanes, 5 at 16) are a small effect; checking the brick only on entering a "
              "new one, dropping the symbolic branch, fused multiply-adds and planning the next step ahead were "
              "tried and gave 0-4 %. So the forced width-8 figures stand for an AMD Zen 2/3 or an older Intel "
              "AVX2 CPU, not for an Intel AVX2 CPU from Skylake on. Tried for the lookup alone (best of 15, same "
              "process): Dr.Jit's packet gathers of aligned voxel pairs, which compile without branches at 8 "
              "lanes, are slower (2.34 against 1.54 ns at 16 lanes, 5.53 against 3.07 at 8); a trilinear lookup "
              "written from the grid's frame (as the 27-voxel gradient) is 13-14 % faster than Mitsuba's at both "
              "widths, about 4 % of a frame.", ""]
    lines += [unmasked_reading(results), ""]
    lines += [packed_reading(results), ""]
    lines += [pipelined_reading(results), ""]
    return "\n".join(lines + [""])


def unmasked_reading(results: list[dict]) -> str:
    """What gathering without the loop's mask (mitvol.gathers) changes, from the measured rows."""
    def change(row):
        g = (1.0 - row["frame_s"] / row["masked_frame_s"]) * 100
        return (f"{row['masked_frame_s'] * 1e3:.0f} → {row['frame_s'] * 1e3:.0f} ms "
                f"({abs(g):.0f} % {'faster' if g >= 0 else 'slower'})")

    frames = "; ".join(f"{r['lanes']} lanes: " + ", ".join(f"{name} {change(row)}" for name, row in r["rows"].items())
                       for r in results)
    same = all(row["identical"] for r in results for row in r["rows"].values())
    return ("**Gathers without the loop's mask.** Dr.Jit gives every gather in a symbolic loop the loop's active "
            "mask. Where every index is clamped as an integer into its array (the packed texels, the 27-voxel "
            "gradient, the brick distances, the clamped `Texture3f` lookup of `gridvolume`), the march pushes a "
            "literal true mask around its gathers (`mitvol/gathers.py`): they read for inactive lanes too, in "
            "bounds whatever those lanes hold, and LLVM loads them without branches. At 8 lanes the unshaded "
            "loop drops from 1128 instructions with 125 conditional branches to 766 with 3 (shaded: 3576 and 499 "
            "to 2090 and 4; 16-bit texels: 839 and 72 to 651 and 3 unshaded, 2669 and 318 to 1715 and 4 shaded); "
            "at 16 lanes, where the gathers stay gathers, the count hardly moves (450 to 446 unshaded). Frames, "
            "masked → unmasked, the best of 9 alternating in one process: "
            f"{frames}. The images are {'bit for bit the same in every row' if same else 'NOT the same in some rows'}"
            ". Much of what is left at 8 lanes is the scalarized loads themselves: about 28 instructions per "
            "8-lane gather (addresses extracted lane by lane, 8 loads and inserts), a third of the unshaded loop.")


def packed_reading(results: list[dict]) -> str:
    """What the 16-bit packed texels change, from the measured rows."""
    def ns(r, k):
        return r["parts_s"][k] * 1e9

    def ms(r, k):
        return r["rows"][k]["frame_s"] * 1e3

    def gain(r, k):
        g = (1.0 - r["rows"][f"{k}, 16-bit texels"]["frame_s"] / r["rows"][k]["frame_s"]) * 100
        return f"{abs(g):.0f} % {'faster' if g >= 0 else 'slower'}"

    parts = "; ".join(f"{r['lanes']} lanes: lookup {ns(r, 'lookup'):.2f} → {ns(r, 'lookup16'):.2f} ns, gradient "
                      f"{ns(r, 'gradient'):.2f} → {ns(r, 'gradient16'):.2f} ns, frames {ms(r, 'unshaded'):.0f} → "
                      f"{ms(r, 'unshaded, 16-bit texels'):.0f} ms unshaded ({gain(r, 'unshaded')}) and "
                      f"{ms(r, 'shaded'):.0f} → {ms(r, 'shaded, 16-bit texels'):.0f} ms shaded "
                      f"({gain(r, 'shaded')})" for r in results)
    narrow = min(results, key=lambda r: r["lanes"])["rows"]["unshaded, 16-bit texels"]
    quads = "; ".join(f"{r['lanes']} lanes: {ms(r, 'unshaded'):.0f}, {ms(r, 'unshaded, 16-bit texels'):.0f} and "
                      f"{r['frames_s']['unshaded, 8-bit texels'] * 1e3:.0f} ms" for r in results
                      if "unshaded, 8-bit texels" in r.get("frames_s", {}))
    changes = ", ".join(
        f"{(r['frames_s']['unshaded, 8-bit texels'] / r['frames_s']['unshaded, 16-bit texels'] - 1) * 100:+.0f} % "
        f"at {r['lanes']}" for r in results if "unshaded, 8-bit texels" in r.get("frames_s", {}))
    quads = (f" The unshaded frame with 8, 4 and 2 gathers a lookup (float32, 16-bit and 8-bit texels, the last "
             f"quantised to 256 levels), same runs: {quads}: halving the gathers again changes the frame by "
             f"{changes} lanes, so the gathers' count no longer sets the 8-lane step.") if quads else ""
    return ("**Fewer gathers: packed texels.** With `texels = \"uint16\"` (`mitvol/media/texels.py`) a lookup "
            "reads 4 words of two 16-bit voxels instead of 8 floats and the gradient 18 instead of 27 (the float "
            "data quantised to 65536 levels; uint8 quads, exact for 8-bit data, read 2 and 12). Float `min` and "
            "`max` are kept out of it (cell indices are clamped as integers): LLVM expands each float one into "
            f"several instructions on AVX2. Measured in the same runs: {parts}. The unshaded march at "
            f"{min(r['lanes'] for r in results)} lanes still runs at {narrow['frame_s'] / narrow['roofline_s']:.1f}× "
            "the sum of its parts: fewer instructions did not make it faster, as the step is bound by the "
            "latency of its chain of dependent operations, not by how many there are (next paragraph)." + quads)


def pipelined_reading(results: list[dict]) -> str:
    """What the software-pipelined march changes, from the measured rows."""
    def change(row):
        g = (1.0 - row["frame_s"] / row["plain_frame_s"]) * 100
        return (f"{row['plain_frame_s'] * 1e3:.0f} → {row['frame_s'] * 1e3:.0f} ms "
                f"({abs(g):.0f} % {'faster' if g >= 0 else 'slower'})")

    frames = "; ".join(f"{r['lanes']} lanes: " + ", ".join(f"{name} {change(row)}" for name, row in r["rows"].items()
                                                           if "plain_frame_s" in row) for r in results)
    same = all(row.get("plain_identical", True) for r in results for row in r["rows"].values())
    return ("**A pipelined march.** A step is one chain of dependent operations: its position, the cell's "
            "index (two integer multiplies), the gathers, the interpolation, the transfer function, the "
            "logarithm of the alpha-to-extinction conversion, then the step's exponential and series and the "
            "composite. An iteration of the 8-lane loop is about 900 micro-operations, more than the core's "
            "out-of-order window, so consecutive iterations barely overlap and the chain's latency is paid in "
            "full at each step: LLVM's `llvm-mca` (Rocket Lake model) puts one iteration's chain at about 480 "
            "cycles against 163 for its issue throughput, and dropping the logarithm alone (a diagnostic, not "
            "the same image) made the 8-lane frame 9 % faster, though it is 3 % of the instructions. So the "
            "unshaded march of one post-classified volume is software-pipelined "
            "(`RayMarchIntegrator.march_pipelined`, the medium's `ea_value` and `eval_ea_from`): each "
            "iteration plans the next step and reads its value while it classifies and composites the step "
            "whose value the iteration before read, two independent chains side by side; the arithmetic of "
            "every step is the same, so the image is too. Frames, plain → pipelined march, the best of 9 "
            f"alternating in one process: {frames}. The images are "
            f"{'bit for bit the same in every row' if same else 'NOT the same in some rows'}. The shaded march "
            "keeps the plain loop: pipelined it was 1-4 % slower at 8 lanes (at 16, 6 % faster with float "
            "texels and 1 % slower with 16-bit ones). The first step is planned and read before the "
            "loop (without that, an iteration more per ray made the sparse scenes up to 18 % slower). What is "
            "left costs where runs of sampled steps are short: the march reads one value past the ray's end, "
            "and a packet enters the sampling block in the iteration after its last sample too; on the sparse "
            "sweep's scene (41-sparse-widths, thresholds 0.2, 0.5, 0.7, 0.85, unshaded) it was 3-5 % slower "
            "than the plain march at 8 lanes and 2-7 % faster at 16 (best of 7 alternating in one process). "
            "Also tried: the value's read and the classification in two symbolic branches of their own instead "
            "of one (4-8 % slower than one at 8 lanes, dense and sparse). Tried and dropped (8 lanes, `haswell`, the "
            "unshaded frame, alternating in one process): two steps per loop iteration, the second masked by "
            "the first (11 % slower, also with both steps' lookups traced before their classifications); "
            "carrying the classified sample instead of the value (2-5 % slower); gathering the voxel one step "
            "ahead as a prefetch (9-13 % slower); packets of 4×2 or 8×2 pixels in tiles instead of rows "
            "(at most 4 %; the 8-lane packets' loop runs 92 % full in rows already); bricks of 4³ or 16³ "
            "voxels for the leap instead of 8³ (9 % fewer or 16 % more steps, within 5 % either way; on the "
            "sparse sweep 4³ bricks are 20-30 % faster, so sparse volumes take them: 41-sparse-widths); the "
            "march compiled 16 lanes wide for `haswell`, two AVX2 registers per value (Dr.Jit emits AVX-512 "
            "`rsqrt` and `fpclass` intrinsics at width 16, which LLVM cannot lower for AVX2, so the camera rays "
            "were evaluated apart and those two replaced): 3-6 % faster unshaded, 1 % faster to 15 % slower "
            "shaded (a simplified march, 8 gathers, a transfer function, a logarithm and an exponential per "
            "step, was 20 % faster at width 16 than at 8; the real one, with more live values, gains less); the value "
            "and its central differences in one 64-bit word per voxel (8 gathers for a shaded sample instead "
            "of 8 + 27): shaded 175 ms against 206 (float texels) and 193 (16-bit), unshaded 119 against 105, "
            "at 16 lanes shaded 100 against 95 (16-bit): twice the bytes per voxel miss the caches more; "
            "`select` in place of `minimum`/`maximum` in the step's plan (2 %); classifying and compositing "
            "in a branch of its own that packets whose samples all have opacity 0 pass by (2-4 %, the same "
            "image); reading a sample's brick only once it leaves the occupied brick read last (the step keeps "
            "where the ray leaves that brick; a symbolic branch that packets inside their bricks pass by, the "
            "same image): 10-12 % slower on the peer frame and up to 7 % on the sparse one, though without any "
            "brick read (skipping off) an iteration costs 15-21 % less; leaping also over the samples that a "
            "bound on the field's slope proves transparent (of the peer frame's 38.1 samples a ray, 16.6 have "
            "opacity 0; a value v below the transfer function's first non-zero point p stays below it for "
            "(p - v)/G along the ray, G the interpolated field's largest slope there): with the whole grid's "
            "slope per axis 12.8 % fewer packet iterations and 4-6 % faster at 8 lanes, 4 % at 16, as the next "
            "step's plan then waits for the value read the step before, and nothing leapt on the CT-like scan "
            "(its slope reaches 0.9 a voxel); with each brick's slope 17.7 % fewer iterations and 10 % slower "
            "(three more reads a step); bricks of 2³ voxels for the sparse sweep (their footprint is 4³ voxels: "
            "6.0 % occupied against 6.7 % for 4³ ones at threshold 0.2, where 2.7 of the 8.1 samples a ray are "
            "not transparent; frames within the noise). On a "
            "grid that fits the caches (64³, the same frame and steps, skipping off) a step is 20 % cheaper at "
            "8 lanes and 32 % at 16 than on the 256³ grid: memory is a part of the chain, not the limit. "
            "What the gathers alone cost at 8 lanes is in 33-avx2-codegen: the same IR with hardware gathers "
            "(`haswell+fast-gather`) ran the unshaded peer frame 14-28 % faster and the shaded one 20-25 % (two runs).")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"))
    ap.add_argument("--width", help=argparse.SUPPRESS)                    # the child's width
    ap.add_argument("--json", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.width:
        Path(args.json).write_text(json.dumps(measure(args.width)))
        return 0
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for width in ("native", "8"):
            path = os.path.join(tmp, f"{width}.json")
            subprocess.run([sys.executable, __file__, "--width", width, "--json", path], check=True)
            results.append(json.loads(Path(path).read_text()))
            if results[-1]["lanes"] == 8:
                break                                  # an 8-wide CPU: one run is both
    from benchmarks.common.report import write_fragment
    write_fragment(args.out, "roofline.json", "31-roofline.md", results, fragment)
    return 0


if __name__ == "__main__":
    sys.exit(main())
