"""The benchmark suite of issue 6: speed against error, ``raymarch`` vs ``volpath``.

    python benchmarks/accuracy/run.py            # full run: results, plots and docs/performance.md
    python benchmarks/accuracy/run.py --quick    # CI smoke run (< 2 minutes) into out/bench-quick
    make bench / make bench-quick                # the same, in the project's virtual environment

For every scene of :mod:`scenes` it renders the sweeps of :mod:`sweeps` (``raymarch``
over step sizes with jitter off and on, over the early-termination threshold;
``volpath`` over samples per pixel on the transmittance scenes), compares each image
with the float64 reference of :mod:`mitvol.reference` (:mod:`references`), times it
(:mod:`benchmarks.common.timing`: median of several runs after a warm-up, JIT compile time apart) and
measures how the time grows with image size, step count and grid resolution, and
the memory with grid resolution (:mod:`scaling`). Then it

* writes ``results.json`` (everything, with the machine), ``sweeps.csv``,
  ``per_ray.csv``, ``equal_error.csv`` and ``scaling_*.csv`` into ``--out``;
* checks the measured errors against the documented bounds of :mod:`checks` (never
  the times) and exits with status 1 if one fails;
* runs the report step: :mod:`speed_report` draws the plots and writes this suite's
  fragments of the report from the result file, and :mod:`benchmarks.common.report` assembles
  ``performance.md`` from all fragments.

Options: ``--scenes a,b`` (a subset; unknown names are refused), ``--parts`` (any of
``errors,scaling,compile``), ``--ref-cache DIR`` (keep reference images between runs).
A run of some parts keeps the other parts' results already in ``--out`` (with the
machine, date and command they were measured with: ``provenance``), so that the
report stays whole.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))
PARTS = ("errors", "scaling", "compile")
#: The sections of results.json each part writes.
SECTIONS = {"errors": ("scenes", "sweeps", "per_ray"), "scaling": ("scaling",), "compile": ("compile",)}


def parse_args(argv=None):
    from benchmarks.accuracy import scenes

    p = argparse.ArgumentParser(prog="benchmarks/accuracy/run.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="the CI smoke run: small images, few points (< 2 min)")
    p.add_argument("--out", type=Path, help="directory for results and plots "
                   "(default: docs/benchmarks, or out/bench-quick with --quick)")
    p.add_argument("--report", type=Path, help="the assembled report (default: docs/performance.md for "
                   "the default --out, else OUT/performance.md)")
    p.add_argument("--scenes", default=",".join(scenes.SCENES),
                   help=f"comma-separated subset of: {', '.join(scenes.SCENES)}")
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of: {', '.join(PARTS)}")
    p.add_argument("--ref-cache", type=Path, help="directory to keep reference images in between runs")
    args = p.parse_args(argv)
    try:
        args.scenes = scenes.check_names([s for s in args.scenes.split(",") if s])
    except ValueError as e:
        p.error(f"--scenes: {e}")
    args.parts = [s for s in args.parts.split(",") if s]
    bad = [s for s in args.parts if s not in PARTS]
    if bad or not args.parts:
        p.error(f"--parts: {', '.join(map(repr, bad)) or 'nothing'} is invalid: expected some of {', '.join(PARTS)}")
    if not args.scenes and "errors" in args.parts:
        p.error("--scenes: expected at least one scene")
    default_out = ROOT / ("out/bench-quick" if args.quick else "docs/benchmarks")
    args.out = (args.out or default_out).resolve()
    if args.report is None:
        args.report = ROOT / "docs/performance.md" if args.out == (ROOT / "docs/benchmarks").resolve() \
            else args.out / "performance.md"
    return args


# ------------------------------------------------------------------ measurement

def scene_meta(scene, width, centre, average) -> dict:
    import numpy as np
    res = scene.resolution
    voxel = None if res is None else float(np.min(2.0 * np.linalg.norm(scene.to_world[:3, :3], axis=0) / res))
    return {"name": scene.name, "kind": scene.kind, "title": scene.title, "width": width,
            "resolution": res, "voxel": voxel, "default_step": scene.default_step,
            "empty_at_faces": scene.empty_at_faces, "max_colour": scene.max_colour,
            "background": list(scene.background),
            "predicted_off": scene.predicted_order(False), "predicted_jitter": scene.predicted_order(True),
            "covered_pixels": int(centre.mask.sum()),
            "centre_reference_s": centre.seconds, "average_reference_s": average.seconds,
            "average_gauss_points": average.gauss_points,
            "average_quadrature_rmse": average.quadrature_rmse, "average_quadrature_max": average.quadrature_max}


def sweep_count(plan, scenes_):
    n = 0
    for s in scenes_:
        n += len(plan.step_factors) + len(plan.jitter_spp) * len(plan.jitter_step_factors) + len(plan.thresholds)
        n += len(plan.volpath_spp) if s.kind == "transmittance" else 0
    return n


def measure_errors(plan, names, ref_cache, results, tqdm):
    from benchmarks.accuracy import references, scenes, sweeps

    made = [scenes.make(n, plan.grid_override.get(n)) for n in names]
    refs = {}
    for s in tqdm(made, desc="references (float64)", unit="scene"):
        refs[s.name] = (references.centre(s, plan.width, ref_cache), references.pixel_average(s, plan.width, cache=ref_cache))
    results["scenes"] = {s.name: scene_meta(s, plan.width, *refs[s.name]) for s in made}
    rows, per_ray = [], []
    with tqdm(total=sweep_count(plan, made), desc="sweeps", unit="point") as bar:
        for s in made:
            centre, average = refs[s.name]
            h0 = s.default_step
            bar.set_postfix_str(f"{s.name}: raymarch steps")
            rows += sweeps.raymarch_steps(s, centre, plan.width, [h0 * f for f in plan.step_factors], progress=bar)
            per_ray += sweeps.jitter_per_ray(s, centre, plan.width, [h0 * f for f in plan.step_factors],
                                             plan.per_ray_seeds)
            for spp in plan.jitter_spp:
                bar.set_postfix_str(f"{s.name}: raymarch jitter {spp} spp")
                rows += sweeps.raymarch_steps(s, average, plan.width, [h0 * f for f in plan.jitter_step_factors],
                                              jitter=True, spp=spp, progress=bar)
            bar.set_postfix_str(f"{s.name}: early termination")
            rows += sweeps.raymarch_thresholds(s, centre, plan.width, h0, plan.thresholds, progress=bar)
            if s.kind == "transmittance":
                bar.set_postfix_str(f"{s.name}: volpath")
                rows += sweeps.volpath_spp(s, average, plan.width, plan.volpath_spp, progress=bar)
    results["sweeps"] = rows
    results["per_ray"] = per_ray


def measure_scaling(plan, results, tqdm):
    from benchmarks.accuracy import scaling, scenes

    ml = scenes.make(scaling.SCENE)
    steps = [ml.default_step * f for f in plan.step_count_factors]
    total = len(plan.image_widths) + len(steps) + len(plan.grid_resolutions)
    with tqdm(total=total, desc="scaling", unit="point") as bar:
        bar.set_postfix_str("image size")
        image = scaling.image_sizes(plan.image_widths, ml.default_step, bar)
        bar.set_postfix_str("steps per ray")
        step = scaling.step_counts(plan.step_count_width, steps, bar)
        bar.set_postfix_str("grid resolution (one process each)")
        grid = scaling.grid_resolutions(plan.grid_resolutions, plan.grid_width, plan.grid_fixed_step, bar)
    results["scaling"] = {"scene": scaling.SCENE, "image": image, "steps": step, "grid": grid}


def measure_compile(plan, names, results, tqdm):
    """Cold compiles: each probe runs with HOME at an empty directory (no Dr.Jit kernel cache)."""
    probes = []
    chosen = [n for n in names if plan.compile_scenes is None or n in plan.compile_scenes] or names[:1]
    for name in tqdm(chosen, desc="cold JIT compiles", unit="scene"):
        with tempfile.TemporaryDirectory(prefix="mitvol-cold-jit-") as home:
            env = dict(os.environ, HOME=home, PYTHONWARNINGS="ignore")
            run = subprocess.run([sys.executable, str(HERE / "compile_probe.py"), name, str(plan.width)],
                                 capture_output=True, text=True, env=env, timeout=600)
        if run.returncode != 0:
            raise RuntimeError(f"compile_probe.py {name} failed:\n{run.stderr[-3000:]}")
        probes.append(json.loads(run.stdout.strip().splitlines()[-1]))
    results["compile"] = probes


def carry_over(path: Path, results: dict, parts) -> None:
    """The sections of the parts not measured now, from the results already at ``path``."""
    if not path.is_file():
        return
    with open(path) as f:
        previous = json.load(f)
    for part, keys in SECTIONS.items():
        if part in parts or not all(k in previous for k in keys):
            continue
        for k in keys:
            results[k] = previous[k]
        results["provenance"][part] = previous.get("provenance", {}).get(part) or {
            "machine": previous["machine"], "command": previous.get("command"), "plan": previous["plan"]}


def sentinel(plan, results, label):
    """The same small render timed between the parts: how much the machine's load moved."""
    from benchmarks.accuracy import scenes, sweeps
    from benchmarks.common.timing import time_render

    s = scenes.make("marschner_lobb")
    scene = s.load({"type": "raymarch", "jitter": False, "step_size": s.default_step}, sweeps.CENTRE_SAMPLER,
                   plan.width)
    _, t = time_render(scene, runs=None)
    results.setdefault("sentinel", []).append({"when": label, "wall_s": t["wall_s"], "wall_min_s": t["wall_min_s"],
                                               "runs": t["runs"], "load_average": list(os.getloadavg())})


# ------------------------------------------------------------------ files

def write_csv(path: Path, rows: list[dict], columns=None):
    columns = columns or list(dict.fromkeys(k for r in rows for k in r if not isinstance(r[k], (dict, list))))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in columns})


def flatten(row: dict, prefix="") -> dict:
    out = {}
    for k, v in row.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}_"))
        elif not isinstance(v, list):
            out[f"{prefix}{k}"] = v
    return out


def write_results(out: Path, results: dict) -> list[Path]:
    from benchmarks.accuracy import summary, sweeps

    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.json"]
    with open(written[0], "w") as f:
        json.dump(results, f, indent=1, allow_nan=True)
    if "sweeps" in results:
        write_csv(out / "sweeps.csv", results["sweeps"], list(sweeps.COLUMNS))
        write_csv(out / "per_ray.csv", results["per_ray"])
        derived = results["derived"]
        write_csv(out / "equal_error.csv", summary.flat_equal_error(list(derived["equal_error"].values())))
        written += [out / "sweeps.csv", out / "per_ray.csv", out / "equal_error.csv"]
    if "scaling" in results:
        for part in ("image", "steps", "grid"):
            write_csv(out / f"scaling_{part}.csv", [flatten(r) for r in results["scaling"][part]])
            written.append(out / f"scaling_{part}.csv")
    if "compile" in results:
        write_csv(out / "compile.csv", [flatten(r) for r in results["compile"]])
        written.append(out / "compile.csv")
    return written


# ------------------------------------------------------------------ main

def main(argv=None) -> int:
    # The LLVM choice precedes the first import of drjit; the scenes need the variant.
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (registers the plugins)
    from tqdm import tqdm

    args = parse_args(argv)

    from benchmarks.accuracy import checks, speed_report, summary
    from benchmarks.accuracy import plan as plans
    from benchmarks.common import machine, report

    plan = plans.QUICK if args.quick else plans.FULL
    started = time.perf_counter()
    results = {"suite": "issue 6: speed against error", "plan": asdict(plan), "machine": machine.describe(),
               "command": " ".join(["python", "benchmarks/accuracy/run.py", *(argv if argv is not None else sys.argv[1:])]),
               "scene_names": args.scenes, "parts": args.parts}
    results["provenance"] = {part: {"machine": results["machine"], "command": results["command"],
                                    "plan": asdict(plan)} for part in args.parts}
    print(machine.markdown(results["machine"]), file=sys.stderr)

    sentinel(plan, results, "start")
    if "errors" in args.parts:
        measure_errors(plan, args.scenes, args.ref_cache, results, tqdm)
        sentinel(plan, results, "after the sweeps")
    if "scaling" in args.parts:
        measure_scaling(plan, results, tqdm)
        sentinel(plan, results, "after scaling")
    if "compile" in args.parts:
        measure_compile(plan, args.scenes or ["transmittance"], results, tqdm)
    results["duration_s"] = time.perf_counter() - started
    carry_over(args.out / "results.json", results, args.parts)

    results["derived"] = summary.derive(results)
    results["checks"] = checks.run(results)
    written = write_results(args.out, results)
    written += speed_report.build(args.out / "results.json", args.out, args.report.parent)
    written.append(report.assemble(args.out, args.report))
    results["checks"] += checks.files(written)
    write_results(args.out, results)          # again, with the file checks

    failed = [c for c in results["checks"] if not c["ok"]]
    print(checks.text(results["checks"]), file=sys.stderr)
    print(f"{plan.name} run: {results['duration_s']:.0f} s of measurement; results in {args.out}, "
          f"report {args.report}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
