"""A small scene for bit-for-bit comparisons of two ways of marching (masked against
unmasked gathers, the plain against the pipelined march): a blob on a prime-sized
grid with NaN and infinite voxels, an oriented box, a light, and cameras inside the
volume and outside it (whose rays mostly miss it)."""

import warnings

import mitsuba as mi
import numpy as np

import mitvol.transfer as transfer
from mitvol.io.scene_dict import classified_volume

T = mi.ScalarTransform4f
INSIDE, OUTSIDE = [0.3, -0.2, 0.1], [3.5, 2.2, 2.6]


def blob_data(shape=(13, 17, 11), top=None):
    """A blob on a prime-sized grid, with NaN and infinite voxels in it (or integers to ``top``)."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    f = np.clip(1.1 - np.sqrt(x**2 + 1.4 * y**2 + 0.7 * z**2), 0.0, 1.0) + 0.05 * np.sin(7 * x) * np.cos(5 * z)
    if top is not None:
        return np.clip(np.rint(f * top), 0, top)
    f[6, 8, 5], f[2, 3, 4], f[10, 12, 9] = np.nan, np.inf, -np.inf
    return f


def blob_scene(data, texels="float", shading=False, eye=OUTSIDE, skip_empty=True, value_range=(0.0, 1.0),
               classification="post", film=None, integrator=None, sample_count=1):
    """The scene around ``data`` (a classified volume, 29×23 pixels, jitter off);
    ``film`` and ``integrator``: entries that replace or add to the film's and the
    integrator's."""
    tf = transfer.Piecewise(colour=[(0.0, (0.9, 0.6, 0.3)), (1.0, (0.3, 0.6, 0.9))],
                            opacity=[(0.0, 0.0), (0.25, 0.0), (1.0, 40.0)])
    volume = classified_volume(data, tf, to_world=T().scale([0.8, 0.6, 0.5]), value_range=value_range)
    volume["interior"]["texels"] = texels
    volume["interior"]["classification"] = classification
    if shading:
        volume["interior"]["shading"] = {"type": "blinn_phong", "k_a": 0.2, "k_d": 0.7, "k_s": 0.3,
                                         "shininess": 12.0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # the non-finite voxels' warning
        return mi.load_dict({
            "type": "scene", "volume": volume,
            "integrator": {"type": "raymarch", "jitter": False, "skip_empty": skip_empty, **(integrator or {})},
            "light": {"type": "directional", "direction": [-0.4, -0.6, -0.7]},
            "sensor": {"type": "perspective", "fov": 70,
                       "to_world": T().look_at(eye, [0.05, 0.02, 0.0], [0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 29, "height": 23, "rfilter": {"type": "box"},
                                **(film or {})},
                       "sampler": {"type": "independent", "sample_count": sample_count}},
        })
