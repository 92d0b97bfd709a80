"""What every transfer function is: colour and extinction of a normalised intensity.

A transfer function classifies a normalised intensity ``u ∈ [0, 1]`` into

* an emitted colour ``c(u)`` (``mi.Color3f``, linear RGB, not premultiplied), and
* an extinction ``σ(u)`` (``mi.Float``, inverse world units) from its
  :class:`~mitvol.transfer.opacity.OpacityFunction`.

The classified medium calls :meth:`TransferFunction.eval_colour` and
:meth:`TransferFunction.eval_extinction` inside the rendering kernel, and
:meth:`TransferFunction.max_extinction` at the edges for volpath's majorant. All
parameters are Dr.Jit arrays, opaque after every ``parameters_changed``, so that
editing them between renders compiles no new kernel.

Transfer functions are Mitsuba textures, which is what lets XML and ``mi.load_dict``
nest them in a medium. As a texture a transfer function is a colour bar: ``eval``
gives ``c(u)`` and ``eval_1`` gives ``σ(u)`` at ``u = uv.x``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .opacity import OpacityFunction


def check_colour(plugin: str, name: str, value) -> np.ndarray:
    """A colour: three finite entries ``>= 0`` (values above 1 are allowed: HDR emission)."""
    c = np.asarray(value, np.float64).ravel()
    if c.size == 1:
        c = np.repeat(c, 3)
    if c.size != 3 or not np.all(np.isfinite(c)) or np.any(c < 0.0):
        raise ValueError(f"{plugin}: {name} = {np.asarray(value).tolist()} is invalid: expected "
                         "an RGB colour of three finite values >= 0")
    return c


def clamp_unit(u):
    """``u`` clamped to ``[0, 1]``, with NaN mapped to 0 (``fmax`` drops the NaN first)."""
    return dr.fmin(dr.fmax(u, 0.0), 1.0)


class TransferFunction(mi.Texture):
    """Base of mitvol's transfer functions: the opacity part and the texture interface.

    Subclasses implement :meth:`eval_colour` and extend :meth:`traverse` /
    :meth:`parameters_changed` with their colour parameters.
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.plugin = props.plugin_name() or type(self).__name__
        self.opacity = OpacityFunction.from_props(props, self.plugin)

    # ------------------------------------------------------------------ classification

    def eval_colour(self, u, active=True):
        """Emitted colour ``c(u)`` (``mi.Color3f``) of normalised intensities ``u`` (not NaN)."""
        raise NotImplementedError(f"{type(self).__name__}.eval_colour()")

    def eval_extinction(self, u, active=True):
        """Extinction ``σ(u)`` (``mi.Float``, inverse world units) of intensities ``u`` (not NaN)."""
        return self.opacity.eval(u)

    def max_extinction(self, lo=0.0, hi=1.0):
        """Upper bound of ``σ(u)`` for ``u ∈ [lo, hi]``: a float, or a numpy array for
        arrays of intervals (one per brick, for empty-space skipping)."""
        return self.opacity.max_extinction(lo, hi)

    def colour_breakpoints(self) -> np.ndarray:
        """Where the colour's pieces meet, in ``u`` (subclasses with control points)."""
        return np.zeros(0)

    def breakpoints(self) -> np.ndarray:
        """Where the pieces of ``σ(u)`` and ``c(u)`` meet, sorted and unique: between
        two, both are polynomials of ``u`` (numpy, at the edges)."""
        points = np.concatenate([np.array(self.opacity.positions, np.float64).ravel(),
                                 np.asarray(self.colour_breakpoints(), np.float64).ravel(), [0.0, 1.0]])
        return np.unique(np.clip(points, 0.0, 1.0))

    def segment_table(self):
        """The transfer function at its breakpoints, for exact integration within a step:
        ``(u, σ, c)`` numpy arrays (``c`` of shape ``(n, 3)``), sorted by ``u``. Where
        ``σ`` or ``c`` jumps (two control points at one position) the breakpoint appears
        twice, with the value from the left, then from the right; elsewhere once.
        Evaluated by the transfer function's own kernels (so ``opacity_unit = "alpha"``
        gives its extinction at the points; between them the integration takes it as
        linear, which the conversion ``-ln(1 - α)/Δt₀`` is not)."""
        b = self.breakpoints().astype(np.float32)
        left = np.nextafter(b, np.float32(-np.inf))
        u = mi.Float(np.concatenate([left, b]))
        σ = np.array(self.eval_extinction(u), np.float64)
        c = np.array(self.eval_colour(u), np.float64).T
        n = len(b)
        σ_l, σ_r, c_l, c_r = σ[:n], σ[n:], c[:n], c[n:]
        # A jump is two control points at one position (of the opacity or of the colour)
        points = [np.array(self.opacity.positions, np.float32).ravel(),
                  np.asarray(self.colour_breakpoints(), np.float32).ravel()]
        jumps = np.array([any(np.count_nonzero(x == bj) > 1 for x in points) for bj in b]) & (b > 0.0)
        rows = []
        for j in range(n):
            if jumps[j]:
                rows.append((b[j], σ_l[j], c_l[j]))
            rows.append((b[j], σ_r[j], c_r[j]))
        return (np.array([r[0] for r in rows], np.float64), np.array([r[1] for r in rows], np.float64),
                np.array([r[2] for r in rows], np.float64).reshape(-1, 3))

    # ------------------------------------------------------------------ texture interface

    def eval(self, si, active=True):
        return self.eval_colour(clamp_unit(si.uv.x), active)

    def eval_1(self, si, active=True):
        return self.eval_extinction(clamp_unit(si.uv.x), active)

    def is_spatially_varying(self):
        return True

    # ------------------------------------------------------------------ parameters

    def traverse(self, cb):
        self.opacity.traverse(cb)

    def parameters_changed(self, keys):
        self.opacity.parameters_changed(keys)

