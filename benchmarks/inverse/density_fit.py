"""Mitsuba's volume-optimisation tutorial, small, with ``raymarch`` against ``prbvolpath``.

The core loop of Mitsuba's "Volumetric inverse rendering" tutorial: a 16³ grid of
extinction, fitted with ``mi.ad.Adam`` (lr 0.02, start 0.002 everywhere, clamped to
[1e-6, 1] after every step) to reference views by the mean squared error, 8 samples
per pixel and ``seed=it`` per iteration, one ``dr.backward`` per view, run with only
the integrator's name changed (docs/inverse.md shows the same loop). What differs from
the tutorial, and why:

* the volume: no package ships the tutorial's ``volume.vol``; the stand-in is
  ``scenes/data/blobs_32.vol`` (two Gaussian blobs, 32³) scaled to a largest value of
  0.2 (with the tutorial's ``scale`` 40: an extinction up to 8 per unit length, a
  largest optical depth through the 2-unit box of about 5);
* albedo 0: ``raymarch`` renders absorption and emission, not scattering (the
  tutorial's medium scatters with the default albedo 0.75);
* three 64² views (the tutorial has five), 40 iterations;
* the start: the tutorial's 0.002 times a random factor in [0.5, 1.5] per voxel. From
  the uniform 0.002 ``prbvolpath`` gets no gradient at all at albedo 0 (measured here:
  ``uniform_start_prbvolpath_max_gradient``): its derivatives flow through real
  scattering (``σ_s = 0``) and null collisions, weighted by ``σ_n = σ̄ - σ_t``, which
  is 0 where the grid equals its majorant, i.e. everywhere in a uniform grid.

The references are rendered by ``prbvolpath`` at ``--ref-spp`` samples per pixel from
the 32³ target, as the tutorial renders them; both fits chase the same images. What is
reported per integrator: the time per iteration (median over the iterations after the
first 3, which compile; every iteration evaluated to the end with ``dr.sync_thread``),
the loss each iteration sees (its own noisy estimate), and, to compare the two fits on
equal terms, the final grid rendered by one evaluator (``raymarch`` at a quarter of a
32³ voxel, jittered, 64 samples per pixel) against the references, and the fitted grid
against the target averaged to 16³ (relative RMS error, correlation).

    python benchmarks/inverse/density_fit.py [--iterations 40] [--ref-spp 1024]

Writes ``docs/benchmarks/inverse_density_fit.json`` and the loss curves
``docs/inverse_density_fit.png``; prints the table docs/inverse.md quotes.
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

from benchmarks.common.machine import describe, markdown  # noqa: E402

T = mi.ScalarTransform4f
KEY = "object.interior_medium.sigma_t.data"
V_RES = 16
RES = 64
SCALE = 40.0                 # the tutorial's
PEAK = 0.2                   # the target's largest value: σ up to 8 per unit length


def target_grid() -> np.ndarray:
    blobs = mitvol.io.load(str(ROOT / "scenes/data/blobs_32.vol")).data.astype(np.float64)
    return PEAK * blobs / blobs.max()                # (z, y, x) in [0, PEAK]


def sensors(res=RES):
    return [mi.load_dict({
        "type": "perspective", "fov": 45,
        "to_world": T().rotate([0, 0, 1], angle).look_at(origin=[0, -4, 1.5], target=[0, 0, 0], up=[0, 0, 1]),
        "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": 8}}) for angle in (0.0, 120.0, 240.0)]


def scene_dict(integrator: dict, grid: np.ndarray) -> dict:
    return {
        "type": "scene",
        "integrator": integrator,
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": SCALE,
                                "sigma_t": {"type": "gridvolume",
                                            "grid": mi.VolumeGrid(grid[..., None].astype(np.float32)),
                                            "to_world": T().translate(-1).scale(2.0)}}},
        "emitter": {"type": "constant"},
    }


def start_grid() -> np.ndarray:
    """The tutorial's 0.002, times a random factor in [0.5, 1.5] per voxel: from a
    uniform grid prbvolpath gets no gradient at albedo 0 (see the module docstring)."""
    return 0.002 * np.random.default_rng(0).uniform(0.5, 1.5, (V_RES,) * 3)


def fit(integrator: dict, views, refs, iterations: int, every: int = 5):
    """The tutorial's loop. Returns the loss each iteration sees, the seconds of each
    iteration and the grid after every ``every`` iterations (``{iteration: grid}``)."""
    scene = mi.load_dict(scene_dict(integrator, start_grid()))
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.02)
    opt[KEY] = params[KEY]
    params.update(opt)
    losses, seconds, grids = [], [], {}
    for it in range(iterations):
        start = time.perf_counter()
        total_loss = 0.0
        for sensor, ref in zip(views, refs):
            img = mi.render(scene, params, sensor=sensor, spp=8, seed=it)
            loss = dr.mean(dr.square(img - ref))
            dr.backward(loss)
            total_loss += float(loss.array[0])
        opt.step()
        opt[KEY] = dr.clip(opt[KEY], 1e-6, 1.0)     # non-negative density, the tutorial's bound
        params.update(opt)
        dr.sync_thread()
        seconds.append(time.perf_counter() - start)
        losses.append(total_loss / len(views))
        if (it + 1) % every == 0:
            grids[it + 1] = np.array(params[KEY], np.float64)[..., 0]
    return losses, seconds, grids


def uniform_start_gradient(views, refs) -> float:
    """The largest |dloss/dvoxel| of prbvolpath's first iteration from the tutorial's
    uniform start (0 at albedo 0)."""
    scene = mi.load_dict(scene_dict({"type": "prbvolpath"}, np.full((V_RES,) * 3, 0.002)))
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    for sensor, ref in zip(views, refs):
        dr.backward(dr.mean(dr.square(mi.render(scene, params, sensor=sensor, spp=8, seed=0) - ref)))
    return float(np.abs(np.array(dr.grad(params[KEY]))).max())


def evaluate(grid: np.ndarray, views, refs) -> float:
    """Mean squared error of ``grid``'s views against the references, all rendered by one
    evaluator (raymarch, a quarter of a 32³ voxel, jitter, 64 samples per pixel)."""
    scene = mi.load_dict(scene_dict({"type": "raymarch", "step_size": 2.0 / 32 / 4}, grid))
    errors = [float(np.mean((np.array(mi.render(scene, sensor=s, spp=64, seed=99)) - np.array(r)) ** 2))
              for s, r in zip(views, refs)]
    return float(np.mean(errors))


def grid_error(grid: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Relative RMS error and correlation against the target averaged to the fit's 16³."""
    n = target.shape[0] // grid.shape[0]
    coarse = target.reshape(grid.shape[0], n, grid.shape[1], n, grid.shape[2], n).mean(axis=(1, 3, 5))
    rms = float(np.linalg.norm(grid - coarse) / np.linalg.norm(coarse))
    return rms, float(np.corrcoef(grid.ravel(), coarse.ravel())[0, 1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--raymarch-iterations", type=int, default=200,
                    help="raymarch goes on (about prbvolpath's time for --iterations)")
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/inverse_density_fit.json"))
    ap.add_argument("--plot", default=str(ROOT / "docs/inverse_density_fit.png"))
    args = ap.parse_args(argv)

    target = target_grid()
    views = sensors()
    ref_scene = mi.load_dict(scene_dict({"type": "prbvolpath"}, target))
    start = time.perf_counter()
    refs = [mi.render(ref_scene, sensor=s, spp=args.ref_spp, seed=1000 + i) for i, s in enumerate(views)]
    dr.sync_thread()
    ref_seconds = time.perf_counter() - start

    results = {"machine": describe(), "iterations": args.iterations, "ref_spp": args.ref_spp,
               "ref_seconds": ref_seconds, "fits": {},
               "uniform_start_prbvolpath_max_gradient": uniform_start_gradient(views, refs)}
    for name, iterations in (("raymarch", args.raymarch_iterations), ("prbvolpath", args.iterations)):
        losses, seconds, grids = fit({"type": name}, views, refs, iterations)
        curve = {it: evaluate(grid, views, refs) for it, grid in grids.items()}
        final = grids[args.iterations]
        rms, corr = grid_error(final, target)
        results["fits"][name] = {
            "losses": losses, "seconds": seconds,
            "seconds_per_iteration": statistics.median(seconds[3:]), "first_iterations_s": seconds[:3],
            "evaluated_mse": {str(k): v for k, v in curve.items()},
            "final_mse": curve[args.iterations], "start_mse": evaluate(start_grid(), views, refs),
            "grid_relative_rms": rms, "grid_correlation": corr}
        if iterations > args.iterations:
            last = grids[iterations]
            results["fits"][name].update(longest=iterations, longest_mse=curve[iterations],
                                         longest_grid_relative_rms=grid_error(last, target)[0],
                                         longest_grid_correlation=grid_error(last, target)[1])
    results["target_16_mse"] = evaluate(target.reshape(V_RES, 2, V_RES, 2, V_RES, 2).mean(axis=(1, 3, 5)), views, refs)
    Path(args.out).write_text(json.dumps(results, indent=1))

    rm, pv = results["fits"]["raymarch"], results["fits"]["prbvolpath"]
    print(markdown(results["machine"]))
    print(f"references: prbvolpath, {args.ref_spp} spp, {ref_seconds:.1f} s; prbvolpath's largest gradient "
          f"from the uniform start: {results['uniform_start_prbvolpath_max_gradient']}")
    print("| integrator | s / iteration | first 3 iterations (s) | loss seen, first → last | "
          f"evaluated MSE, start → {args.iterations} it. | grid rel. RMS error | grid correlation |")
    print("|---|---|---|---|---|---|---|")
    for name, r in (("raymarch", rm), ("prbvolpath", pv)):
        print(f"| `{name}` | {r['seconds_per_iteration']:.3f} | {', '.join(f'{s:.2f}' for s in r['first_iterations_s'])} | "
              f"{r['losses'][0]:.4g} → {r['losses'][args.iterations - 1]:.4g} | {r['start_mse']:.4g} → {r['final_mse']:.4g} | "
              f"{r['grid_relative_rms']:.3f} | {r['grid_correlation']:.3f} |")
    print(f"time per iteration: prbvolpath / raymarch = {pv['seconds_per_iteration'] / rm['seconds_per_iteration']:.1f}; "
          f"evaluated MSE after {args.iterations} iterations: prbvolpath / raymarch = {pv['final_mse'] / rm['final_mse']:.2f}")
    if "longest" in rm:
        reach = min((int(k) for k, v in rm["evaluated_mse"].items() if v <= pv["final_mse"]), default=None)
        print(f"raymarch after {rm['longest']} iterations ({sum(rm['seconds']):.1f} s; prbvolpath's {args.iterations}: "
              f"{sum(pv['seconds']):.1f} s): evaluated MSE {rm['longest_mse']:.4g}, grid rel. RMS "
              f"{rm['longest_grid_relative_rms']:.3f}, correlation {rm['longest_grid_correlation']:.3f}; "
              f"prbvolpath's {args.iterations}-iteration MSE reached at iteration {reach} "
              f"({sum(rm['seconds'][:reach]) if reach else float('nan'):.1f} s)")
    print(f"the target averaged to 16³: evaluated MSE {results['target_16_mse']:.3g}")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    for name, r in (("raymarch", rm), ("prbvolpath", pv)):
        ax.semilogy(np.arange(1, len(r["losses"]) + 1), r["losses"],
                    label=f"{name} ({r['seconds_per_iteration'] * 1000:.0f} ms / iteration)")
        elapsed = np.cumsum(r["seconds"])
        its = sorted(int(k) for k in r["evaluated_mse"])
        bx.semilogy([elapsed[k - 1] for k in its], [r["evaluated_mse"][str(k)] for k in its], "o-", ms=3, label=name)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss the iteration sees (MSE, 8 spp)")
    ax.set_title("16³ density fit, three 64² views")
    ax.legend()
    bx.axhline(results["target_16_mse"], color="grey", lw=0.8, ls="--", label="target averaged to 16³")
    bx.set_xlabel("seconds")
    bx.set_ylabel("evaluated MSE (one evaluator)")
    bx.set_title("error against time")
    bx.legend()
    fig.tight_layout()
    fig.savefig(args.plot)
    print(f"wrote {args.out} and {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
