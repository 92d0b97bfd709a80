"""Numbers drawn from the measured points: convergence orders, power-law and affine
fits, and the time each method needs for a target error (numpy only).

Conventions: errors and times are positive; fits are least squares in log-log (power
laws) or linear (affine) coordinates; nothing here reads a clock.
"""

from __future__ import annotations

import math

import numpy as np

#: Errors below this are taken as the float32 round-off floor of a render and left out
#: of convergence fits: an exact scheme (the homogeneous box) measures 0.4e-6 to 1.4e-6
#: RMSE, which adds at most 10 % (in quadrature) to an error of 3e-6.
FLOAT32_FLOOR = 3e-6
#: Steps longer than this many voxels undersample the trilinear field: pre-asymptotic.
MAX_FIT_STEP_VOXELS = 2.0


def power_fit(x, y) -> dict:
    """``y ≈ c·x^p`` by least squares on logs: ``{"exponent": p, "prefactor": c, "points": n}``
    (NaN with fewer than two points)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(np.log(x[ok])) == 0:
        return {"exponent": math.nan, "prefactor": math.nan, "points": int(ok.sum())}
    p, logc = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
    return {"exponent": float(p), "prefactor": float(math.exp(logc)), "points": int(ok.sum())}


def affine_fit(x, y) -> dict:
    """``y ≈ a + b·x`` by least squares: a fixed cost ``a`` and a cost ``b`` per unit of ``x``."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2:
        return {"intercept": math.nan, "slope": math.nan}
    b, a = np.polyfit(x, y, 1)
    return {"intercept": float(a), "slope": float(b)}


def convergence_order(steps, errors, voxel: float | None, floor: float = FLOAT32_FLOOR) -> dict:
    """The slope of log error against log step, over the points above the float32
    ``floor`` with steps of at most :data:`MAX_FIT_STEP_VOXELS` voxels (``voxel``: the
    voxel size; None for a scene without a grid). Also the pairwise (local) slopes."""
    h, e = np.asarray(steps, np.float64), np.asarray(errors, np.float64)
    order = np.argsort(h)
    h, e = h[order], e[order]
    use = (e >= floor) & np.isfinite(e)
    if voxel is not None:
        use &= h <= MAX_FIT_STEP_VOXELS * voxel * (1 + 1e-9)
    fit = power_fit(h[use], e[use])
    with np.errstate(divide="ignore", invalid="ignore"):
        local = np.diff(np.log(e)) / np.diff(np.log(h))
    return {"order": fit["exponent"], "points": fit["points"],
            "step_range": [float(h[use].min()), float(h[use].max())] if use.any() else None,
            "local": [float(v) for v in local]}


def pareto(times, errors) -> tuple[np.ndarray, np.ndarray]:
    """The points no other point beats in both time and error, by increasing time."""
    t, e = np.asarray(times, np.float64), np.asarray(errors, np.float64)
    ok = np.isfinite(t) & np.isfinite(e) & (t > 0) & (e > 0)
    t, e = t[ok], e[ok]
    order = np.lexsort((e, t))
    front_t, front_e = [], []
    for i in order:
        if not front_e or e[i] < front_e[-1]:
            front_t.append(t[i])
            front_e.append(e[i])
    return np.array(front_t), np.array(front_e)


def time_to_reach(times, errors, target: float, monte_carlo: bool = False) -> dict:
    """The time a method needs for an error of ``target``, from its measured points.

    On the Pareto front, interpolated linearly in log-log between the two points that
    bracket the target. ``status``: ``"interpolated"``; ``"at most"`` (its fastest point
    already does better: the time is an upper bound); ``"extrapolated"`` (``monte_carlo``
    only: below its best error, from its slowest point along the Monte Carlo rate,
    error ∝ time^-½, i.e. ``t = t_last·(e_last/target)²``; ``measured_slope`` is the
    slope of its last three points, for comparison); ``"not reached"`` (time None).
    """
    t, e = pareto(times, errors)
    if len(t) == 0:
        return {"time_s": None, "status": "not reached"}
    if e[0] <= target:
        return {"time_s": float(t[0]), "status": "at most"}
    below = np.flatnonzero(e <= target)
    if below.size:
        j = below[0]
        w = math.log(target / e[j - 1]) / math.log(e[j] / e[j - 1])
        return {"time_s": float(math.exp(math.log(t[j - 1]) + w * math.log(t[j] / t[j - 1]))),
                "status": "interpolated"}
    if monte_carlo:
        return {"time_s": float(t[-1] * (e[-1] / target) ** 2), "status": "extrapolated",
                "measured_slope": power_fit(t[-3:], e[-3:])["exponent"]}
    return {"time_s": None, "status": "not reached", "best_error": float(e[-1])}


def speedup(reference: dict, candidate: dict) -> dict:
    """``reference`` time over ``candidate`` time (both from :func:`time_to_reach`), with
    what the statuses allow one to say: ``≥`` when the candidate's time is an upper bound,
    ``≈`` when the reference's is extrapolated."""
    a, b = reference.get("time_s"), candidate.get("time_s")
    if a is None or b is None:
        return {"ratio": None, "qualifier": "n/a"}
    qualifier = "="
    if candidate["status"] == "at most":
        qualifier = "≥"
    if reference["status"] == "extrapolated":
        qualifier = "≈" if qualifier == "=" else "≳"
    if reference["status"] == "at most":
        qualifier = "?" if candidate["status"] == "at most" else "≤"
    return {"ratio": a / b, "qualifier": qualifier}
