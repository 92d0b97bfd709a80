"""Compact texels: a grid's voxels packed so that one 32-bit gather reads several.

A trilinear lookup from float32 voxels gathers 8 values, the 27-voxel shading gradient
27. Where LLVM turns each masked gather into one branch and load per lane (its AVX2
targets ``haswell``, ``znver2``, ``znver3``: docs/benchmarks/31-roofline.md) the
gathers dominate a march step, so the ``classified`` medium can keep a second copy of
its voxels as integers packed into ``uint32`` words:

* ``uint8``: word ``(x, y, z)`` holds the 2×2 quad of voxels ``(x..x+1, y..y+1, z)``;
  a lookup is 2 gathers (layers ``z`` and ``z + 1``), the gradient 12 (4 quads per
  layer);
* ``uint16``: word ``(x, y, z)`` holds the pair ``(x..x+1, y, z)``; a lookup is 4
  gathers, the gradient 18.

A voxel is ``v = lo + step·k`` with ``k`` the stored integer, and as trilinear
interpolation commutes with that affine map, the lookup interpolates ``k`` and
applies it once. Data on such a lattice (integer data of at most 256 or 65536
levels, or ``k/255`` from an 8-bit file normalised) is stored exactly; other data is
quantised to the nearest level, an error of at most ``step/2`` per voxel and so per
interpolated value (``range/510`` for 8 bits, ``range/131070`` for 16).

The packed grid is padded by two voxels below and three above along each axis,
copies of the edge voxels: Mitsuba's clamped lookups then need no clamping for
points inside the grid's box (voxel coordinates ``s ∈ [-½, n - ½]``) and up to a
voxel beyond its faces (float rounding puts the marcher's first sample a hair
outside), the 27-voxel stencil included, and a quad or pair never reads past the
end. The padding costs ``(n + 5)³/n³`` of the 4 bytes per voxel (6 % at 256³, 3 % at
512³). Cell indices are clamped to the padded grid as integers (float ``min`` and
``max`` cost several instructions each at 8 lanes), so a point further outside reads
an edge cell: memory-safe, though not the texture's clamp, and not asked for by the
marcher, which samples inside the box. Being memory-safe for any point (NaN included),
the lookups gather without the march's mask (:mod:`mitvol.gathers`).

The arithmetic is the texture's: value weights ``(1 - f, f)`` per axis for the
lookup; for the gradient the weights of
:func:`mitvol.shading.gradient.index_weights`, the same stencil as
:func:`~mitvol.shading.gradient.grid_gradient`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..gathers import unmasked
from ..shading.gradient import index_weights

#: The ``texels`` choices of the ``classified`` medium.
TEXEL_MODES = ("auto", "float", "uint16", "uint8")

#: Padding of the packed grid before and after each axis (edge copies).
PAD_LOW, PAD_HIGH = 2, 3


def lattice(voxels: np.ndarray, bits: int):
    """``(lo, step)`` such that every voxel is ``lo + step·k`` with an integer
    ``0 ≤ k < 2**bits`` to float32 rounding, or None: integer data (step 1), unsigned
    integers normalised by their type's maximum (``normalize = "dtype"``: step 1/255 or
    1/65535), or data spread over all the levels of its range (``range/(2**bits - 1)``)."""
    lo, hi = float(np.min(voxels)), float(np.max(voxels))
    top = (1 << bits) - 1
    # float32 rounding of lo + step·k: a few ulps of the largest magnitude
    tol = 4.0 * np.finfo(np.float32).eps * max(abs(lo), abs(hi), 1e-30)
    for step in (1.0, 1.0 / 255, 1.0 / 65535, (hi - lo) / top if hi > lo else 1.0):
        if (hi - lo) / step > top + 0.5:
            continue
        if all(np.max(np.abs(np.rint((slab - np.float32(lo)) * np.float32(1.0 / step)) * np.float32(step)
                             + np.float32(lo) - slab)) <= tol for slab in _slabs(voxels)):
            return lo, step
    return None


def _slabs(voxels, voxels_per_slab: int = 1 << 22):
    """``voxels`` (z, y, x) in slabs of whole z-layers (bounded temporaries for large grids)."""
    step = max(1, voxels_per_slab // max(1, voxels.shape[1] * voxels.shape[2]))
    return (voxels[z:z + step] for z in range(0, voxels.shape[0], step))


def choose(voxels: np.ndarray, mode: str):
    """The texels ``mode`` gives for ``voxels`` (z, y, x): ``(bits, lo, step, exact)``, or
    None for float32 texels (``float``, or ``auto`` where no lattice holds the data)."""
    if mode == "float":
        return None
    if mode == "auto":
        for bits in (8, 16):
            found = lattice(voxels, bits)
            if found is not None:
                return (bits, *found, True)
        return None
    bits = int(mode[4:])
    found = lattice(voxels, bits)
    if found is not None:
        return (bits, *found, True)
    lo, hi = float(np.min(voxels)), float(np.max(voxels))
    return bits, lo, ((hi - lo) if hi > lo else 1.0) / ((1 << bits) - 1), False


def pack(voxels, resolution, bits: int, lo: float, step: float):
    """The padded words (``mi.UInt32``, x fastest) of the grid ``voxels`` (a flat
    ``Float``, x fastest, ``resolution = (nx, ny, nz)``): ``uint8`` quads or ``uint16``
    pairs, a word's neighbours beyond the grid its edge voxels. One Dr.Jit kernel, four
    (or two) gathers per word: 1.9 s of numpy for a 512³ grid took no temporaries but
    the words themselves here."""
    top = (1 << bits) - 1
    (nx, ny, nz), (px, py, pz) = resolution, [n + PAD_LOW + PAD_HIGH for n in resolution]
    i = dr.arange(mi.UInt32, px * py * pz)
    x, y, z = [mi.Int32(c) - PAD_LOW for c in (i % px, (i // px) % py, i // (px * py))]
    lo32, inv = mi.Float(lo), mi.Float(1.0 / step)
    dr.make_opaque(lo32, inv)                      # a data edit moves them: the same kernel

    def k(dx, dy):
        """The integer of the voxel ``(x + dx, y + dy, z)``, clamped to the grid."""
        index = ((mi.UInt32(dr.clip(z, 0, nz - 1)) * ny + mi.UInt32(dr.clip(y + dy, 0, ny - 1))) * nx
                 + mi.UInt32(dr.clip(x + dx, 0, nx - 1)))
        # float32: k ≤ 65535 is rounded from within a few ulps of an integer
        return mi.UInt32(dr.clip(dr.round((dr.gather(mi.Float, voxels, index) - lo32) * inv), 0, top))

    if bits == 16:
        words = k(0, 0) | (k(1, 0) << 16)
    else:
        words = k(0, 0) | (k(1, 0) << 8) | (k(0, 1) << 16) | (k(1, 1) << 24)
    dr.eval(words)
    return words


def _float(k):
    """An integer below 2³¹ as a float (through Int32: AVX2 has no unsigned conversion)."""
    return mi.Float(mi.Int32(k))


class CompactTexels:
    """A grid's voxels as packed integers (see the module): lookups and the shading
    gradient from 2-4 (lookup) and 12-18 (gradient) gathers instead of 8 and 27.

    ``voxels``: the float32 grid, a flat ``Float`` (x fastest) of ``resolution =
    (nx, ny, nz)``; ``bits``, ``lo``, ``step``, ``exact``: from :func:`choose`.
    ``max_error``: the largest difference of a voxel, and so of a lookup, from the
    float32 data (0 where the data is on the lattice)."""

    def __init__(self, voxels, resolution, bits: int, lo: float, step: float, exact: bool):
        self.bits, self.exact = bits, exact
        self.resolution = tuple(int(n) for n in resolution)
        self.padded = tuple(n + PAD_LOW + PAD_HIGH for n in self.resolution)
        self.words = pack(dr.detach(voxels), self.resolution, bits, lo, step)
        self.lo, self.step = mi.Float(lo), mi.Float(step)
        dr.make_opaque(self.words, self.lo, self.step)
        self.max_error = 0.0 if exact else 0.5 * step

    # ------------------------------------------------------------------ unpacking

    def _unpack(self, w):
        """The integers of a word: ``uint8``: ``[[k00, k10], [k01, k11]]`` (y, then x);
        ``uint16``: ``[k0, k1]`` (x)."""
        if self.bits == 16:
            return [_float(w & 0xFFFF), _float(w >> 16)]
        return [[_float(w & 0xFF), _float((w >> 8) & 0xFF)], [_float((w >> 16) & 0xFF), _float(w >> 24)]]

    def _cells(self, cell):
        """Per axis, the padded index of the cell ``cell`` (an integer-valued Float),
        clamped so that the words two further on exist (integer clamps, see the module)."""
        return [mi.UInt32(dr.clip(mi.Int32(c) + PAD_LOW, 0, n + PAD_LOW + PAD_HIGH - 3))
                for c, n in zip(cell, self.resolution)]

    @staticmethod
    def _grid(to_index, p):
        return [dr.fma(to_index[i][0], p.x, dr.fma(to_index[i][1], p.y, dr.fma(to_index[i][2], p.z, to_index[i][3])))
                for i in range(3)]

    # ------------------------------------------------------------------ the field

    def lookup(self, to_index, p, active=True):
        """``v(p)``: the trilinear interpolant at world points ``p``, as Mitsuba's
        clamped texture (texel centres at integer voxel coordinates ``s = to_index·p``)."""
        s = self._grid(to_index, p)
        cell = [dr.floor(s_a) for s_a in s]
        f = [s_a - c for s_a, c in zip(s, cell)]
        jx, jy, jz = self._cells(cell)
        px, py, _ = self.padded
        base = (jz * py + jy) * px + jx

        with unmasked(active, self.words) as mask:      # indices clamped (_cells): no mask
            if self.bits == 8:
                def layer(offset):
                    (k00, k10), (k01, k11) = self._unpack(dr.gather(mi.UInt32, self.words, base + offset, mask))
                    return dr.lerp(dr.lerp(k00, k10, f[0]), dr.lerp(k01, k11, f[0]), f[1])
                k = dr.lerp(layer(0), layer(px * py), f[2])
            else:
                def row(offset):
                    k0, k1 = self._unpack(dr.gather(mi.UInt32, self.words, base + offset, mask))
                    return dr.lerp(k0, k1, f[0])
                k = dr.lerp(dr.lerp(row(0), row(px), f[1]), dr.lerp(row(px * py), row(px * py + px), f[1]), f[2])
        return dr.fma(k, self.step, self.lo)

    def gradient(self, to_index, p, active=True):
        """``∇v(p)`` in world units: :func:`~mitvol.shading.gradient.grid_gradient`'s
        central differences over one voxel from the 27 voxels around ``p``, read as
        12 (``uint8``) or 18 (``uint16``) words."""
        s = self._grid(to_index, p)
        J, V, D = [], [], []
        for s_a in s:
            j, v_w, d_w = index_weights(s_a)
            J.append(j)
            V.append(v_w)
            D.append(d_w)
        jx, jy, jz = self._cells(J)
        px, py, _ = self.padded
        base = (jz * py + jy) * px + jx

        rows = {}                                   # (z, y) -> the three voxels along x
        with unmasked(active, self.words) as mask:      # indices clamped (_cells): no mask
            for z in range(3):
                layer = base + z * px * py
                if self.bits == 8:
                    quads = {(y, x): self._unpack(dr.gather(mi.UInt32, self.words, layer + y * px + x, mask))
                             for y in (0, 2) for x in (0, 2)}
                    for y in range(3):
                        q0, q2 = quads[y & 2, 0][y & 1], quads[y & 2, 2][y & 1]
                        rows[z, y] = (q0[0], q0[1], q2[0])
                else:
                    for y in range(3):
                        a = self._unpack(dr.gather(mi.UInt32, self.words, layer + y * px, mask))
                        b = self._unpack(dr.gather(mi.UInt32, self.words, layer + y * px + 2, mask))
                        rows[z, y] = (a[0], a[1], b[0])

        def weigh(w, c):
            return dr.fma(w[0], c[0], dr.fma(w[1], c[1], w[2] * c[2]))

        by_zy_v = {key: weigh(V[0], c) for key, c in rows.items()}
        by_zy_d = {key: weigh(D[0], c) for key, c in rows.items()}
        vv = [weigh(V[1], [by_zy_v[z, y] for y in range(3)]) for z in range(3)]
        dv = [weigh(V[1], [by_zy_d[z, y] for y in range(3)]) for z in range(3)]
        vd = [weigh(D[1], [by_zy_v[z, y] for y in range(3)]) for z in range(3)]
        g_s = [weigh(V[2], dv) * self.step, weigh(V[2], vd) * self.step, weigh(D[2], vv) * self.step]
        return mi.Vector3f([to_index[0][k] * g_s[0] + to_index[1][k] * g_s[1] + to_index[2][k] * g_s[2]
                            for k in range(3)])
