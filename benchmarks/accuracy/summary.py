"""From the sweep rows to the report's numbers: convergence orders per scene, and the
time each method needs for a target error (the equal-error comparison).

Which rows are compared with which: ``raymarch`` with jitter off samples pixel
centres and is compared with the pixel-centre reference; ``raymarch`` with jitter on
and ``volpath`` sample the pixel area at random and are compared with the pixel
average. The equal-error speedup of ``raymarch`` over ``volpath`` is given for both
kinds of ``raymarch``, each against its own reference.
"""

from __future__ import annotations

from benchmarks.accuracy import analysis

TARGETS = (1e-2, 1e-3, 1e-4)

#: The method curves of a scene: label -> which rows form it.
CURVES = {
    "volpath": lambda r: r["method"] == "volpath",
    "raymarch (jitter off)": lambda r: r["method"] == "raymarch" and r["sweep"] == "step" and not r["jitter"],
    "raymarch (jitter on)": lambda r: r["method"] == "raymarch" and r["sweep"] == "step" and r["jitter"],
}


def orders(rows: list[dict], per_ray: list[dict], scenes: dict) -> dict:
    """Measured and predicted convergence orders per scene: jitter off (image RMSE over
    step sizes) and jitter on (RMS error of single rays)."""
    out = {}
    for name, meta in scenes.items():
        off = [r for r in rows if r["scene"] == name and CURVES["raymarch (jitter off)"](r)]
        pr = [r for r in per_ray if r["scene"] == name]
        out[name] = {
            "jitter_off": {**analysis.convergence_order([r["step_size"] for r in off], [r["rmse"] for r in off],
                                                        meta["voxel"]),
                           "predicted": meta["predicted_off"][0], "why": meta["predicted_off"][1]},
            "jitter_per_ray": {**analysis.convergence_order([r["step_size"] for r in pr],
                                                            [r["rms_per_ray"] for r in pr], meta["voxel"]),
                               "predicted": meta["predicted_jitter"][0], "why": meta["predicted_jitter"][1]},
        }
    return out


def times_to_targets(rows: list[dict], scene: str, metric: str = "rmse", targets=TARGETS) -> dict:
    """Per curve of ``scene`` and per target: :func:`analysis.time_to_reach`; ``volpath``,
    pure Monte Carlo, is extrapolated beyond its largest spp at the rate error ∝ time^-½.
    ``raymarch`` is not: with jitter its error mixes the step's bias and the sub-pixel
    noise, without jitter it stops at the float32 floor."""
    out = {}
    for label, member in CURVES.items():
        pts = [r for r in rows if r["scene"] == scene and member(r)]
        if not pts:
            continue
        t, e = [r["wall_s"] for r in pts], [r[metric] for r in pts]
        out[label] = {tg: analysis.time_to_reach(t, e, tg, monte_carlo=label == "volpath") for tg in targets}
    return out


def equal_error(rows: list[dict], scene: str, metric: str = "rmse", targets=TARGETS) -> list[dict]:
    """One row per target: each method's time and the speedups of both ``raymarch``
    curves over ``volpath``."""
    times = times_to_targets(rows, scene, metric, targets)
    table = []
    for tg in targets:
        row = {"scene": scene, "metric": metric, "target": tg}
        for label, per_target in times.items():
            row[label] = per_target[tg]
        if "volpath" in times:
            for label in ("raymarch (jitter off)", "raymarch (jitter on)"):
                if label in times:
                    row[f"speedup {label}"] = analysis.speedup(times["volpath"][tg], times[label][tg])
        table.append(row)
    return table


def flat_equal_error(tables: list[list[dict]]) -> list[dict]:
    """The equal-error tables as flat rows for a CSV."""
    out = []
    for table in tables:
        for row in table:
            flat = {"scene": row["scene"], "metric": row["metric"], "target": row["target"]}
            for label in CURVES:
                if label in row:
                    key = label.replace(" ", "_").replace("(", "").replace(")", "")
                    flat[f"{key}_time_s"] = row[label]["time_s"]
                    flat[f"{key}_status"] = row[label]["status"]
                    s = row.get(f"speedup {label}")
                    if s:
                        flat[f"{key}_speedup"] = s["ratio"]
                        flat[f"{key}_speedup_qualifier"] = s["qualifier"]
            out.append(flat)
    return out


def scaling_fits(scaling: dict) -> dict:
    """Exponents (power laws) and fixed-plus-proportional costs (affine fits) of the
    scaling series."""
    image, steps, grid = scaling.get("image", []), scaling.get("steps", []), scaling.get("grid", [])
    out = {}
    if image:
        px, t = [r["pixels"] for r in image], [r["wall_s"] for r in image]
        out["image"] = {"power": analysis.power_fit(px, t), "affine": analysis.affine_fit(px, t)}
    if steps:
        n, t = [r["mean_steps"] for r in steps], [r["wall_s"] for r in steps]
        # The power law over the upper half of the counts, where the fixed cost is small.
        upper = [i for i, v in enumerate(n) if v >= sorted(n)[len(n) // 2]]
        out["steps"] = {"power": analysis.power_fit(n, t),
                        "power_upper_half": analysis.power_fit([n[i] for i in upper], [t[i] for i in upper]),
                        "affine": analysis.affine_fit(n, t)}
    if grid:
        res = [r["n"] for r in grid]
        out["grid"] = {
            "fixed_step": analysis.power_fit(res, [r["fixed"]["wall_s"] for r in grid]),
            "fixed_step_ratio": analysis.power_fit(res, [r["fixed_ratio_to_64"] for r in grid]),
            "half_voxel": analysis.power_fit(res, [r["half_voxel"]["wall_s"] for r in grid]),
            "half_voxel_ratio": analysis.power_fit(res, [r["half_voxel_ratio_to_64"] for r in grid]),
            "memory": analysis.power_fit(res, [r["render_mib"] for r in grid]),
            "memory_affine_voxels": analysis.affine_fit([n ** 3 for n in res], [r["peak_mib"] * 2**20 for r in grid]),
        }
    return out


def derive(results: dict) -> dict:
    """Everything the report states that is computed from the measured rows."""
    out = {}
    if "sweeps" in results:
        rows, scenes = results["sweeps"], results["scenes"]
        out["orders"] = orders(rows, results["per_ray"], scenes)
        out["equal_error"] = {f"{name}/{metric}": equal_error(rows, name, metric)
                              for name in scenes for metric in ("rmse", "max_error")}
    if "scaling" in results:
        out["scaling"] = scaling_fits(results["scaling"])
    return out
