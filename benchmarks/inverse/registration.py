"""2D/3D registration with ``raymarch``'s pose (issue 18): the loss and the pose's error
against iterations, plotted.

The fit of docs/inverse.md's last section, run longer and from several starts: the
CT-like scan (28³ padded with air to 32³), absorbing only, two 40² projections at right
angles, the target at a known pose; each start is 10° (about a random axis) and 10 % of
the 2-unit box (in a random direction) off; ``mi.ad.Adam`` at lr 0.02 on
``pose_rotation`` and ``pose_translation``. Reported per iteration: the loss, the
rotation's error (the angle of ``R_fit R_trueᵀ``) and the translation's (in % of the
box); and the seconds per iteration.

    python benchmarks/inverse/registration.py [--iterations 200] [--starts 4]

Writes ``docs/benchmarks/inverse_registration.json`` and ``docs/inverse_registration.png``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):
    sys.path.insert(0, str(ROOT))

from mitvol.llvm import select_libllvm  # noqa: E402

select_libllvm()

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

mi.set_variant("llvm_ad_rgb")

import mitvol  # noqa: E402,F401
import mitvol.transfer as transfer  # noqa: E402
from mitvol.integrators.pose import rotation_matrix_np  # noqa: E402
from mitvol.io.scene_dict import classified_volume  # noqa: E402
from mitvol.volumes.procedural import ct_like  # noqa: E402

from benchmarks.common.machine import describe  # noqa: E402

T = mi.ScalarTransform4f
KEYS = ("integrator.pose_rotation", "integrator.pose_translation")
TRUE_ROTATION, TRUE_TRANSLATION = np.array([0.08, -0.05, 0.12]), np.array([0.03, -0.04, 0.02])


def view(eye):
    return mi.load_dict({"type": "perspective", "fov": 40, "to_world": T().look_at(eye, [0, 0, 0], [0, 0, 1]),
                         "film": {"type": "hdrfilm", "width": 40, "height": 40, "rfilter": {"type": "box"}},
                         "sampler": {"type": "stratified", "sample_count": 1, "jitter": False}})


def scene(data, rotation, translation):
    tf = transfer.Piecewise(colour=[(0.0, (0.0, 0.0, 0.0))], opacity=[(0.0, 0.0), (1.0, 12.0)])
    return mi.load_dict({"type": "scene", "volume": classified_volume(data, tf, value_range=(0.0, 1.0)),
                         "integrator": {"type": "raymarch", "jitter": False, "pose_rotation": list(rotation),
                                        "pose_translation": list(translation)},
                         "env": {"type": "constant"}})


def pose_error(params) -> tuple[float, float]:
    rotation = np.array(params[KEYS[0]], np.float64).ravel()
    translation = np.array(params[KEYS[1]], np.float64).ravel()
    R = rotation_matrix_np(rotation) @ rotation_matrix_np(TRUE_ROTATION).T
    degrees = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    return degrees, float(100.0 * np.linalg.norm(translation - TRUE_TRANSLATION) / 2.0)


def fit(data, views, refs, start_rotation, start_translation, iterations):
    sc = scene(data, start_rotation, start_translation)
    params = mi.traverse(sc)
    opt = mi.ad.Adam(lr=0.02)
    for key in KEYS:
        opt[key] = params[key]
    params.update(opt)
    history = {"loss": [], "degrees": [], "percent": [], "seconds": []}
    for it in range(iterations):
        t0 = time.perf_counter()
        loss = 0.0
        for sensor, ref in zip(views, refs):
            value = dr.mean(dr.square(mi.render(sc, params, sensor=sensor, seed=it) - ref))
            dr.backward(value)
            loss += float(value.array[0])
        opt.step()
        params.update(opt)
        dr.sync_thread()
        history["seconds"].append(time.perf_counter() - t0)
        degrees, percent = pose_error(params)
        history["loss"].append(loss / len(views))
        history["degrees"].append(degrees)
        history["percent"].append(percent)
    return history


def plot(path, fits):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for k, h in enumerate(fits):
        x = np.arange(1, len(h["loss"]) + 1)
        for ax, key in zip(axes, ("loss", "degrees", "percent")):
            ax.semilogy(x, np.maximum(h[key], 1e-12), label=f"start {k + 1}")
    for ax, title, bound in zip(axes, ("loss (MSE, two views)", "rotation error (°)", "translation error (% of box)"),
                                (None, 0.5, 0.5)):
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        if bound:
            ax.axhline(bound, color="k", lw=0.8, ls="--")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/inverse_registration.json"))
    ap.add_argument("--plot", default=str(ROOT / "docs/inverse_registration.png"))
    args = ap.parse_args(argv)
    data = np.pad(ct_like(28), 2)
    views = [view([3.0, 0.0, 0.4]), view([0.0, 3.0, 0.4])]
    target = scene(data, TRUE_ROTATION, TRUE_TRANSLATION)
    refs = [mi.render(target, sensor=v) for v in views]
    rng = np.random.default_rng(0)
    fits = []
    for _ in range(args.starts):
        axis, direction = rng.normal(size=3), rng.normal(size=3)
        start_rotation = TRUE_ROTATION + np.radians(10.0) * axis / np.linalg.norm(axis)
        start_translation = TRUE_TRANSLATION + 0.2 * direction / np.linalg.norm(direction)
        fits.append(fit(data, views, refs, start_rotation, start_translation, args.iterations))
    results = {"machine": describe(), "iterations": args.iterations, "fits": fits,
               "seconds_per_iteration": statistics.median(s for h in fits for s in h["seconds"][3:]),
               "iterations_to_target": [next((i + 1 for i, (d, p) in enumerate(zip(h["degrees"], h["percent"]))
                                              if d <= 0.5 and p <= 0.5), None) for h in fits],
               "final": [(h["degrees"][-1], h["percent"][-1]) for h in fits]}
    Path(args.out).write_text(json.dumps(results, indent=1))
    plot(args.plot, fits)
    print(json.dumps({k: results[k] for k in ("seconds_per_iteration", "iterations_to_target", "final")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
