"""The viewer's camera: a look-at triple (origin, target, up) and a field of view.

The page orbits, pans and zooms this triple; the server turns it into the sensor's
``to_world``. The matrix is computed exactly as Mitsuba's XML parser computes a
``<lookat>`` (in double precision, then rounded to float32), so that a scene saved
with ``<lookat>`` renders bit-identically to what the viewer showed.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from .state import shortest_float32


def look_at_matrix(origin, target, up) -> np.ndarray:
    """The float32 4×4 ``to_world`` of a camera at ``origin`` looking at ``target``."""
    t = mi.ScalarTransform4d().look_at(origin=[float(x) for x in origin],
                                       target=[float(x) for x in target],
                                       up=[float(x) for x in up])
    return np.array(t.matrix, dtype=np.float64).astype(np.float32)


def look_at_transform(origin, target, up) -> mi.Transform4f:
    """:func:`look_at_matrix` as a (JIT) transform for ``mi.traverse(sensor)['to_world']``."""
    return mi.Transform4f(look_at_matrix(origin, target, up))


def camera_from_sensor(sensor, scene_center) -> dict:
    """The look-at triple of ``sensor``'s current ``to_world``, with the target on the
    view axis at the depth of ``scene_center`` (the point the page orbits about)."""
    m = np.array(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
    origin = m[:3, 3]
    forward = m[:3, 2] / np.linalg.norm(m[:3, 2])
    up = m[:3, 1] / np.linalg.norm(m[:3, 1])
    to_center = np.asarray(scene_center, np.float64) - origin
    depth = float(np.dot(to_center, forward))
    if not depth > 1e-6 * max(1.0, float(np.linalg.norm(to_center))):
        # The scene lies behind the camera or at its origin: orbit about a point ahead.
        depth = max(float(np.linalg.norm(to_center)), 1.0)
    target = origin + depth * forward
    # Float32 noise of the recovered matrix: a target of 1e-7 is the origin.
    target[np.abs(target) < 1e-6 * max(1.0, float(np.max(np.abs(origin))))] = 0.0
    params = mi.traverse(sensor)
    fov = float(params["x_fov"][0]) if "x_fov" in params else 40.0
    return {"origin": _rounded(origin), "target": _rounded(target), "up": _rounded(world_up(up)),
            "fov": fov}


def world_up(camera_up: np.ndarray) -> np.ndarray:
    """The world axis the page orbits about: the coordinate axis nearest the camera's
    own up direction (a ``<lookat up="0, 0, 1">`` gives back ``z``), or the camera's
    up itself when no axis is near it. ``look_at`` projects ``up`` onto the image
    plane, so either gives the scene's camera."""
    axis = int(np.argmax(np.abs(camera_up)))
    if abs(camera_up[axis]) < 0.5:
        return camera_up
    out = np.zeros(3)
    out[axis] = np.sign(camera_up[axis])
    return out


def _rounded(v) -> list[float]:
    # Shortest float32 digits: 2.2 stays 2.2 in the state file and the saved scene.
    return [shortest_float32(x) for x in v]
