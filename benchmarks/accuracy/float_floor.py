"""The float32 floor of ``raymarch``: its error on long rays where the midpoint rule
itself is exact (a constant medium), against the float64 reference, as the number of
steps per ray grows. ``tolerance`` refuses requests below the largest value measured
(:data:`mitvol.integrators.tolerance.FLOAT32_FLOOR`).

    python -m benchmarks.accuracy.float_floor
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mitvol  # noqa: E402,F401
from mitvol import reference as R  # noqa: E402
from mitvol.integrators.rays import march_rays  # noqa: E402
from mitvol.io.scene_dict import classified_volume  # noqa: E402
from mitvol.transfer import Piecewise  # noqa: E402

LENGTH = 8.0                                  # the box's long side
COLOUR = (0.9, 0.5, 0.2)


def floor(steps: int, tau: float, n_rays: int = 256, seed: int = 1) -> float:
    """Max error over ``n_rays`` rays along a ``LENGTH``-long constant box of optical
    depth ``tau`` end to end, marched in ``steps`` steps."""
    box = np.diag([LENGTH / 2, 0.25, 0.25, 1.0])
    data = np.full((4, 4, 64), 0.5, np.float32)
    sigma = tau / LENGTH
    tf = Piecewise(colour=[(0.0, COLOUR), (1.0, COLOUR)], opacity=[(0.0, sigma), (1.0, sigma)])
    scene = mi.load_dict({"type": "scene",
                          "integrator": {"type": "raymarch", "jitter": False, "opacity_threshold": 1.0,
                                         "step_size": LENGTH / steps},
                          "box": classified_volume(data, tf, box, (0.0, 1.0)),
                          "env": {"type": "constant", "radiance": 1.0}})
    rng = np.random.default_rng(seed)
    o = np.column_stack([np.full(n_rays, -LENGTH), rng.uniform(-0.2, 0.2, (n_rays, 2))])
    target = np.column_stack([np.full(n_rays, LENGTH), rng.uniform(-0.2, 0.2, (n_rays, 2))])
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o, d = o.astype(np.float32).astype(np.float64), d.astype(np.float32).astype(np.float64)
    L, _ = march_rays(scene, o, d)
    tf_ref = R.TransferFunction([0.0, 1.0], [sigma, sigma], [0.0, 1.0], [COLOUR, COLOUR])
    ref = R.integrate(R.ClassifiedMedium(data, box, tf_ref, (0.0, 1.0)), o, d, 1.0)
    return float(np.abs(L - ref.L).max())


def main():
    print("steps per ray | optical depth | max error")
    worst = 0.0
    for steps in (1_000, 3_000, 10_000, 30_000, 90_000):
        for tau in (0.5, 3.0, 10.0):
            e = floor(steps, tau)
            worst = max(worst, e)
            print(f"{steps:>13,} | {tau:>13} | {e:.2e}")
    print(f"largest: {worst:.2e}")


if __name__ == "__main__":
    main()
