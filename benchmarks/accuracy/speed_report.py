"""The report step of this suite: from ``results.json`` to its plots and its two
fragments of ``docs/performance.md``.

    python benchmarks/accuracy/speed_report.py [RESULTS.json] [--report-dir docs]

writes next to the results file the figures and ``10-speed-vs-error.md`` and
``20-scaling.md`` (see :mod:`benchmarks.common.report` for fragments), computing every number it
states from the result file alone (:func:`summary.derive`), so the report can be
rebuilt, or restyled, without measuring again. Image links are relative to the
directory of the assembled report (``--report-dir``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

from benchmarks.accuracy import plots, summary  # noqa: E402
from benchmarks.common import machine  # noqa: E402

FRAGMENTS = ("10-speed-vs-error.md", "20-scaling.md")


# ------------------------------------------------------------------ formatting

def fmt_time(s) -> str:
    if s is None or not math.isfinite(s):
        return "—"
    for unit, size in (("d", 86400), ("h", 3600), ("min", 60), ("s", 1)):
        if s >= size * (1 if unit == "s" else 2):
            return f"{s / size:.3g} {unit}"
    return f"{s * 1e3:.3g} ms"


def fmt_num(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{digits}g}"


def fmt_reach(t: dict) -> str:
    """A time from :func:`analysis.time_to_reach` with what it means."""
    if t is None:
        return "—"
    if t["status"] == "not reached":
        best = t.get("best_error")
        return f"not reached (best {best:.2g})" if best else "not reached"
    s = fmt_time(t["time_s"])
    return {"at most": f"≤ {s}", "extrapolated": f"≈ {s} (extrap.)"}.get(t["status"], s)


def fmt_ratio(x: float) -> str:
    """Two significant digits (the times are medians on a shared machine), no exponent."""
    r = float(f"{x:.2g}")
    return f"{r:,.0f}" if r >= 10 else f"{r:.2g}"


def fmt_speedup(s: dict | None) -> str:
    if not s or s["ratio"] is None:
        return "—"
    q = "" if s["qualifier"] == "=" else s["qualifier"] + " "
    return f"{q}{fmt_ratio(s['ratio'])}×"


def table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def link(path: Path, report_dir: Path) -> str:
    return Path(os.path.relpath(path, report_dir)).as_posix()


def provenance(res: dict, part: str) -> dict:
    """Machine, command and plan a part of the results was measured with (results may
    merge several runs, see ``run.py``)."""
    p = res.get("provenance", {}).get(part, {})
    return {"machine": p.get("machine", res["machine"]), "command": p.get("command", res["command"]),
            "plan": p.get("plan", res["plan"])}


# ------------------------------------------------------------------ the speed-vs-error fragment

def speed_fragment(res: dict, derived: dict, figures: dict, report_dir: Path, out: Path) -> str:
    scenes, rows = res["scenes"], res["sweeps"]
    prov = provenance(res, "errors")
    plan = prov["plan"]
    w = plan["width"]
    md = ["## Speed against error: `raymarch` vs `volpath`", "",
          machine.markdown(prov["machine"]) + f" Command: `{prov['command']}` ({plan['name']} plan).", ""]
    md += ["Every image is compared with the float64 reference of `mitvol.reference` (exact for the "
           "trilinear grid and the piecewise-linear transfer function, to round-off) over the pixels the "
           f"box covers, at {w}×{w} pixels. `raymarch` with jitter off takes one sample at each pixel "
           "centre (`stratified` sampler without jitter, `box` filter) and is compared with the reference "
           "through the pixel centres. `raymarch` with jitter on and `volpath` take random, stratified "
           "samples over the pixel (`stratified` sampler) and are compared with the pixel average "
           "(Gauss–Legendre sub-pixel rays; its own error is estimated with one point fewer per axis and "
           "shown in the plots). **`volpath` has no emission in Mitsuba 3.9**, so the two are compared on "
           "the transmittance scenes only: absorbing media (albedo 0) before a white environment, "
           "where each pixel's radiance is its transmittance.", "",
           "Times are wall-clock seconds per image: the median of several renders (more for short ones) "
           "after a warm-up render, which also compiles; the compile time is reported apart. Samples per "
           "second are camera samples (pixels × spp) per second of that median. The two cores are shared "
           "with other work: every comparison is between renders of the same process, and the same "
           "small render timed between the parts shows how the load moved "
           f"({', '.join(fmt_time(s['wall_s']) for s in res.get('sentinel', []))}).", ""]

    md += findings(res, derived)
    md += ["### Scenes", "", table(
        ["scene", "kind", "what", "grid", "default step", "covered pixels", "reference (centres / average)"],
        [[f"`{n}`", m["kind"], m["title"], "—" if m["resolution"] is None else "×".join(map(str, m["resolution"])),
          fmt_num(m["default_step"]), m["covered_pixels"],
          f"{fmt_time(m['centre_reference_s'])} / {fmt_time(m['average_reference_s'])} "
          f"({m['average_gauss_points']}² points)"] for n, m in scenes.items()]), ""]

    # ---------------------------------------------- equal error
    transmittance = [n for n, m in scenes.items() if m["kind"] == "transmittance"]
    md += ["### Equal-error comparison", "",
           "The time each method needs for a target error, interpolated (log-log) on the Pareto front of its "
           "measured points; ≤: the fastest point measured is already better; ≈ (extrap.): `volpath` "
           "beyond its largest spp, from its slowest point at the Monte Carlo rate (error ∝ time^−½; the "
           "slope its last three points measured is given below each table); not reached: the target lies "
           "below the best error the method reached in the sweep (`raymarch` is never extrapolated). "
           "The speedup is `volpath`'s time over `raymarch`'s.", ""]
    for metric, label in (("rmse", "RMSE"), ("max_error", "max error")):
        for name in transmittance:
            t = derived["equal_error"][f"{name}/{metric}"]
            md += [f"**{scenes[name]['title']}** — target {label}:", "", table(
                [f"target {label}", "volpath", "raymarch, jitter off", "speedup", "raymarch, jitter on",
                 "speedup"],
                [[f"{r['target']:g}", fmt_reach(r.get("volpath")), fmt_reach(r.get("raymarch (jitter off)")),
                  fmt_speedup(r.get("speedup raymarch (jitter off)")), fmt_reach(r.get("raymarch (jitter on)")),
                  fmt_speedup(r.get("speedup raymarch (jitter on)"))] for r in t])]
            slopes = [r["volpath"]["measured_slope"] for r in t if r.get("volpath", {}).get("measured_slope")]
            md += ["", f"(`volpath`'s last three points: error ∝ time^{slopes[0]:.2f}.)"] if slopes else []
            md += [""]
    emission = [n for n, m in scenes.items() if m["kind"] == "emission"]
    if emission:
        md += ["On the emission scenes `raymarch` has no Mitsuba counterpart; the time it needs (RMSE):", "",
               table(["scene", *[f"{tg:g}, jitter off" for tg in summary.TARGETS],
                      *[f"{tg:g}, jitter on" for tg in summary.TARGETS]],
                     [[f"`{n}`", *[fmt_reach(r.get("raymarch (jitter off)")) for r in derived["equal_error"][f"{n}/rmse"]],
                       *[fmt_reach(r.get("raymarch (jitter on)")) for r in derived["equal_error"][f"{n}/rmse"]]]
                      for n in emission]), ""]

    # ---------------------------------------------- throughput
    thr_rows = []
    for n, m in scenes.items():
        off = [r for r in rows if r["scene"] == n and r["sweep"] == "step" and not r["jitter"]
               and math.isclose(r["step_size"], m["default_step"], rel_tol=1e-6)]
        vp = max([r for r in rows if r["scene"] == n and r["method"] == "volpath"], key=lambda r: r["spp"],
                 default=None)
        r = off[0] if off else None
        thr_rows.append([f"`{n}`", fmt_time(r["wall_s"]) if r else "—",
                         fmt_num(r["samples_per_s"] / 1e6) if r else "—", fmt_num(r["mean_steps"]) if r else "—",
                         fmt_num(r["steps_per_s"] / 1e9) if r else "—",
                         f"{vp['spp']} spp: {fmt_time(vp['wall_s'])}" if vp else "—",
                         fmt_num(vp["samples_per_s"] / 1e6) if vp else "—"])
    md += ["### Throughput", "",
           "`raymarch` at the default step (jitter off, no early termination) and `volpath` at its largest "
           "spp, per image; ray steps per second count the steps of the covered pixels. At this image size "
           "a render's fixed cost (about a millisecond or two, see the scaling section) is a large part of "
           "`raymarch`'s time; on large images it approaches its per-step cost.", "",
           table(["scene", "raymarch time", "Msamples/s", "steps per pixel", "G ray steps/s", "volpath time",
                  "Msamples/s"], thr_rows), ""]

    # ---------------------------------------------- orders
    md += ["### Convergence order of `raymarch`", "",
           "The slope of log error against log step, fitted over the steps of at most two voxels whose "
           "error is above the float32 floor (3e-6); the local slopes between neighbouring steps are in "
           "`results.json`. Jitter off: the image RMSE at pixel centres. Jitter on: the RMS error of single "
           f"rays through the pixel centres ({plan['per_ray_seeds']} independent offsets each), the error "
           "each sample makes before the pixel's samples average it.", "", table(
               ["scene", "jitter off: predicted", "measured", "fit (points, steps)", "jitter on, per ray: predicted",
                "measured", "fit (points, steps)"],
               [[f"`{n}`", _pred(o["jitter_off"]), fmt_num(o["jitter_off"]["order"], 3), _fit_range(o["jitter_off"]),
                 _pred(o["jitter_per_ray"]), fmt_num(o["jitter_per_ray"]["order"], 3), _fit_range(o["jitter_per_ray"])]
                for n, o in derived["orders"].items()]), "",
           f"![error against step]({link(figures['convergence'], report_dir)})", ""]

    # ---------------------------------------------- plots per scene
    md += ["### Error against time, per scene", "",
           "Blue: `raymarch` with jitter off over step sizes (coarse on the left); green: jitter on at each "
           "spp over step sizes; red triangles: early termination at the default step (labelled by the "
           "threshold); orange: `volpath` (labelled by spp). Grey dotted: the estimated error of the "
           "pixel-average reference itself, below which the jittered and `volpath` errors mean nothing.", ""]
    for n in scenes:
        md += [f"![{n}]({link(figures[f'error_time_{n}'], report_dir)})", ""]

    # ---------------------------------------------- early termination
    md += ["### Early ray termination (`opacity_threshold`)", "",
           "At the default step, jitter off. The change is the largest difference, over the image, from the "
           "render without termination; the bound is the integrator's `(1 − threshold)·max(c, L_bg)`. "
           "Time relative to no termination, same process.", ""]
    ert_rows = []
    for n in scenes:
        thr = sorted([r for r in rows if r["scene"] == n and r["sweep"] == "threshold"],
                     key=lambda r: r["opacity_threshold"])
        full = next((r for r in thr if r["opacity_threshold"] == 1.0), None)
        for r in thr:
            ert_rows.append([f"`{n}`", f"{r['opacity_threshold']:g}", fmt_num(r["rmse"]), fmt_num(r["ert_delta_max"]),
                             fmt_num(r["ert_bound"]), fmt_num(r["mean_steps"]),
                             fmt_num(r["wall_s"] / full["wall_s"], 2) if full else "—"])
    md += [table(["scene", "threshold", "RMSE", "change (max)", "bound", "steps per pixel", "time ratio"], ert_rows),
           "", f"![early termination]({link(figures['thresholds'], report_dir)})", ""]

    # ---------------------------------------------- compile
    md += ["### JIT compile time", "",
           "Cold: the first render in a fresh process with an empty Dr.Jit kernel cache (`HOME` pointed at an "
           "empty directory), at the sweep's image size; kernels compiled by that render. In the run: the "
           "compile time of the first point of each sweep in the benchmark's own process (kernels from "
           "Dr.Jit's disk cache cost their codegen only). Steady: the median render time of the same "
           "configuration at the default step, for scale.", ""]
    comp_rows = []
    for probe in res.get("compile", []):
        n = probe["scene"]
        for config, label, match in (("raymarch", "raymarch, jitter off",
                                      lambda r: r["sweep"] == "step" and not r["jitter"]),
                                     ("raymarch_jitter", "raymarch, jitter on",
                                      lambda r: r["sweep"] == "step" and r["jitter"]),
                                     ("volpath", "volpath", lambda r: r["method"] == "volpath")):
            if config not in probe:
                continue
            c = probe[config]
            mine = [r for r in rows if r["scene"] == n and match(r)]
            first = mine[0] if mine else None
            at_default = [r for r in mine if r["step_size"] and math.isclose(r["step_size"], scenes[n]["default_step"])]
            steady = (at_default or mine or [None])[0]
            comp_rows.append([f"`{n}`", label, fmt_time(c["cold_compile_s"]), c["kernels_compiled"],
                              fmt_time(c["cold_first_wall_s"]),
                              _in_run(first),
                              fmt_time(steady["wall_s"]) if steady else "—"])
    md += [table(["scene", "configuration", "cold compile", "kernels", "cold first render", "in the run",
                  "steady render"], comp_rows), ""]

    # ---------------------------------------------- checks, files
    checks = res.get("checks", [])
    failed = [c for c in checks if not c["ok"]]
    counts = {}
    for c in checks:
        counts.setdefault(c["check"], [0, 0])[0 if c["ok"] else 1] += 1
    md += ["### Checks", "",
           "The run checks its errors against the bounds documented in `benchmarks/accuracy/checks.py` (never its "
           "times); the quick run does the same in CI. "
           + ("All passed: " if not failed else f"**{len(failed)} failed**: ")
           + ", ".join(f"{k} ({v[0]}/{sum(v)})" for k, v in counts.items()) + ".", ""]
    for c in failed:
        md.append(f"- FAILED {c['check']}: {c['value']} > {c['bound']} ({c['detail']})")
    md += ["", "### Result files", "",
           f"In `{link(out, report_dir)}/`: `results.json` (every measured point, the machine, the plan, the "
           "derived numbers and the checks), `sweeps.csv` (one row per render configuration: errors, median "
           "and minimum wall time, execution time from the kernel history, compile time and kernel counts, "
           "runs, samples per second, steps per pixel), `per_ray.csv`, `equal_error.csv`, `compile.csv`.", ""]
    return "\n".join(md)


def _in_run(first: dict | None) -> str:
    if first is None:
        return "—"
    if not first["kernels_compiled"]:
        return "0 (kernels already compiled earlier in the run)"
    return f"{fmt_time(first['compile_s'])} ({first['kernels_from_disk']} of {first['kernels_compiled']} from disk)"


def findings(res: dict, derived: dict) -> list[str]:
    """The headline numbers, as bullets computed from the results."""
    scenes, rows = res["scenes"], res["sweeps"]
    out = ["### In short", ""]
    for name, m in scenes.items():
        if m["kind"] != "transmittance":
            continue
        t = {r["target"]: r for r in derived["equal_error"][f"{name}/rmse"]}
        parts = []
        for tg in summary.TARGETS:
            r = t[tg]
            parts.append(f"{tg:g}: `volpath` {fmt_reach(r.get('volpath'))}, `raymarch` "
                         f"{fmt_reach(r.get('raymarch (jitter off)'))} "
                         f"({fmt_speedup(r.get('speedup raymarch (jitter off)'))})")
        out.append(f"- **{m['title']}**, time to an RMSE of " + "; ".join(parts) + ".")
    o = derived["orders"]
    graded = {n: v for n, v in o.items() if v["jitter_off"]["predicted"] is not None}
    if graded:
        out.append("- Convergence order, jitter off (predicted 2): "
                   + ", ".join(f"`{n}` {fmt_num(v['jitter_off']['order'], 3)}" for n, v in graded.items())
                   + "; jittered single rays: "
                   + ", ".join(f"`{n}` {fmt_num(v['jitter_per_ray']['order'], 3)} (predicted "
                               f"{v['jitter_per_ray']['predicted']:g})" for n, v in graded.items())
                   + ". The homogeneous box is exact at every step (float32 round-off, RMSE "
                   + fmt_num(max([r["rmse"] for r in rows if r["scene"] == "homogeneous" and r["sweep"] == "step"
                                  and not r["jitter"]] or [math.nan]), 2) + ").")
    ert = []
    for n in scenes:
        thr = {r["opacity_threshold"]: r for r in rows if r["scene"] == n and r["sweep"] == "threshold"}
        if 0.99 in thr and 1.0 in thr and thr[0.99]["ert_delta_max"] > 0:
            ert.append(f"`{n}` {fmt_num(thr[0.99]['rmse'], 2)} (vs {fmt_num(thr[1.0]['rmse'], 2)} without; "
                       f"{100 * (1 - thr[0.99]['mean_steps'] / thr[1.0]['mean_steps']):.0f} % fewer steps)")
    if ert:
        out.append("- Early termination at the default threshold 0.99 costs, at the default step, an RMSE of "
                   + ", ".join(ert) + ": for errors below about 1e-3 raise `opacity_threshold` to 0.999 or more.")
    jit = [r for r in rows if r["sweep"] == "step" and r["jitter"]]
    if jit:
        groups = {}
        for r in jit:
            groups.setdefault((r["scene"], r["spp"]), []).append(r["rmse"])
        spread = max(max(v) / min(v) for v in groups.values())
        ratios = []
        for r in jit:
            vp = [v for v in rows if v["scene"] == r["scene"] and v["method"] == "volpath" and v["spp"] == r["spp"]]
            if vp and math.isclose(r["step_size"], scenes[r["scene"]]["default_step"], rel_tol=1e-6):
                ratios.append(vp[0]["rmse"] / r["rmse"])
        text = (f"- With jitter on, the error of a few spp is dominated by where in the pixel the samples fall "
                f"(the comparison is with the pixel average): at a fixed spp the RMSE changes by at most "
                f"{fmt_ratio(spread)}× over the steps swept, and falls with spp.")
        if ratios:
            text += (f" At equal spp and the default step it is {fmt_ratio(min(ratios))}–{fmt_ratio(max(ratios))}× below "
                     "`volpath`'s on the transmittance scenes.")
        out.append(text)
    return out + [""]


def _pred(o: dict) -> str:
    return f"exact ({o['why']})" if o["predicted"] is None else f"{o['predicted']:g} ({o['why']})"


def _fit_range(o: dict) -> str:
    if not o["step_range"] or o["points"] < 2:
        return "—"
    a, b = o["step_range"]
    return f"{o['points']}, {a:.3g}–{b:.3g}"


# ------------------------------------------------------------------ the scaling fragment

def scaling_fragment(res: dict, derived: dict, figures: dict, report_dir: Path) -> str:
    sc, fits = res["scaling"], derived["scaling"]
    md = ["## Scaling of `raymarch`", "", machine.markdown(provenance(res, "scaling")["machine"]), "",
          f"The `{sc['scene']}` scene, jitter off, no early termination, so that every ray marches its whole "
          "chord. Ratios are against the first point of each series, measured in the same process.", ""]
    img = sc["image"]
    f = fits["image"]
    md += ["### Image size", "",
           f"At the default step. Fitted: time ∝ pixels^**{f['power']['exponent']:.2f}**; as a fixed plus "
           f"per-pixel cost: {fmt_time(f['affine']['intercept'])} + {f['affine']['slope'] * 1e9:.3g} ns per pixel.",
           "", table(["image", "pixels", "time", "ratio", "Msamples/s"],
                     [[f"{r['width']}²", f"{r['pixels']:,}", fmt_time(r["wall_s"]), fmt_num(r["ratio_to_first"]),
                       fmt_num(r["samples_per_s"] / 1e6)] for r in img]), "",
           f"![time against image size]({link(figures['scaling_image'], report_dir)})", ""]
    st = sc["steps"]
    f = fits["steps"]
    md += ["### Steps per ray", "",
           f"At {st[0]['width']}² pixels, the step size halved from two voxels on; steps per covered pixel from "
           f"the integrator's `steps` AOV. Fitted: time ∝ steps^**{fmt_num(f['power']['exponent'])}** over all "
           f"points, ^**{fmt_num(f['power_upper_half']['exponent'])}** over the upper half; as a fixed plus per-step cost: "
           f"{fmt_time(f['affine']['intercept'])} + {f['affine']['slope'] * 1e3:.3g} ms per step per ray "
           f"({f['affine']['slope'] / st[0]['covered_pixels'] * 1e9:.3g} ns per ray step).", "",
           table(["step", "steps per pixel", "time", "ratio", "ns per ray step"],
                 [[fmt_num(r["step_size"]), fmt_num(r["mean_steps"]), fmt_time(r["wall_s"]),
                   fmt_num(r["ratio_to_first"]), fmt_num(r["ns_per_step"])] for r in st]), "",
           f"![time against steps]({link(figures['scaling_steps'], report_dir)})", ""]
    gr = sc["grid"]
    f = fits["grid"]
    md += ["### Grid resolution and memory", "",
           f"One process per resolution, {gr[0]['width']}² pixels; the volume is generated straight into float32. "
           f"At a fixed step ({fmt_num(gr[0]['fixed_step'])}) the work per ray is the same at every resolution "
           f"and only the memory traffic grows: time ∝ n^**{f['fixed_step_ratio']['exponent']:.2f}** (ratios to the "
           f"64³ scene in the same process). At half a voxel the steps grow with n: time ∝ "
           f"n^**{f['half_voxel_ratio']['exponent']:.2f}**. Peak resident memory above the process's start "
           f"(imports) ∝ n^**{f['memory']['exponent']:.2f}**, "
           f"{f['memory_affine_voxels']['slope']:.3g} bytes per voxel at the margin (fitted against n³); "
           "the set-up column is the peak reached by the end of loading the scene, before any render.", "",
           table(["grid", "data", "time, fixed step", "ratio to 64³", "time, half voxel", "ratio to 64³",
                  "peak RSS", "above start", "of it: set-up", "bytes/voxel"],
                 [[f"{r['n']}³", f"{r['data_mib']:.0f} MiB", fmt_time(r["fixed"]["wall_s"]),
                   fmt_num(r["fixed_ratio_to_64"]), fmt_time(r["half_voxel"]["wall_s"]),
                   fmt_num(r["half_voxel_ratio_to_64"]), f"{r['peak_mib']:.0f} MiB", f"{r['render_mib']:.0f} MiB",
                   f"{r['after_load_mib'] - r['baseline_mib']:.0f} MiB",
                   fmt_num(r["bytes_per_voxel"])] for r in gr]), "",
           f"![time against grid resolution]({link(figures['scaling_grid'], report_dir)})",
           f"![memory against grid resolution]({link(figures['memory'], report_dir)})", ""]
    return "\n".join(md)


# ------------------------------------------------------------------ figures and build

def draw(res: dict, derived: dict, out: Path) -> dict:
    figures = {}
    if "sweeps" in res:
        rows = res["sweeps"]
        for n, meta in res["scenes"].items():
            figures[f"error_time_{n}"] = plots.error_time(rows, meta, out / f"error_time_{n}.png")
        figures["convergence"] = plots.convergence(rows, res["per_ray"], derived["orders"], out / "convergence.png")
        figures["thresholds"] = plots.thresholds(rows, out / "thresholds.png")
    if "scaling" in res:
        sc, fits = res["scaling"], derived["scaling"]
        img = sc["image"]
        figures["scaling_image"] = plots.scaling_line(
            [r["pixels"] for r in img], [r["wall_s"] for r in img], fits["image"]["power"], "pixels",
            "time per image [s]", "raymarch: time against image size", out / "scaling_image.png")
        st = sc["steps"]
        figures["scaling_steps"] = plots.scaling_line(
            [r["mean_steps"] for r in st], [r["wall_s"] for r in st], fits["steps"]["power"],
            "mean steps per covered pixel", "time per image [s]", "raymarch: time against step count",
            out / "scaling_steps.png")
        gr = sc["grid"]
        figures["scaling_grid"] = plots.scaling_line(
            [r["n"] for r in gr], [r["fixed_ratio_to_64"] for r in gr], fits["grid"]["fixed_step_ratio"],
            "grid resolution n (n³ voxels)", "time / time of the 64³ scene (same process)",
            "raymarch: time against grid resolution", out / "scaling_grid.png", label="fixed step",
            series=[([r["n"] for r in gr], [r["half_voxel_ratio_to_64"] for r in gr],
                     f"half-voxel step (exponent {fits['grid']['half_voxel_ratio']['exponent']:.2f})")])
        figures["memory"] = plots.scaling_line(
            [r["n"] for r in gr], [r["render_mib"] for r in gr], fits["grid"]["memory"],
            "grid resolution n (n³ voxels)", "peak RSS above the start [MiB]", "raymarch: peak memory",
            out / "memory.png")
    return figures


def build(results_path: Path, out: Path, report_dir: Path) -> list[Path]:
    """Plots and fragments from ``results_path``; returns the paths written."""
    with open(results_path) as f:
        res = json.load(f)
    derived = summary.derive(res)
    figures = draw(res, derived, out)
    written = list(figures.values())
    if "sweeps" in res:
        path = out / FRAGMENTS[0]
        path.write_text(speed_fragment(res, derived, figures, report_dir, out) + "\n")
        written.append(path)
    if "scaling" in res:
        path = out / FRAGMENTS[1]
        path.write_text(scaling_fragment(res, derived, figures, report_dir) + "\n")
        written.append(path)
    return written


def main(argv=None):
    p = argparse.ArgumentParser(description="Plots and report fragments from a results.json of benchmarks/accuracy/run.py")
    p.add_argument("results", nargs="?", type=Path, default=ROOT / "docs/benchmarks/results.json")
    p.add_argument("--report-dir", type=Path, default=ROOT / "docs",
                   help="directory of the assembled report (image links are relative to it)")
    args = p.parse_args(argv)
    if not args.results.is_file():
        p.error(f"{args.results}: no such results file (run benchmarks/accuracy/run.py first)")
    for path in build(args.results, args.results.parent, args.report_dir):
        print(path)


if __name__ == "__main__":
    main()
