"""How ``raymarch``'s time grows: with the image size, the number of steps per ray and
the grid resolution, and how its peak memory grows with the grid resolution.

All on the Marschner–Lobb scene with jitter off and no early termination, so that
every ray marches its whole chord and the work is known. Image size and step count
are timed in this process, each series against its own first point (ratios within
one process are robust to the load other processes put on the machine); each grid
resolution runs in a process of its own (:mod:`grid_probe`) for its peak memory.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mitsuba as mi
import numpy as np

from benchmarks.accuracy import scenes
from benchmarks.accuracy.sweeps import CENTRE_SAMPLER, mean_steps
from benchmarks.common.timing import time_render

SCENE = "marschner_lobb"
HERE = Path(__file__).resolve().parent


def image_sizes(widths, step: float, progress=None) -> list[dict]:
    """Time per image of ``width²`` pixels at a fixed step."""
    scene = scenes.make(SCENE)
    rows = []
    for w in widths:
        s = scene.load({"type": "raymarch", "jitter": False, "step_size": step, "opacity_threshold": 1.0},
                       CENTRE_SAMPLER, w)
        _, t = time_render(s, runs=None)
        rows.append({"width": w, "pixels": w * w, "step_size": step, **_times(t)})
        if progress:
            progress.update()
    return _ratios(rows)


def step_counts(width: int, steps, progress=None) -> list[dict]:
    """Time per image against the mean number of steps per covered pixel."""
    scene = scenes.make(SCENE)
    s = scene.load({"type": "raymarch", "jitter": False, "step_size": steps[0], "opacity_threshold": 1.0},
                   CENTRE_SAMPLER, width)
    params = mi.traverse(s)
    o, d = scene.rays(width)
    from mitvol import reference as R
    covered = R.box_chord(o, d, scene.to_world)[2]
    counts = mean_steps(scene, width, steps, mask=covered)
    rows = []
    for h, n in zip(steps, counts):
        params["integrator.step_size"] = float(h)
        params.update()
        _, t = time_render(s, runs=None)
        rows.append({"width": width, "step_size": float(h), "mean_steps": n, "covered_pixels": int(covered.sum()),
                     "ns_per_step": 1e9 * t["wall_s"] / (n * covered.sum()), **_times(t)})
        if progress:
            progress.update()
    return _ratios(rows)


def grid_resolutions(resolutions, width: int, fixed_step: float, progress=None) -> list[dict]:
    """One :mod:`grid_probe` process per resolution: times at a fixed step and at half a
    voxel, peak resident memory, and the 64³ baseline timed in the same process."""
    rows = []
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    for n in resolutions:
        run = subprocess.run([sys.executable, str(HERE / "grid_probe.py"), str(n), str(width), repr(fixed_step)],
                             capture_output=True, text=True, env=env, timeout=600)
        if run.returncode != 0:
            raise RuntimeError(f"grid_probe.py {n} failed:\n{run.stderr[-3000:]}")
        r = json.loads(run.stdout.strip().splitlines()[-1])
        r["fixed_ratio_to_64"] = r["fixed"]["wall_s"] / r["baseline_64"]["wall_s"]
        r["half_voxel_ratio_to_64"] = r["half_voxel"]["wall_s"] / r["baseline_64"]["wall_s"]
        r["render_mib"] = r["peak_mib"] - r["baseline_mib"]
        r["bytes_per_voxel"] = r["render_mib"] * 2**20 / n**3
        rows.append(r)
        if progress:
            progress.update()
    return rows


def _times(t: dict) -> dict:
    return {k: t[k] for k in ("wall_s", "wall_min_s", "exec_s", "compile_s", "runs", "samples_per_s")}


def _ratios(rows):
    for r in rows:
        r["ratio_to_first"] = r["wall_s"] / rows[0]["wall_s"]
    return rows


def default_step_range(n: int = 64, halvings: int = 7) -> np.ndarray:
    """Steps from two voxels down by halvings (box side 2, ``n`` voxels)."""
    return (4.0 / n) / 2.0 ** np.arange(halvings)
