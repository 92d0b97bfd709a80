"""mitvol on the peer scene (see ``peer.py``): the scene dict and its render."""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from mitvol.volumes.procedural import marschner_lobb

from benchmarks.peer.peer import CENTRE, COLOURS, ERT, EYE, FOV, N, OPACITY, RES, STEP, UNIT_DISTANCE, UP


def peer_scene(data: np.ndarray | None = None, skip_empty: bool = True, res: int = RES,
               step: float = STEP, shading: dict | None = None, headlight: bool = False,
               transfer=None, integrator: dict | None = None, background: float = 1.0,
               texels: str = "float") -> mi.Scene:
    """The peer scene; ``shading`` nests a shading plugin in the medium, ``headlight``
    adds a directional light along the view (VTK's default light). ``transfer`` (a
    :mod:`mitvol.transfer` object) replaces the peer's transfer function, ``integrator``
    adds ``raymarch`` properties (``mode``, the window, ...), ``background`` is the grey
    radiance of the environment (white by default), ``texels`` the medium's texels
    (``uint16``: the float data quantised to 16 bits, see :mod:`mitvol.media.texels`)."""
    import mitvol.transfer as tf
    from mitvol.io.scene_dict import classified_volume

    data = marschner_lobb(N) if data is None else data
    if transfer is None:
        colours = dict(zip(("low", "mid", "high"), (c for _, c in COLOURS)))
        transfer = tf.ThreeColour(**colours, mid_position=COLOURS[1][0],
                                  opacity=list(OPACITY), opacity_unit="alpha", unit_distance=UNIT_DISTANCE)
    box = mi.ScalarTransform4f().translate(list(CENTRE)).scale(0.5)     # the unit cube
    volume = classified_volume(data, transfer, to_world=box, value_range=(0.0, 1.0))
    volume["interior"]["texels"] = texels
    extra = {}
    if shading is not None:
        volume["interior"]["shading"] = shading
    if headlight:
        view = np.subtract(CENTRE, EYE)
        extra["light"] = {"type": "directional", "direction": (view / np.linalg.norm(view)).tolist(),
                          "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
    return mi.load_dict({**extra,
        "type": "scene",
        "integrator": {"type": "raymarch", "step_size": step, "jitter": False,
                       "opacity_threshold": ERT, "skip_empty": skip_empty, **(integrator or {})},
        "sensor": {"type": "perspective", "fov": FOV, "fov_axis": "y",
                   "to_world": mi.ScalarTransform4f().look_at(list(EYE), list(CENTRE), list(UP)),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "volume": volume,
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [background] * 3}},
    })
