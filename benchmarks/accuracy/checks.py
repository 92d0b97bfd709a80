"""The documented bounds the benchmark's measured errors must meet (never its times).

Every run checks them (``--quick`` in CI too) and fails if one does not hold:

=======================  ==========================================================================
check                    bound
=======================  ==========================================================================
exact scheme             ``homogeneous``, jitter off: RMSE ≤ 5e-6 and max ≤ 5e-5 at every step
                         (constant σ: every step is exact, what is left is float32 round-off)
default step             jitter off, no early termination, at the default step (half a voxel):
                         RMSE ≤ :data:`DEFAULT_STEP_RMSE` of the scene (about 3× what the full run
                         measured at 128², and what ``--quick`` measures at 32²)
order, jitter off        the fitted order is within 2 ± 0.5 (where the fit has ≥ 2 points)
order, jitter per ray    the fitted order is within the predicted (1 or 2) ± 0.5
early termination        the change it makes is at most ``(1 − threshold)·max(c, L_bg)`` (+1e-5),
                         the bound docs/raymarch.md states
volpath                  RMSE ≤ ``L_bg/√spp`` + the pixel-average reference's own error estimate:
                         twice the Bernoulli bound ``L_bg/(2√spp)`` of an albedo-0 estimator, with
                         room for the spectral MIS weights of a chromatic medium
jitter on, spp samples   RMSE ≤ ``max(c, L_bg)/√spp`` + 1e-3: a sample's deviation from the pixel
                         mean is at most the image's range, plus the step's own error
no recompiles            a steady-state render compiles no kernel (step size and threshold are
                         opaque parameters)
finite                   every error is a finite number
files                    the result files, plots, fragments and the report exist and are non-empty
=======================  ==========================================================================
"""

from __future__ import annotations

import math
from pathlib import Path

#: RMSE bound at the default step, jitter off, no early termination (see the table).
DEFAULT_STEP_RMSE = {"homogeneous": 5e-6, "transmittance": 1e-4, "marschner_lobb": 1e-3, "ct_like": 5e-3,
                     "dense": 1e-3}
ORDER_TOLERANCE = 0.5


def _check(name, ok, value, bound, detail=""):
    return {"check": name, "ok": bool(ok), "value": value, "bound": bound, "detail": detail}


def run(results: dict) -> list[dict]:
    """All error checks of a results dict (see the module docstring)."""
    out = []
    rows = results.get("sweeps", [])
    scenes = results.get("scenes", {})
    for r in rows:
        if not (math.isfinite(r["rmse"]) and math.isfinite(r["max_error"])):
            out.append(_check("finite", False, r["rmse"], "finite", _where(r)))
    if rows:
        out.append(_check("finite", all(c["ok"] for c in out), "all errors", "finite"))
        steady = sum(r.get("kernels_compiled_steady") or 0 for r in rows)
        out.append(_check("no recompiles", steady == 0, steady, 0, "kernels compiled in steady-state renders"))

    for name, meta in scenes.items():
        off = [r for r in rows if r["scene"] == name and r["sweep"] == "step" and not r["jitter"]]
        if name == "homogeneous":
            worst = max(off, key=lambda r: r["rmse"])
            out.append(_check("exact scheme (RMSE)", worst["rmse"] <= 5e-6, worst["rmse"], 5e-6, _where(worst)))
            worst = max(off, key=lambda r: r["max_error"])
            out.append(_check("exact scheme (max)", worst["max_error"] <= 5e-5, worst["max_error"], 5e-5, _where(worst)))
        at_default = [r for r in off if math.isclose(r["step_size"], meta["default_step"], rel_tol=1e-6)]
        if at_default and name in DEFAULT_STEP_RMSE:
            r = at_default[0]
            out.append(_check("default step RMSE", r["rmse"] <= DEFAULT_STEP_RMSE[name], r["rmse"],
                              DEFAULT_STEP_RMSE[name], _where(r)))

        orders = results.get("derived", {}).get("orders", {}).get(name)
        if orders:
            for key, label in (("jitter_off", "order, jitter off"), ("jitter_per_ray", "order, jitter per ray")):
                o = orders[key]
                if o["predicted"] is None or o["points"] < 2:
                    continue
                ok = abs(o["order"] - o["predicted"]) <= ORDER_TOLERANCE
                out.append(_check(label, ok, o["order"], f"{o['predicted']:g} ± {ORDER_TOLERANCE}",
                                  f"{name}, {o['points']} points"))

        for r in rows:
            if r["scene"] != name:
                continue
            if r["sweep"] == "threshold" and r["opacity_threshold"] < 1.0:
                bound = r["ert_bound"] + 1e-5
                out.append(_check("early termination", r["ert_delta_max"] <= bound, r["ert_delta_max"], bound,
                                  _where(r)))
            elif r["method"] == "volpath":
                bound = max(meta["background"]) / math.sqrt(r["spp"]) + meta["average_quadrature_rmse"]
                out.append(_check("volpath RMSE", r["rmse"] <= bound, r["rmse"], bound, _where(r)))
            elif r["sweep"] == "step" and r["jitter"]:
                bound = max(max(meta["background"]), meta["max_colour"]) / math.sqrt(r["spp"]) + 1e-3
                out.append(_check("jitter on RMSE", r["rmse"] <= bound, r["rmse"], bound, _where(r)))
    return out


def files(paths) -> list[dict]:
    """Every written file exists and is non-empty."""
    missing = [str(p) for p in paths if not (Path(p).is_file() and Path(p).stat().st_size > 0)]
    return [_check("files", not missing, len(paths) - len(missing), len(paths),
                   "missing or empty: " + ", ".join(missing) if missing else "all present")]


def _where(r: dict) -> str:
    parts = [r["scene"], r["method"]]
    if r["method"] == "raymarch":
        parts.append(f"h={r['step_size']:.4g}")
        parts.append("jitter" if r["jitter"] else "no jitter")
    if r.get("spp") and (r["method"] == "volpath" or r["jitter"]):
        parts.append(f"{r['spp']} spp")
    if r["sweep"] == "threshold":
        parts.append(f"threshold {r['opacity_threshold']:g}")
    return ", ".join(parts)


def text(checks: list[dict]) -> str:
    """A summary for the terminal: the failures in full, the passes counted per check."""
    lines, counts = [], {}
    for c in checks:
        counts.setdefault(c["check"], [0, 0])[0 if c["ok"] else 1] += 1
        if not c["ok"]:
            lines.append(f"FAILED {c['check']}: {c['value']} (bound {c['bound']}) {c['detail']}")
    summary = ", ".join(f"{k} {v[0]}/{sum(v)}" for k, v in counts.items())
    return "\n".join(lines + [f"checks: {summary}"])
