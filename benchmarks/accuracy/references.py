"""Reference images of a benchmark scene from :mod:`mitvol.reference` (float64), and
the error of a render against them.

Two references per scene, for the two kinds of render compared:

* **pixel centres** (:func:`centre`): one ray through each pixel's centre. A render
  with the ``stratified`` sampler at one sample, jitter off, and a ``box`` filter
  samples exactly there, so it is compared pixel by pixel with no sub-pixel error.
* **pixel averages** (:func:`pixel_average`): the mean over the pixel's area, by
  ``n × n`` Gauss–Legendre sub-pixel rays: what a box-filtered render with random
  sample positions (``volpath``, ``raymarch`` with jitter, at many spp) converges to.
  Silhouettes and the box's edges make the integrand kink inside a pixel, so the
  quadrature is only algebraically accurate there; its own error is estimated by
  the ``(n−1) × (n−1)`` rule and stored with the image (``quadrature_rmse``,
  ``quadrature_max``): an error measured below it says nothing.

Errors are taken over the pixels the box covers (the centre ray, or for pixel
averages any sub-pixel ray, hits it); the others see the environment alone and
every method gets them exactly.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mitvol import reference as R

#: Sub-pixel Gauss points per axis for pixel averages, by medium type: the closed form
#: of the homogeneous box is cheap, a classified grid costs the most.
GAUSS_POINTS = {"Homogeneous": 10, "Grid": 4, "Classified": 4}


@dataclass
class Reference:
    """A reference image ``L`` (``(H, W, 3)``), the pixels compared (``mask``), and the
    estimated error of the reference itself (0 for pixel centres: float64 round-off)."""
    L: np.ndarray
    mask: np.ndarray
    kind: str                     # "centre" or "average"
    seconds: float
    quadrature_rmse: float = 0.0
    quadrature_max: float = 0.0
    gauss_points: int = 1

    def error(self, image) -> dict:
        """RMSE and max abs error of ``image`` (any array ``(H, W, 3)``) over the compared
        pixels and channels."""
        e = np.asarray(image, np.float64)[..., :3] - self.L
        if e.shape != self.L.shape:
            raise ValueError(f"image shape {np.shape(image)} does not match the reference's {self.L.shape}")
        e = e[self.mask]
        if not np.all(np.isfinite(e)):
            return {"rmse": float("nan"), "max_error": float("nan")}
        return {"rmse": float(np.sqrt(np.mean(e * e))), "max_error": float(np.abs(e).max())}


def _integrate(scene, width, offsets=None, weights=None):
    o, d = scene.rays(width, offsets=offsets)
    r = R.integrate(scene.reference_medium(), o, d, scene.background)
    if offsets is None:
        return r.L, r.hit
    return np.einsum("hwsc,s->hwc", r.L, weights), r.hit.any(axis=2)


def _cached(cache: Path | None, key: str, compute):
    if cache is None:
        return compute()
    path = cache / f"{key}.npz"
    if path.exists():
        with np.load(path) as f:
            return {k: f[k] for k in f.files}
    out = compute()
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    return out


def _key(scene, width, what) -> str:
    """A cache key from everything the reference depends on (data, TF, camera, size)."""
    from benchmarks.accuracy import scenes as S
    h = hashlib.sha1()
    m = scene.medium
    h.update(repr((scene.name, type(m).__name__, getattr(m, "sigma", None), getattr(m, "scale", None),
                   getattr(m, "opacity", None), getattr(m, "colour", None), scene.to_world.tolist(),
                   scene.background, S.EYE, S.TARGET, S.UP, S.FOV, width, what)).encode())
    if hasattr(m, "data"):
        h.update(np.ascontiguousarray(m.data, np.float32).tobytes())
    return f"{scene.name}-{width}-{what}-{h.hexdigest()[:16]}"


def centre(scene, width: int, cache: Path | None = None) -> Reference:
    """The reference through pixel centres of a ``width²`` image."""
    import time

    def compute():
        t0 = time.perf_counter()
        L, hit = _integrate(scene, width)
        return {"L": L, "mask": hit, "seconds": np.float64(time.perf_counter() - t0)}
    f = _cached(cache, _key(scene, width, "centre"), compute)
    return Reference(f["L"], f["mask"].astype(bool), "centre", float(f["seconds"]))


def pixel_average(scene, width: int, n: int | None = None, cache: Path | None = None) -> Reference:
    """The pixel-area average of a ``width²`` image by ``n × n`` Gauss points (default:
    :data:`GAUSS_POINTS` for the scene's medium), with the estimate of its own error."""
    import time

    n = n or GAUSS_POINTS[type(scene.medium).__name__]
    if n < 2:
        raise ValueError(f"n = {n} is invalid: expected at least 2 Gauss points per axis")

    def compute():
        t0 = time.perf_counter()
        L, hit = _integrate(scene, width, *R.gauss_pixel_offsets(n))
        coarse, _ = _integrate(scene, width, *R.gauss_pixel_offsets(n - 1))
        q = (L - coarse)[hit]
        return {"L": L, "mask": hit, "seconds": np.float64(time.perf_counter() - t0),
                "quadrature_rmse": np.float64(np.sqrt(np.mean(q * q))), "quadrature_max": np.float64(np.abs(q).max())}
    f = _cached(cache, _key(scene, width, f"average{n}"), compute)
    return Reference(f["L"], f["mask"].astype(bool), "average", float(f["seconds"]),
                     float(f["quadrature_rmse"]), float(f["quadrature_max"]), n)
