"""Mitsuba's own media (``homogeneous``, ``heterogeneous``) behind the
emission–absorption interface (:mod:`mitvol.media.protocol`).

They have extinction ``σ_t`` only: the marcher renders them purely absorbing (no
emission, no scattering; a non-zero albedo is ignored, with one warning). For a
grid medium the wrapper owns what mitvol derives from its data: the non-finite
policy applied in place (:mod:`mitvol.io.finite`), the check that the grid fills
a box, and the brick occupancy, cached by the box's transform and the data's
version (a new ``params["…sigma_t.data"]`` gives new bricks at the next render).
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from ..geometry import grid_follows_box
from ..io.finite import finite_tensor
from ..shading.blinn_phong import headlight
from ..shading.gradient import central_difference_gradient, half_voxel
from ..skipping import BRICK_SIZE, BrickGrid, brick_slices, dilated_brick_reduce


def extinction_volume(medium):
    """The grid volume behind a Mitsuba medium's ``sigma_t``, or None."""
    if medium.is_homogeneous():
        return None
    params = mi.traverse(medium)
    for key in params.keys():
        if key.endswith("sigma_t.data"):
            return params.properties[key][2]      # the object that owns the parameter
    return None


def scatters(medium) -> bool:
    """Whether a Mitsuba medium has a non-zero albedo somewhere (mitvol ignores it)."""
    params = mi.traverse(medium)
    for key in params.keys():
        if key.split(".")[0] == "albedo":
            if np.max(np.array(params[key])) > 0.0:
                return True
    return False


class MitsubaMedium:
    """A Mitsuba medium as the marcher sees it (see the module's docstring)."""

    def __init__(self, medium, name: str = ""):
        self.medium = medium
        self.volume = extinction_volume(medium)
        self._finite = set()     # versions of the grid's data known to be finite
        self._fills = {}         # box transform bytes -> whether the grid fills that box
        self._bricks = {}        # (box transform bytes, data version) -> BrickGrid
        self._ranges = None      # (data version, scale, brick min, brick max) of the extinction
        if scatters(medium):
            warnings.warn(f'raymarch: the medium of shape "{name}" has a non-zero albedo; scattering '
                          "is not modelled, it is rendered as absorbing only.", stacklevel=3)

    # ------------------------------------------------------------------ set-up at the edges

    def _data(self) -> mi.TensorXf:
        """The grid's data, with non-finite voxels replaced in place once per version."""
        params = mi.traverse(self.volume)
        data = params["data"]
        if data.array.index not in self._finite:
            clean = finite_tensor(data, "raymarch: sigma_t data")
            if clean is not None:
                params["data"] = clean
                params.update()
                data = params["data"]
            self._finite.add(data.array.index)
        return data

    def _scale(self) -> float:
        params = mi.traverse(self.medium)
        return float(dr.slice(params["scale"])) if "scale" in params.keys() else 1.0

    def _extinction_voxels(self) -> np.ndarray:
        """Per voxel (z, y, x), the largest extinction over the channels (numpy)."""
        values = dr.detach(self._data()).numpy()           # a view, not a copy
        return values[..., 0] if values.shape[3] == 1 else values.max(axis=3)

    def prepare(self) -> None:
        """Called once per render before tracing: applies the non-finite policy, so
        that every lookup of this render (and ``volpath`` after it) sees finite data."""
        if self.volume is not None:
            self._data()

    def _fills_box(self, box_to_world) -> bool:
        key = np.asarray(box_to_world, np.float64).tobytes()
        if key not in self._fills:               # a grid volume's transform is not a parameter
            self._fills[key] = grid_follows_box(self.volume, box_to_world)
        return self._fills[key]

    # ------------------------------------------------------------------ the interface

    @property
    def grey(self) -> bool:
        return self.volume is not None and self.volume.channel_count() == 1

    def eval_ea(self, p, ctx, active):
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p = p
        mei.wavelengths = ctx.wavelengths
        _, _, sigma_t = self.medium.get_scattering_coefficients(mei, active)
        return (sigma_t[0] if self.grey else sigma_t), mi.Color3f(0.0)       # absorbing: no emission

    def voxel_resolution(self):
        if self.volume is None:
            return None
        shape = mi.traverse(self.volume)["data"].shape          # (z, y, x, channels)
        return int(shape[2]), int(shape[1]), int(shape[0])

    def brick_grid(self, box_to_world):
        if self.volume is None or box_to_world is None or not self._fills_box(box_to_world):
            return None
        key = (np.asarray(box_to_world, np.float64).tobytes(), self._data().array.index)
        if key not in self._bricks:
            self._bricks = {k: v for k, v in self._bricks.items() if k[1] == key[1]}   # drop old data
            sigma_max = self._extinction_voxels()
            self._bricks[key] = BrickGrid(dilated_brick_reduce(sigma_max, BRICK_SIZE) > 0.0, sigma_max.shape)
        return self._bricks[key]

    def eval_value(self, p, active=True):
        """The extinction (its mean over channels)."""
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p = p
        _, _, sigma_t = self.medium.get_scattering_coefficients(mei, active)
        return sigma_t[0] if self.grey else dr.mean(sigma_t)

    def eval_value_gradient(self, p, active=True):
        value = self.eval_value(p, active)
        if self.volume is None:
            return value, mi.Vector3f(0.0)
        scale = self._scale()
        return value, central_difference_gradient(self.volume, p, half_voxel(self.volume), active) * scale

    def value_ranges(self, box_to_world):
        if self.volume is None or box_to_world is None or not self._fills_box(box_to_world):
            return None
        key, scale = self._data().array.index, self._scale()
        if self._ranges is None or self._ranges[:2] != (key, scale):
            values = dr.detach(self._data()).numpy().astype(np.float64).mean(axis=3) * scale
            self._ranges = (key, scale, dilated_brick_reduce(values, BRICK_SIZE, np.minimum),
                            dilated_brick_reduce(values, BRICK_SIZE, np.maximum))
        return self._ranges[2:]

    def breakpoints(self):
        return np.zeros(0)                       # extinction is the value itself: linear

    def value_of_data(self, x: float) -> float:
        return float(x) * self._scale()          # data × scale is the extinction

    def value_colour(self, w, active=True):
        return mi.Color3f(w)                     # grey: the extinction has no colour map

    def shade_surface(self, c, gradient, p, ctx, active=True):
        return headlight(c, gradient, ctx.wo)

    def classify_value(self, s, active=True):
        return s, mi.Color3f(0.0)                # the value is the extinction; no emission

    def segment_table(self):
        return None                              # linear in its value: no breakpoints

    @property
    def linear_between_breakpoints(self) -> bool:
        return True                              # the extinction is the value: linear everywhere

    def value_voxels(self):
        """The extinction at the voxels, per channel (z, y, x, channels; float64)."""
        if self.volume is None:
            return None
        return dr.detach(self._data()).numpy().astype(np.float64) * self._scale()

    def value_version(self):
        return None if self.volume is None else (self._data().array.index, self._scale())

    def grid_frame(self, box_to_world):
        return None                              # sampled through Mitsuba's lookups only

    def read_brick(self, index, halo: int = 1):
        if self.volume is None:
            return None
        data = dr.detach(self._data()).numpy()
        return np.array(data[brick_slices(index, data.shape[:3], BRICK_SIZE, halo)])
