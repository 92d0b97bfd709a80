"""Chosen rays through the ``raymarch`` integrator, without a sensor or a film.

:func:`march_rays` hands the scene's integrator a batch of rays ``o + t·d`` given as
numpy arrays and returns what its ``sample()`` computes for each: radiance and AOVs.
The tests check single rays against closed forms and the float64 reference with it,
and the benchmarks measure the error of single jittered rays (no pixel filter, no
sub-pixel error) with it::

    import mitsuba as mi
    import numpy as np
    mi.set_variant("llvm_ad_rgb")
    import mitvol
    from mitvol.integrators.rays import march_rays

    scene = mi.load_file("scenes/heterogeneous_box.xml")
    o = np.array([[0.0, 0.0, -4.0], [0.3, 0.2, -4.0]])        # (n, 3) origins
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])          # (n, 3) unit directions
    L, aovs = march_rays(scene, o, d, seed=0)                 # L: (n, 3) float32

Not a plugin: nothing here is registered or read from a scene file.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def march_rays(scene: mi.Scene, o: np.ndarray, d: np.ndarray, seed: int = 0) -> tuple[np.ndarray, list]:
    """Radiance and AOVs of ``scene``'s ``raymarch`` integrator along the rays ``o + t·d``.

    ``o``, ``d``: ``(n, 3)`` arrays (any float type) of origins and *unit* directions,
    rounded to float32 as they are (normalise ``d`` first; for a float64 reference
    that must see exactly the rays marched, round both to float32 before comparing).
    ``seed`` seeds an ``independent`` sampler of ``n`` lanes: one jitter offset per
    ray, independent between rays and between seeds (it matters only with jitter on).

    The integrator resolves the scene's volumes and its default step first
    (``prepare_scene``, as a render does). Returns the radiance as an ``(n, C)``
    float32 array (``C = 3`` in an RGB variant) and the integrator's AOVs as a list
    of ``(n,)`` float32 arrays, in the order of its ``aovs`` parameter.
    """
    integrator = scene.integrator()
    integrator.prepare_scene(scene)
    n = len(o)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.ascontiguousarray(o[:, i], np.float32)) for i in range(3)]),
                   mi.Vector3f(*[mi.Float(np.ascontiguousarray(d[:, i], np.float32)) for i in range(3)]))
    L, _, aovs, _ = integrator.sample(dr.ADMode.Primal, scene, sampler, ray, None, None, mi.Bool(True))
    dr.eval(L, aovs)
    return np.array(L).T.reshape(n, -1), [np.array(a) for a in aovs]
