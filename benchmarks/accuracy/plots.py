"""The benchmark's figures, drawn from the result rows with matplotlib's Agg backend
(no display needed). Each function writes one PNG and returns its path."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.accuracy.analysis import FLOAT32_FLOOR  # noqa: E402

TARGETS = (1e-2, 1e-3, 1e-4)
DPI = 110


def _save(fig, path: Path) -> Path:
    for ax in fig.axes:            # log axes: label the decades only
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_scale() == "log":
                axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _series(rows, **match):
    sel = [r for r in rows if all(r.get(k) == v for k, v in match.items())]
    return sorted(sel, key=lambda r: r["wall_s"])


def error_time(rows: list[dict], scene: dict, path: Path) -> Path:
    """RMSE and max error against wall time (log-log) for one scene: ``raymarch`` jitter
    off over steps, jitter on per spp, the early-termination points, and ``volpath``."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3))
    name = scene["name"]
    mine = [r for r in rows if r["scene"] == name]
    for ax, metric, label in zip(axes, ("rmse", "max_error"), ("RMSE", "max error")):
        off = sorted([r for r in mine if r["sweep"] == "step" and not r["jitter"]], key=lambda r: -r["step_size"])
        ax.plot([r["wall_s"] for r in off], [r[metric] for r in off], "o-", color="C0",
                label="raymarch, jitter off (steps)")
        spps = sorted({r["spp"] for r in mine if r["sweep"] == "step" and r["jitter"]})
        for i, spp in enumerate(spps):
            on = sorted([r for r in mine if r["sweep"] == "step" and r["jitter"] and r["spp"] == spp],
                        key=lambda r: -r["step_size"])
            ax.plot([r["wall_s"] for r in on], [r[metric] for r in on], "s--", ms=4, color=plt.cm.Greens(0.45 + 0.5 * i / max(len(spps) - 1, 1)),
                    label=f"raymarch, jitter on, {spp} spp")
        thr = [r for r in mine if r["sweep"] == "threshold" and r["opacity_threshold"] < 1.0]
        if thr:
            ax.plot([r["wall_s"] for r in thr], [r[metric] for r in thr], "^", color="C3", ms=6,
                    label="raymarch, early termination")
            # One label per point: thresholds that change nothing coincide.
            labels = {}
            for r in thr:
                labels.setdefault((round(math.log(r["wall_s"]), 1), round(math.log(max(r[metric], 1e-30)), 1)),
                                  [r, []])[1].append(f"{r['opacity_threshold']:g}")
            for r, names in labels.values():
                ax.annotate(", ".join(names), (r["wall_s"], r[metric]), fontsize=7,
                            xytext=(4, -2), textcoords="offset points", color="C3")
        vp = sorted([r for r in mine if r["method"] == "volpath"], key=lambda r: r["spp"])
        if vp:
            ax.plot([r["wall_s"] for r in vp], [r[metric] for r in vp], "D-", color="C1", label="volpath (spp)")
            for r in vp:
                ax.annotate(f"{r['spp']}", (r["wall_s"], r[metric]), fontsize=7, xytext=(4, 2),
                            textcoords="offset points", color="C1")
        q = scene.get("average_quadrature_" + ("rmse" if metric == "rmse" else "max"))
        if q:
            ax.axhline(q, color="grey", ls=":", lw=1, label="pixel-average reference: own error (estimate)")
        for t in TARGETS:
            ax.axhline(t, color="k", lw=0.4, alpha=0.25)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time per image [s] (median, after warm-up)")
        ax.set_ylabel(f"{label} against the float64 reference")
        ax.grid(True, which="both", alpha=0.2)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{scene['title']} — {scene['width']}² pixels", fontsize=11)
    return _save(fig, path)


def convergence(rows: list[dict], per_ray: list[dict], orders: dict, path: Path) -> Path:
    """Error against step size: jitter off (image RMSE), and jittered single rays (RMS)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3))
    names = list(orders)
    for i, name in enumerate(names):
        off = sorted([r for r in rows if r["scene"] == name and r["sweep"] == "step" and not r["jitter"]],
                     key=lambda r: r["step_size"])
        o = orders[name]["jitter_off"]["order"]
        axes[0].plot([r["step_size"] for r in off], [r["rmse"] for r in off], "o-", color=f"C{i}",
                     label=f"{name} (slope {o:.2f})" if np.isfinite(o) else f"{name} (exact)")
        pr = sorted([r for r in per_ray if r["scene"] == name], key=lambda r: r["step_size"])
        o = orders[name]["jitter_per_ray"]["order"]
        axes[1].plot([r["step_size"] for r in pr], [r["rms_per_ray"] for r in pr], "o-", color=f"C{i}",
                     label=f"{name} (slope {o:.2f})" if np.isfinite(o) else f"{name} (exact)")
    for ax, title, slopes in ((axes[0], "jitter off: image RMSE (pixel centres)", (2,)),
                              (axes[1], "jitter on: RMS error of single rays", (1, 2))):
        ax.set_xscale("log")
        ax.set_yscale("log")
        # Reference slopes through the middle of the data above the float32 floor.
        xs = np.concatenate([line.get_xdata() for line in ax.get_lines()])
        ys = np.concatenate([line.get_ydata() for line in ax.get_lines()])
        ok = ys > FLOAT32_FLOOR
        h = np.array([xs.min(), xs.max()])
        anchor_x, anchor_y = np.exp(np.log(xs[ok]).mean()), np.exp(np.log(ys[ok]).mean())
        for p, ls in zip(slopes, ("--", ":")):
            ax.plot(h, anchor_y * (h / anchor_x) ** p, "k" + ls, lw=0.8, label=f"∝ h^{p}")
        ax.axhline(FLOAT32_FLOOR, color="grey", lw=0.8, ls="-.", label="fit floor (float32)")
        ax.set_ylim(bottom=0.3 * ys.min(), top=3 * ys.max())
        ax.set_xlabel("step size h [world units]")
        ax.set_ylabel("error against the float64 reference")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.2)
        ax.legend(fontsize=7)
    return _save(fig, path)


def thresholds(rows: list[dict], path: Path) -> Path:
    """Early termination: the change it makes (max over the image) against its bound,
    and the time and steps relative to no termination."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3))
    names = sorted({r["scene"] for r in rows if r["sweep"] == "threshold"}, key=[r["scene"] for r in rows].index)
    for i, name in enumerate(names):
        thr = sorted([r for r in rows if r["scene"] == name and r["sweep"] == "threshold"],
                     key=lambda r: r["opacity_threshold"])
        full = next(r for r in thr if r["opacity_threshold"] == 1.0)
        part = [r for r in thr if r["opacity_threshold"] < 1.0]
        x = [1.0 - r["opacity_threshold"] for r in part]
        changed = [(xi, r["ert_delta_max"]) for xi, r in zip(x, part) if r["ert_delta_max"] > 0]
        axes[0].plot(*zip(*changed) if changed else ([], []), "o-", color=f"C{i}", label=name)
        axes[0].plot(x, [r["ert_bound"] for r in part], ":", color=f"C{i}", lw=1)
        axes[1].plot(x, [r["wall_s"] / full["wall_s"] for r in part], "o-", color=f"C{i}", label=f"{name}: time")
        axes[1].plot(x, [r["mean_steps"] / full["mean_steps"] for r in part], "x--", color=f"C{i}", lw=0.8)
    axes[0].plot([], [], "k:", label="bound (1 − threshold)·max(c, L_bg)")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("max |image − image without termination|\n(scenes where nothing stops: not shown)")
    axes[1].plot([], [], "kx--", lw=0.8, label="steps per pixel (same colours)")
    axes[1].axhline(1.0, color="k", lw=0.5)
    axes[1].set_ylabel("relative to no termination (threshold 1)")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("1 − opacity_threshold")
        ax.grid(True, which="both", alpha=0.2)
        ax.legend(fontsize=7)
    return _save(fig, path)


def scaling_line(x, y, fit: dict, xlabel: str, ylabel: str, title: str, path: Path, series=None,
                 label: str = "measured") -> Path:
    """One log-log scaling plot with its fitted power law; ``series``: extra ``(x, y, label)``."""
    fig, ax = plt.subplots(figsize=(5.6, 4.2))
    ax.plot(x, y, "o-", label=f"{label} (exponent {fit['exponent']:.2f})")
    xs = np.geomspace(min(x), max(x), 50)
    ax.plot(xs, fit["prefactor"] * xs ** fit["exponent"], "k--", lw=0.8, label="power-law fit")
    for sx, sy, label in series or ():
        ax.plot(sx, sy, "s-", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.2)
    ax.legend(fontsize=7)
    return _save(fig, path)
