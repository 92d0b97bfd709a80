"""The sparse sweep at both SIMD widths, unshaded and shaded (issue 13's interactive
goal: at most 25 ms unshaded and 50 ms shaded per 512² frame on every threshold, on 2
cores at width 8).

    python benchmarks/peer/sparse_widths.py [--res 512] [--out docs/benchmarks]

The scene is ``peer_compare.sparse_scene`` (the CT-like 256³ volume, 95 % of its voxels
0, opacity zero below a threshold, half-voxel steps, skipping on); shaded adds
Blinn–Phong with central differences and a headlight. Each width runs in a fresh
process (a process compiles for one target: :mod:`benchmarks.common.width`); frames
are medians of steady-state renders after small camera moves of the seed (the
best of them beside it, as the cores are shared). Writes ``sparse_widths.json`` and
the fragment ``41-sparse-widths.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

THRESHOLDS = (0.2, 0.3, 0.4, 0.5, 0.7, 0.85)
GOAL_MS = {"unshaded": 25.0, "shaded": 50.0}


def sweep(res: int) -> dict:
    """This process's sweep: per threshold, the unshaded and shaded frame, with the
    bricks :func:`mitvol.skipping.choose_brick_size` chooses and (``coarse``) with
    8³ bricks only, one after the other."""
    import mitvol.skipping as skipping
    from benchmarks.common.timing import time_render
    from benchmarks.peer.peer_compare import sparse_scene
    from mitvol.volumes.procedural import ct_like

    data = ct_like(256)
    rows = []
    for threshold in THRESHOLDS:
        row = {"threshold": threshold}
        for case in ("unshaded", "shaded"):
            for key, share in ((case, skipping.FINE_OCCUPANCY), (f"{case}_coarse", 0.0)):
                chosen, skipping.FINE_OCCUPANCY = skipping.FINE_OCCUPANCY, share    # 0: never the finer bricks
                try:
                    scene = sparse_scene(data, res, threshold, shaded=case == "shaded")
                    _, t = time_render(scene, runs=None, budget_s=1.5, min_runs=5)
                finally:
                    skipping.FINE_OCCUPANCY = chosen
                row[key] = {"wall_s": t["wall_s"], "wall_min_s": t["wall_min_s"], "runs": t["runs"],
                            "kernels_compiled_steady": t["kernels_compiled_steady"]}
                if key == case:
                    bricks = scene.integrator()._volumes[0].bricks
                    row["occupied_fraction"] = bricks.fraction if bricks else 1.0
                    row["brick"] = bricks.brick if bricks else None
        rows.append(row)
    return {"rows": rows}


def at_width(width: str, res: int) -> dict:
    """:func:`sweep` in a fresh process whose kernels are ``width`` lanes wide."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rows.json"
        subprocess.run([sys.executable, __file__, "--child", width, "--res", str(res), "--json", str(path)],
                       check=True)
        return json.loads(path.read_text())


def fragment(results: dict) -> str:
    from benchmarks.common import machine
    lines = ["## The sparse sweep at both widths, unshaded and shaded", "", machine.markdown(results["machine"]), "",
             f"The sparse sweep's scene (the CT-like 256³ volume, 95 % of its voxels 0, opacity zero below the "
             f"threshold, {results['res']}², half-voxel steps, skipping on); shaded: Blinn–Phong, central "
             "differences, a headlight. Width 8 is forced on the same CPU (`benchmarks/common/width.py`), standing "
             "in for an AVX2 CPU. Median frame of steady-state renders (best in brackets); the goal (issue 13): "
             f"≤ {GOAL_MS['unshaded']:.0f} ms unshaded and ≤ {GOAL_MS['shaded']:.0f} ms shaded at width 8.", "",
             "The last two columns are the same frames with 8³ bricks only (the bricks before finer ones were "
             "chosen for sparse volumes), measured right after.", "",
             "| opacity zero below | bricks | occupied bricks | lanes | unshaded | shaded | unshaded, 8³ bricks | "
             "shaded, 8³ bricks |", "|---|---|---|---|---|---|---|---|"]
    widths = results["widths"]
    for i, threshold in enumerate(THRESHOLDS):
        for lanes, res in widths.items():
            r = res["rows"][i]
            cells = []
            for case in ("unshaded", "shaded"):
                ms, best = r[case]["wall_s"] * 1e3, r[case]["wall_min_s"] * 1e3
                mark = " ✗" if lanes == "8" and ms > GOAL_MS[case] else ""
                cells.append(f"{ms:.0f} ms ({best:.0f}){mark}")
            for case in ("unshaded_coarse", "shaded_coarse"):
                cells.append(f"{r[case]['wall_s'] * 1e3:.0f} ms ({r[case]['wall_min_s'] * 1e3:.0f})" if case in r else "–")
            brick = f"{r['brick']}³" if r.get("brick") else "–"
            lines.append(f"| {threshold:.2f} | {brick} | {r['occupied_fraction'] * 100:.1f} % | {res['lanes']} | "
                         f"{cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} |")
    met = {case: sum(r[case]["wall_s"] * 1e3 <= GOAL_MS[case] for r in widths["8"]["rows"])
           for case in ("unshaded", "shaded")} if "8" in widths else {}
    if met:
        lines += ["", f"At width 8 the goal is met on {met['unshaded']} of {len(THRESHOLDS)} thresholds unshaded "
                      f"and {met['shaded']} of {len(THRESHOLDS)} shaded (✗: missed)."]
    return "\n".join(lines + [""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"))
    ap.add_argument("--child", help=argparse.SUPPRESS)          # native or 8: this process's width
    ap.add_argument("--json", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (registers the plugins)
    from benchmarks.common.width import force_vector_width, vector_width

    if args.child:
        lanes = vector_width() if args.child == "native" else force_vector_width(int(args.child))
        Path(args.json).write_text(json.dumps({"lanes": lanes, **sweep(args.res)}))
        return 0
    from benchmarks.common import machine
    results = {"machine": machine.describe(), "res": args.res, "widths": {}}
    for width in ("native", "8"):
        res = at_width(width, args.res)
        results["widths"][str(res["lanes"]) if width == "8" else "native"] = res
    if results["widths"]["native"]["lanes"] == 8:           # an AVX2 machine: its native width is 8
        results["widths"] = {"8": results["widths"]["native"]}
    from benchmarks.common.report import write_fragment
    write_fragment(args.out, "sparse_widths.json", "41-sparse-widths.md", results, fragment)
    return 0


if __name__ == "__main__":
    sys.exit(main())
