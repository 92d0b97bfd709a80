"""The measured sweeps: each point is one render configuration, timed and compared
with the float64 reference.

* :func:`raymarch_steps`: ``raymarch`` over step sizes, jitter off (one sample at each
  pixel centre, compared with the pixel-centre reference) or on at ``spp`` samples
  per pixel (``stratified`` sampler, jittered: compared with the pixel average);
* :func:`raymarch_thresholds`: over the early-termination threshold, jitter off;
* :func:`volpath_spp`: ``volpath`` over samples per pixel (``stratified``), against
  the pixel average; transmittance scenes only (Mitsuba 3.9's media do not emit);
* :func:`jitter_per_ray`: the error of single jittered rays through the pixel centres
  (no sub-pixel error, marched by :func:`mitvol.integrators.rays.march_rays`), whose
  RMS is the first-order error of jittered marching.

Every timed point is a row (a dict) of the same columns, see :data:`COLUMNS`. Step
sizes and thresholds change through ``mi.traverse`` (opaque values: no new kernel), so
only the first point of a sweep compiles; its ``compile_s`` is the JIT's share.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from mitvol.integrators.rays import march_rays

from benchmarks.common.timing import time_render

#: Columns of a sweep row, in CSV order.
COLUMNS = ("scene", "kind", "method", "sweep", "jitter", "spp", "step_size", "opacity_threshold", "reference",
           "width", "rmse", "max_error", "wall_s", "wall_min_s", "exec_s", "first_wall_s", "compile_s",
           "kernels_compiled", "kernels_from_disk", "runs", "samples", "samples_per_s", "mean_steps",
           "steps_per_s", "ert_delta_max", "ert_bound")

CENTRE_SAMPLER = {"type": "stratified", "sample_count": 1, "jitter": False}
#: volpath: null collisions in the heterogeneous media need a deep path (as the shipped scenes).
VOLPATH = {"type": "volpath", "max_depth": 1000}


def _raymarch(step, jitter, threshold=1.0, aovs=None):
    d = {"type": "raymarch", "step_size": float(step), "jitter": bool(jitter), "opacity_threshold": float(threshold)}
    if aovs:
        d["aovs"] = aovs
    return d


def _row(scene, method, sweep, ref, width, timing, err, **extra) -> dict:
    row = dict.fromkeys(COLUMNS)
    row.update(scene=scene.name, kind=scene.kind, method=method, sweep=sweep, reference=ref.kind, width=width,
               **err, **{k: timing[k] for k in COLUMNS if k in timing}, **extra)
    return row


def _set(params, **values):
    for key, value in values.items():
        params[f"integrator.{key}"] = value
    params.update()


def mean_steps(scene, width: int, steps, threshold: float = 1.0, mask=None) -> list[float]:
    """Mean number of marching steps per covered pixel (the ``steps`` AOV, jitter off)
    at each step size: a separate, untimed render (the AOV changes the kernel)."""
    s = scene.load(_raymarch(steps[0], False, threshold, "n:steps"), CENTRE_SAMPLER, width)
    params = mi.traverse(s)
    out = []
    for h in steps:
        _set(params, step_size=float(h))
        n = np.array(mi.render(s))[..., -1]
        out.append(float(n[mask].mean() if mask is not None else n.mean()))
    return out


def raymarch_steps(scene, ref, width: int, steps, jitter: bool = False, spp: int = 1, progress=None) -> list[dict]:
    """``raymarch`` at each step size of ``steps``; jitter off: pixel centres, 1 spp."""
    sampler = {"type": "stratified", "sample_count": int(spp), "jitter": True} if jitter else CENTRE_SAMPLER
    s = scene.load(_raymarch(steps[0], jitter), sampler, width)
    params = mi.traverse(s)
    counts = mean_steps(scene, width, steps, mask=ref.mask) if not jitter else [None] * len(steps)
    rows = []
    for h, n in zip(steps, counts):
        _set(params, step_size=float(h))
        image, t = time_render(s, runs=None, spp=spp if jitter else 0)
        row = _row(scene, "raymarch", "step", ref, width, t, ref.error(image), jitter=jitter, spp=spp,
                   step_size=float(h), opacity_threshold=1.0)
        if n is not None:
            row.update(mean_steps=n, steps_per_s=n * ref.mask.sum() / t["wall_s"])
        rows.append(row)
        if progress:
            progress.update()
    return rows


def raymarch_thresholds(scene, ref, width: int, step: float, thresholds, progress=None) -> list[dict]:
    """``raymarch`` (jitter off) at each early-termination threshold, with the largest
    change it makes against no termination (``ert_delta_max``) and the bound the
    integrator documents for it, ``(1 − threshold)·max(c, L_bg)`` (``ert_bound``)."""
    s = scene.load(_raymarch(step, False, 1.0), CENTRE_SAMPLER, width)
    params = mi.traverse(s)
    _set(params, opacity_threshold=1.0)
    full = np.array(mi.render(s), np.float64)
    brightest = max(max(scene.background), scene.max_colour)
    counts = {}
    rows = []
    for thr in thresholds:
        counts[thr] = mean_steps(scene, width, [step], thr, ref.mask)[0]
        _set(params, opacity_threshold=float(thr))
        image, t = time_render(s, runs=None)
        delta = float(np.abs(np.asarray(image, np.float64) - full).max())
        rows.append(_row(scene, "raymarch", "threshold", ref, width, t, ref.error(image), jitter=False, spp=1,
                         step_size=float(step), opacity_threshold=float(thr), mean_steps=counts[thr],
                         steps_per_s=counts[thr] * ref.mask.sum() / t["wall_s"],
                         ert_delta_max=delta, ert_bound=(1.0 - thr) * brightest))
        if progress:
            progress.update()
    return rows


def volpath_spp(scene, ref, width: int, spps, progress=None) -> list[dict]:
    """``volpath`` at each sample count (``stratified`` sampler, rounded by Mitsuba to
    powers of 4), against the pixel-average reference."""
    if scene.kind != "transmittance":
        raise ValueError(f"scene {scene.name!r} emits: volpath renders transmittance scenes only")
    rows = []
    for spp in spps:
        s = scene.load(VOLPATH, {"type": "stratified", "sample_count": int(spp)}, width)
        image, t = time_render(s, runs=None, spp=int(spp), budget_s=2.0)
        rows.append(_row(scene, "volpath", "spp", ref, width, t, ref.error(image), jitter=None, spp=int(spp)))
        if progress:
            progress.update()
    return rows


def jitter_per_ray(scene, ref, width: int, steps, seeds: int = 4) -> list[dict]:
    """RMS error of single jittered rays through the pixel centres, over the covered
    pixels and ``seeds`` independent offsets, at each step size (untimed)."""
    o, d = scene.rays(width)
    mask = ref.mask.ravel()
    o, d, L = o.reshape(-1, 3)[mask], d.reshape(-1, 3)[mask], ref.L.reshape(-1, 3)[mask]
    s = scene.load(_raymarch(steps[0], True), CENTRE_SAMPLER, width)
    params = mi.traverse(s)
    rows = []
    for h in steps:
        _set(params, step_size=float(h))
        e = np.concatenate([march_rays(s, o, d, seed)[0].astype(np.float64) - L for seed in range(seeds)])
        rows.append({"scene": scene.name, "step_size": float(h), "rms_per_ray": float(np.sqrt(np.mean(e * e))),
                     "rays": int(len(e))})
    return rows
