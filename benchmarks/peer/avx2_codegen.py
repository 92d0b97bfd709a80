"""The peer frame at 8 lanes under LLVM's AVX2 code generations, against VTK in the same run.

    python benchmarks/peer/avx2_codegen.py [--runs 7] [--out docs/benchmarks]

Dr.Jit hands LLVM one IR for the march; LLVM's cost model for the target CPU decides
whether each gather is a ``vgatherdps`` or one scalar load per lane. It keeps the
instruction for Intel's AVX2 CPUs from Skylake on and scalarizes it for Haswell,
Broadwell and AMD's Zen 2 and Zen 3 (``znver2``/``znver3``). On one CPU this script
compiles the peer scene (unshaded, and shaded with central differences, float texels)
for each of :data:`benchmarks.common.width.AVX2_CODEGENS`, one fresh process per code
generation (a process compiles for one target), frames alternating with VTK's
fixed-point caster as in ``peer_compare.py``. The images must agree across the code
generations (the same arithmetic; only the loads differ). Writes ``avx2_codegen.json``
and the fragment ``33-avx2-codegen.md``.

What this separates: how much of the 8-lane frame is the scalarized gathers, measured on
hardware whose gathers are fast. It does not say how fast ``vgatherdps`` is on an AMD
core: none was at hand, so the scalarizing targets' rows stand for AMD's code, run on
this CPU.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

CASES = (("unshaded", False), ("shaded, central differences", True))


def child(codegen: str, runs: int, res: int, out: Path) -> dict:
    """This process: compile for ``codegen`` at 8 lanes and compare the peer frames with VTK."""
    import numpy as np

    from benchmarks.common.width import AVX2_CODEGENS, force_vector_width
    from benchmarks.peer.peer import N
    from benchmarks.peer.peer_compare import compare_with_vtk
    from mitvol.volumes.procedural import marschner_lobb

    lanes = force_vector_width(8, AVX2_CODEGENS[codegen])
    data = marschner_lobb(N)
    rows = []
    for name, shaded in CASES:
        r = compare_with_vtk(data, shaded, runs, res)
        np.save(out / f"{codegen}-{int(shaded)}.npy", r.pop("image"))
        r.pop("vtk_image")
        rows.append({"case": name, **r})
    return {"codegen": codegen, "lanes": lanes, "rows": rows}


def measure(runs: int, res: int) -> dict:
    import numpy as np

    from benchmarks.common import machine
    from benchmarks.common.width import AVX2_CODEGENS

    results = {"machine": machine.describe(), "res": res, "runs": runs, "codegens": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for codegen in AVX2_CODEGENS:
            path = tmp / "rows.json"
            subprocess.run([sys.executable, __file__, "--child", codegen, "--runs", str(runs), "--res", str(res),
                            "--json", str(path)], check=True)
            results["codegens"].append(json.loads(path.read_text()))
        first = results["codegens"][0]["codegen"]
        for cg in results["codegens"]:
            for shaded, row in enumerate(cg["rows"]):
                d = np.abs(np.load(tmp / f"{cg['codegen']}-{shaded}.npy") - np.load(tmp / f"{first}-{shaded}.npy"))
                row["vs_first_max"] = float(d.max())
    return results


def fragment(results: dict) -> str:
    from benchmarks.common import machine

    first = results["codegens"][0]["codegen"]
    lines = ["## The 8-lane frame under LLVM's AVX2 code generations", "", machine.markdown(results["machine"]), "",
             "The peer scene at 8 lanes, compiled by LLVM for each AVX2 target on this CPU "
             "(`benchmarks/peer/avx2_codegen.py`, one fresh process per target, frames alternating with VTK's "
             f"fixed-point caster, medians of {results['runs']}; the speed-up is the median of the per-frame ratios). "
             "One IR, four code generations: LLVM turns every gather into one load per lane for `haswell` and "
             "`znver2` (and `broadwell`, `znver3`), and keeps `vgatherdps` for `skylake`; `haswell+fast-gather` is "
             "`haswell` with that one tuning flag, so that the gathers alone differ. All rows run on this Intel CPU, "
             "whose gathers are fast: the `haswell` and `znver2` rows are the code an AMD Zen 2/3 CPU gets, not its "
             "speed, and how fast `vgatherdps` runs on an AMD core was not measured (no such CPU was at hand).", "",
             "| code generation | case | mitvol | VTK | speed-up | largest difference from the "
             f"`{first}` image |", "|---|---|---|---|---|---|"]
    for cg in results["codegens"]:
        for row in cg["rows"]:
            lines.append(f"| `{cg['codegen']}` | {row['case']} | {row['mitvol_s'] * 1e3:.0f} ms | "
                         f"{row['vtk_s'] * 1e3:.0f} ms | **{row['speedup']:.2f}×** | {row['vs_first_max']:.1e} |")
    return "\n".join(lines + [""])


def main(argv=None) -> int:
    from benchmarks.common import children
    return children.main(argv, __doc__, child, measure, fragment, "avx2_codegen.json", "33-avx2-codegen.md")


if __name__ == "__main__":
    sys.exit(main())
