"""Procedural demo volumes: deterministic, no network, float32 values in [0, 1].

Every function returns a numpy array ``data[z, y, x]`` sampled at the *texel
centres* of an ``n``-voxel grid on ``[-1, 1]³``: voxel ``i`` of an axis is at
``-1 + (2i + 1)/n``, the point Mitsuba's ``gridvolume`` reproduces exactly when the
grid fills the cube ``[-1, 1]³`` (which :func:`as_volume` arranges: spacing
``2/n``, centred). Sharp features are anti-aliased by their *coverage*: the
fraction of a voxel-wide box filter, taken across the feature, that lies inside
it, so that a sheet thinner than a voxel keeps its integral.

==================  ==========================================================================
function            volume
==================  ==========================================================================
marschner_lobb      the Marschner–Lobb test signal (f_M = 6, α = 0.25), 41³ by default
sphere              a solid ball of constant value, radius 0.8
shell               a thin spherical shell (thickness given in world units, may be < a voxel)
sheets              thin parallel planes, tilted: the generator of wood-grain artifacts
ct_like             a "bonsai-sized" (256³) CT-like scan, mostly empty: pot, soil, trunk,
                    branches and leaf clusters, for empty-space-skipping benchmarks
==================  ==========================================================================

``z`` is up in all of them (``ct_like``'s pot stands on the ``z = -1`` face).
"""

from __future__ import annotations

import numpy as np

from ..io.volume_data import VolumeData


def texel_centres(n: int) -> np.ndarray:
    """The ``n`` texel-centre coordinates of one axis of ``[-1, 1]``: ``-1 + (2i + 1)/n``."""
    if int(n) < 1:
        raise ValueError(f"n = {n} is invalid: expected a resolution >= 1")
    return (-1.0 + (2.0 * np.arange(int(n)) + 1.0) / int(n)).astype(np.float64)


def resolution(n) -> tuple[int, int, int]:
    """``n`` (an int, or ``(X, Y, Z)``) as three voxel counts."""
    dims = (n, n, n) if np.ndim(n) == 0 else tuple(n)
    if len(dims) != 3:
        raise ValueError(f"n = {n!r} is invalid: expected a resolution or three (X, Y, Z)")
    return tuple(int(d) for d in dims)


def grid(n):
    """``(x, y, z)``: float64 texel-centre coordinates on ``[-1, 1]³``, indexed
    ``[z, y, x]``, as open (broadcasting) arrays of shapes ``(1, 1, X)``,
    ``(1, Y, 1)`` and ``(Z, 1, 1)``, so that a 512³ volume costs one full-size array
    per operation, not three. ``n``: a resolution, or ``(X, Y, Z)``."""
    nx, ny, nz = resolution(n)
    return (texel_centres(nx)[None, None, :], texel_centres(ny)[None, :, None],
            texel_centres(nz)[:, None, None])


def as_volume(data: np.ndarray, source: str = "<procedural>") -> VolumeData:
    """``data`` (on ``[-1, 1]³``) as a :class:`~mitvol.io.VolumeData` with spacing
    ``2/n`` per axis, so that the centred box is exactly ``[-1, 1]³``."""
    z, y, x = data.shape[:3]
    return VolumeData(data, (2.0 / x, 2.0 / y, 2.0 / z), source=source)


def coverage(distance, half_width, h):
    """Fraction of ``[d - h/2, d + h/2]`` inside ``[-half_width, half_width]``: a
    feature of width ``2·half_width`` at signed distance ``d`` seen through a box
    filter of width ``h`` (one voxel)."""
    d = np.abs(distance)
    overlap = np.minimum(d + 0.5 * h, half_width) - np.maximum(d - 0.5 * h, -half_width)
    return np.clip(overlap / h, 0.0, 1.0)


# ------------------------------------------------------------------ Marschner–Lobb

def marschner_lobb_function(x, y, z, f_m: float = 6.0, alpha: float = 0.25):
    """The analytic Marschner–Lobb signal, float64, in [0, 1] on ``[-1, 1]³``:

        ρ = (1 − sin(πz/2) + α·(1 + cos(2π f_M cos(πr/2)))) / (2(1 + α)),  r = √(x² + y²).

    The "1 −" matters: without it (as in some copies) the field is mirrored in z.
    """
    z_part, r_part = _marschner_lobb_parts(x, y, z, f_m, alpha)
    return (z_part + r_part) / (2.0 * (1.0 + alpha))


def _marschner_lobb_parts(x, y, z, f_m: float, alpha: float):
    """The two terms of the signal's numerator: ``1 − sin(πz/2)`` (a function of z)
    and ``α·(1 + cos(2π f_M cos(πr/2)))`` (of x and y)."""
    x, y, z = (np.asarray(v, np.float64) for v in (x, y, z))
    r = np.sqrt(x * x + y * y)
    rho_r = np.cos(2.0 * np.pi * f_m * np.cos(0.5 * np.pi * r))
    return 1.0 - np.sin(0.5 * np.pi * z), alpha * (1.0 + rho_r)


def marschner_lobb(n: int = 41, f_m: float = 6.0, alpha: float = 0.25) -> np.ndarray:
    """The Marschner–Lobb signal sampled at the texel centres of an ``n³`` grid.

    The one generator of the signal (tests, scenes and benchmarks all take it from
    here). It is filled one z-slice at a time straight into float32 from the z- and
    the (x, y)-term, each computed once, so that its peak memory is the result and a
    slice (the grid benchmark's peak is the renderer's, not float64 temporaries),
    with the same float32 values as evaluating :func:`marschner_lobb_function` on
    the whole grid."""
    x, y, z = grid(n)
    z_part, r_part = _marschner_lobb_parts(x, y, z, f_m, alpha)
    denominator = 2.0 * (1.0 + alpha)
    out = np.empty((n, n, n), np.float32)
    for k in range(n):
        out[k] = (z_part[k] + r_part[0]) / denominator
    return out


# ------------------------------------------------------------------ spheres and sheets

def sphere(n: int = 64, radius: float = 0.8, value: float = 1.0) -> np.ndarray:
    """A ball of constant ``value`` and ``radius``, its surface anti-aliased."""
    x, y, z = grid(n)
    r = np.sqrt(x * x + y * y + z * z)
    # Coverage across the surface: a one-voxel linear ramp of the signed distance.
    inside = np.clip(0.5 - (r - radius) / (2.0 / n), 0.0, 1.0)
    return (value * inside).astype(np.float32)


def shell(n: int = 64, radius: float = 0.7, thickness: float = 0.02, value: float = 1.0) -> np.ndarray:
    """A spherical shell of ``thickness`` (world units, may be below one voxel ``2/n``)
    around ``radius``."""
    x, y, z = grid(n)
    r = np.sqrt(x * x + y * y + z * z)
    return (value * coverage(r - radius, 0.5 * thickness, 2.0 / n)).astype(np.float32)


def sheets(n=64, count: int = 5, thickness: float = 0.01, normal=(0.3, 0.2, 1.0),
           value: float = 1.0) -> np.ndarray:
    """``count`` parallel planes of ``thickness`` with the given ``normal``, evenly
    spaced across the cube (at offsets ``-0.8 … 0.8`` along the unit normal).
    ``n`` may be ``(X, Y, Z)``: the cube is then sampled anisotropically (voxels of
    ``2/X × 2/Y × 2/Z``), e.g. for a file meant to be shown with a matching spacing."""
    if int(count) < 1:
        raise ValueError(f"count = {count} is invalid: expected a value >= 1")
    nrm = np.asarray(normal, np.float64)
    nrm = nrm / np.linalg.norm(nrm)
    x, y, z = grid(n)
    d = nrm[0] * x + nrm[1] * y + nrm[2] * z
    offsets = np.linspace(-0.8, 0.8, int(count)) if count > 1 else np.zeros(1)
    # A voxel's box filter seen along a tilted normal is wider than 2/n; its L1 width
    # along the normal keeps the coverage exact for axis-aligned sheets.
    h = float(np.abs(nrm) @ (2.0 / np.array(resolution(n), np.float64)))
    out = np.zeros(np.broadcast(x, y, z).shape)
    for o in offsets:
        out = np.maximum(out, coverage(d - o, 0.5 * thickness, h))
    return (value * out).astype(np.float32)


# ------------------------------------------------------------------ a CT-like scan

def _stamp(out, lo, hi, n, field):
    """``out = max(out, field(x, y, z))`` over the voxels whose centres lie in the
    world box ``[lo, hi]`` only, so that small features stay cheap on big grids."""
    c = texel_centres(n)
    i0, i1 = (np.searchsorted(c, np.asarray(lo) - 2.0 / n), np.searchsorted(c, np.asarray(hi) + 2.0 / n))
    if np.any(i1 <= i0):
        return
    z, y, x = np.meshgrid(c[i0[2]:i1[2]], c[i0[1]:i1[1]], c[i0[0]:i1[0]], indexing="ij")
    block = out[i0[2]:i1[2], i0[1]:i1[1], i0[0]:i1[0]]
    np.maximum(block, field(x, y, z), out=block)


def _segment_distance(x, y, z, a, b):
    p = np.stack([x - a[0], y - a[1], z - a[2]], axis=-1)
    ab = np.asarray(b) - np.asarray(a)
    t = np.clip(p @ ab / float(ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - t[..., None] * ab, axis=-1)


def _tree(rng, base, direction, length, radius, depth):
    """Branch segments ``(a, b, radius)`` of a deterministic random tree."""
    tip = base + length * direction
    segments = [(base, tip, radius)]
    if depth == 0:
        return segments, [tip]
    tips = []
    for _ in range(2 if depth > 1 else 3):
        d = direction + rng.normal(0.0, 0.7, 3) + np.array([0.0, 0.0, 0.1])
        d /= np.linalg.norm(d)
        s, t = _tree(rng, tip, d, 0.7 * length, 0.65 * radius, depth - 1)
        segments += s
        tips += t
    return segments, tips


def ct_like(n: int = 256, seed: int = 0) -> np.ndarray:
    """A CT-like scan of a potted tree, mostly empty (about 95 % zeros at 256³).

    Intensities, as a CT of such an object would order them: pot 0.9, trunk and
    branches 0.6, soil 0.45, leaves 0.25 to 0.35, air exactly 0. Deterministic for
    a given ``seed`` and ``n``. Takes a few seconds at 256³.
    """
    rng = np.random.default_rng(seed)
    h = 2.0 / n
    out = np.zeros((n, n, n), np.float64)

    # Pot: a cylindrical wall and floor around the z axis, soil inside it.
    r_out, r_in, z0, z1 = 0.5, 0.44, -0.95, -0.45

    def pot(x, y, z):
        r = np.sqrt(x * x + y * y)
        wall = coverage(r - 0.5 * (r_out + r_in), 0.5 * (r_out - r_in), h) * coverage(
            z - 0.5 * (z0 + z1), 0.5 * (z1 - z0), h)
        floor = coverage(r - 0.5 * r_out, 0.5 * r_out, h) * coverage(z - (z0 + 0.03), 0.03, h)
        return 0.9 * np.maximum(wall, floor)

    def soil(x, y, z):
        r = np.sqrt(x * x + y * y)
        return 0.45 * coverage(r, r_in, h) * coverage(z - 0.5 * (z0 + 0.06 + z1 - 0.06), 0.5 * (z1 - z0 - 0.18), h)

    _stamp(out, (-r_out, -r_out, z0), (r_out, r_out, z1), n, pot)
    _stamp(out, (-r_in, -r_in, z0), (r_in, r_in, z1), n, soil)

    # Trunk and branches: tubes along the segments of a random tree.
    trunk = np.array([0.05, 0.0, 1.0])
    segments, tips = _tree(rng, np.array([0.0, 0.0, z1 - 0.1]), trunk / np.linalg.norm(trunk), 0.42, 0.06, 4)
    for a, b, radius in segments:
        lo = np.minimum(a, b) - radius
        hi = np.maximum(a, b) + radius
        _stamp(out, lo, hi, n,
               lambda x, y, z, a=a, b=b, r=radius: 0.6 * coverage(_segment_distance(x, y, z, a, b), r, h))

    # Leaves: clusters of small ellipsoids around the branch tips.
    for tip in tips:
        for _ in range(12):
            c = tip + rng.normal(0.0, 0.07, 3)
            axes = rng.uniform(0.015, 0.04, 3)
            level = rng.uniform(0.25, 0.35)

            def leaf(x, y, z, c=c, axes=axes, level=level):
                q = np.sqrt(((x - c[0]) / axes[0]) ** 2 + ((y - c[1]) / axes[1]) ** 2
                            + ((z - c[2]) / axes[2]) ** 2)
                # q - 1 is a distance in units of the ellipsoid's size: rescale to world.
                return level * np.clip(0.5 - (q - 1.0) * axes.min() / h, 0.0, 1.0)

            _stamp(out, c - axes, c + axes, n, leaf)
    return np.clip(out, 0.0, 1.0).astype(np.float32)
