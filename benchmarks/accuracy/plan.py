"""What a benchmark run measures: the full plan (the committed results, well under
20 minutes on two cores) and the quick one (a CI smoke run, under two minutes).

Step sizes are given as multiples of each scene's default step (half its smallest
voxel), so that every scene is swept over the same range in voxels: from four voxels
down to a sixteenth of one.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Plan:
    name: str
    width: int                       # image side of the error sweeps (square images)
    step_factors: tuple              # jitter off, × the default step
    jitter_spp: tuple                # jitter on: samples per pixel (stratified: powers of 4)
    jitter_step_factors: tuple
    thresholds: tuple                # early termination (1.0: none), at the default step
    volpath_spp: tuple
    per_ray_seeds: int               # jittered single rays: independent offsets per ray
    grid_override: dict              # scene -> grid resolution, where not the scene's own
    image_widths: tuple              # time against image size
    step_count_width: int            # time against steps per ray
    step_count_factors: tuple
    grid_resolutions: tuple          # time and memory against grid resolution (subprocesses)
    grid_width: int
    grid_fixed_step: float
    compile_scenes: tuple | None     # cold-compile probes (None: every scene)


FULL = Plan(
    name="full",
    width=128,
    step_factors=(8, 4, 2, 1, 1 / 2, 1 / 4, 1 / 8),
    jitter_spp=(1, 4, 16, 64),
    jitter_step_factors=(4, 2, 1, 1 / 2, 1 / 4),
    thresholds=(0.9, 0.95, 0.99, 0.999, 0.9999, 1.0),
    volpath_spp=(1, 4, 16, 64, 256, 1024, 4096),
    per_ray_seeds=4,
    grid_override={},
    image_widths=(128, 256, 512, 1024),
    step_count_width=256,
    step_count_factors=(4, 2, 1, 1 / 2, 1 / 4, 1 / 8, 1 / 16, 1 / 32),
    grid_resolutions=(64, 128, 256, 512),
    grid_width=256,
    grid_fixed_step=1 / 256,
    compile_scenes=None,
)

QUICK = Plan(
    name="quick",
    width=32,
    step_factors=(4, 2, 1, 1 / 2, 1 / 4),
    jitter_spp=(1, 4),
    jitter_step_factors=(2, 1 / 2),
    thresholds=(0.9, 0.99, 1.0),
    volpath_spp=(4, 16, 64),
    per_ray_seeds=8,
    grid_override={"ct_like": 64},
    image_widths=(32, 64),
    step_count_width=32,
    step_count_factors=(2, 1 / 2),
    grid_resolutions=(32, 48),
    grid_width=32,
    grid_fixed_step=1 / 32,
    compile_scenes=("transmittance",),
)

PLANS = {"full": FULL, "quick": QUICK}
