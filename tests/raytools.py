"""Rays in, radiance out: driving the ``raymarch`` integrator with chosen rays (through
the package's :func:`mitvol.integrators.rays.march_rays`), and float64 geometry to
check it against."""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from mitvol.integrators.rays import march_rays
from mitvol.reference import box_chord

T = mi.ScalarTransform4f


def box_scene(medium: dict, to_world=None, integrator=None, extra=None, background=1.0) -> mi.Scene:
    """A scene with one cube volume and a constant environment."""
    scene = {
        "type": "scene",
        "integrator": integrator or {"type": "raymarch", "jitter": False},
        "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium,
                "to_world": to_world if to_world is not None else T()},
    }
    if background is not None:
        scene["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": background}}
    scene.update(extra or {})
    return mi.load_dict(scene)


def march(scene: mi.Scene, o: np.ndarray, d: np.ndarray, seed: int = 0):
    """Radiance and AOVs of the scene's integrator along rays ``o + t·d`` (n×3 arrays),
    the directions normalised and both rounded to float32 first (:func:`float32_rays`):
    :func:`mitvol.integrators.rays.march_rays` on exactly the rays a float64 reference sees."""
    return march_rays(scene, *float32_rays(o, d), seed)


def float32_rays(o, d):
    """Origins and unit directions rounded to float32 (returned as float64), so that a
    float64 reference sees exactly the rays the renderer marches."""
    d = np.asarray(d, np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return (np.asarray(o, np.float32).astype(np.float64), d.astype(np.float32).astype(np.float64))


def slab_chord(to_world: np.ndarray, o: np.ndarray, d: np.ndarray, t_max=np.inf) -> np.ndarray:
    """Float64 length of each ray's path inside the box ``to_world·[-1, 1]³``, from
    t ≥ 0 to t_max (the float64 slab test of :mod:`mitvol.reference`)."""
    t_enter, t_exit, hit = box_chord(o, d / np.linalg.norm(d, axis=1, keepdims=True), to_world)
    chord = np.minimum(t_exit, t_max) - np.maximum(t_enter, 0.0)
    return np.where(hit, np.maximum(chord, 0.0), 0.0)


def rays_through_box(to_world: np.ndarray, n: int, rng, distance=4.0):
    """Rays from random points on a sphere around the box towards random points inside it."""
    to_world = np.asarray(to_world, np.float64)
    centre = to_world[:3, 3]
    size = np.linalg.norm(to_world[:3, :3], axis=0).max()
    u = rng.normal(size=(n, 3))
    o = centre + distance * size * u / np.linalg.norm(u, axis=1, keepdims=True)
    target = rng.uniform(-1.2, 1.2, size=(n, 3)) @ to_world[:3, :3].T + centre
    return float32_rays(o, target - o)


def to_matrix(t: mi.ScalarTransform4f) -> np.ndarray:
    return np.array(t.matrix, np.float64)


def chord_sensitivity(to_world: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """How much each chord moves when the ray origin moves by a few float32 ulps.

    Near-grazing rays are ill-conditioned: a float32 renderer cannot do better than
    this, so tests add it to their tolerance (it is negligible for most rays).
    """
    base = slab_chord(to_world, o, d)
    delta = 4 * np.spacing(np.float32(np.abs(o).max())).astype(np.float64)
    worst = np.zeros(len(o))
    for axis in range(3):
        for sign in (-1.0, 1.0):
            shifted = o.copy()
            shifted[:, axis] += sign * delta
            worst = np.maximum(worst, np.abs(slab_chord(to_world, shifted, d) - base))
    return worst


def interior_pixels(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3×3 neighbourhood agrees: all but the silhouette's boundary pixels."""
    m = np.pad(mask, 1, mode="edge")
    stack = [m[1 + dy:m.shape[0] - 1 + dy, 1 + dx:m.shape[1] - 1 + dx]
             for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    return np.all(stack == mask[None], axis=0)
