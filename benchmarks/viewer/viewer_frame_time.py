"""Frame time of ``mitvol view`` after a transfer-function change, as the page sees it.

A bonsai-sized volume (256³ uint8, ``mitvol.volumes.procedural.ct_like``) through a
three-colour transfer function, 512×512, 1 sample per pixel, jitter off, served by
the viewer on loopback. Each run posts one change to ``/api/render`` exactly as the
page does (the mid position, a colour, an opacity point or the extinction scale,
in turn) and waits for the PNG. Reported, as medians over the runs:

* ``server``: the ``X-Render-Ms`` header: writing the state into the plugins
  (the medium's ``parameters_changed``) and rendering, until the image is evaluated;
* ``round trip``: from the request to the last byte of the PNG at the client
  (adds validation, the PNG encoding and HTTP on loopback);

and the kernels compiled during the runs (must be 0), from the server's Dr.Jit
kernel history. A camera orbit is measured the same way, for comparison.

Then the view of a 1280×800 window (the image area beside the panel, 936×750
device pixels): each refinement level's frame time for a camera change, and two
drags as the page sends them (one request in flight, interactive frames chosen by
the server's controller to hold its 50 ms budget, then the refined frame): an orbit
and a transfer-function slider. (These frames are timed across HTTP, by the client
and by the server's header, not in this process by :mod:`benchmarks.common.timing`.)

    python benchmarks/viewer/viewer_frame_time.py [--runs 15]     # make bench runs it
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import urllib.request

SCENE = """<scene version="3.0.0">
    <integrator type="raymarch"><boolean name="jitter" value="false"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="3.2, -2.0, 1.2" target="0, 0, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="512"/><integer name="height" value="512"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="volumebox">
        <string name="filename" value="ct_like_256x256x256_uint8.raw"/>
        <float name="spacing" value="0.0078125"/>
        <medium type="classified" name="interior">
            <volume type="datavolume" name="volume">
                <string name="filename" value="ct_like_256x256x256_uint8.raw"/>
                <float name="spacing" value="0.0078125"/>
            </volume>
            <texture type="threecolour" name="transfer_function">
                <rgb name="low" value="0.3, 0.15, 0.05"/>
                <rgb name="mid" value="0.2, 0.6, 0.1"/>
                <rgb name="high" value="0.9, 0.9, 0.8"/>
                <float name="mid_position" value="0.5"/>
                <string name="opacity" value="0 0, 0.15 0, 0.3 0.6, 1 1"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <float name="scale" value="30"/>
        </medium>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.02"/></emitter>
</scene>
"""


#: The image area of a 1280×800 window beside the viewer's panel, device pixels.
VIEW = {"width": 936, "height": 750}


def post(viewer, body: dict, headers: dict | None = None) -> tuple[float, float, int]:
    """(server ms, round-trip ms, kernels compiled) of one render request, sent as the
    page sends it: to the server's root, with the session's token in its header.
    ``headers``: filled with the response's headers."""
    from mitvol.viewer.server import TOKEN_HEADER

    req = urllib.request.Request(viewer.base_url + "api/render", data=json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json", TOKEN_HEADER: viewer.token})
    t0 = time.perf_counter()
    with urllib.request.urlopen(req, timeout=300) as r:
        r.read()
        rtt = 1000.0 * (time.perf_counter() - t0)
        if headers is not None:
            headers.update(r.headers)
        return float(r.headers["X-Render-Ms"]), rtt, int(r.headers["X-Kernels-Compiled"])


def measure(viewer, bodies, runs: int) -> dict:
    server, rtt, compiled = [], [], 0
    for i in range(runs):
        s, r, c = post(viewer, bodies(i))
        server.append(s)
        rtt.append(r)
        compiled += c
    return {"server_ms": statistics.median(server), "round_trip_ms": statistics.median(rtt),
            "server_min_ms": min(server), "server_max_ms": max(server), "compiled": compiled, "runs": runs}


def drag(viewer, bodies, frames: int) -> dict:
    """A drag of ``frames`` interactive requests, one at a time as the page sends
    them, then the refined frame; the level of each frame as the server chose it."""
    server, rtt, levels, compiled = [], [], [], 0
    for i in range(frames):
        h = {}
        s, r, c = post(viewer, {**bodies(i), "preview": True, "view": VIEW}, h)
        server.append(s)
        rtt.append(r)
        levels.append(f"{h['X-Level']}:{h['X-Image-Size']}")
        compiled += c
    h = {}
    s, r, c = post(viewer, {**bodies(frames), "preview": False, "view": VIEW}, h)
    ordered = sorted(server)
    return {"frames": frames, "server_ms": statistics.median(server), "server_p90_ms": ordered[int(0.9 * frames)],
            "server_max_ms": max(server), "round_trip_ms": statistics.median(rtt),
            "levels": {lv: levels.count(lv) for lv in sorted(set(levels))},
            "refined_server_ms": s, "refined_round_trip_ms": r, "refined_size": h["X-Image-Size"],
            "compiled": compiled + c}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=15)
    args = parser.parse_args(argv)

    import numpy as np

    import mitvol  # noqa: F401  (selects libLLVM, registers the plugins)
    import mitvol.viewer
    from mitvol.viewer.refine import LEVELS
    from mitvol.volumes.procedural import ct_like

    folder = tempfile.mkdtemp(prefix="mitvol-viewer-bench-")
    (np.clip(ct_like(256), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).tofile(
        os.path.join(folder, "ct_like_256x256x256_uint8.raw"))
    scene = os.path.join(folder, "ct_like_256.xml")
    with open(scene, "w") as f:
        f.write(SCENE)

    viewer = mitvol.viewer.serve(scene, block=False, state_path=False, quiet=True)
    try:
        post(viewer, {"state": {}})                               # compiles the 512² kernel
        post(viewer, {"state": {}, "preview": True})              # and the preview's
        for k in range(3):                                        # warm the caches
            post(viewer, {"state": {"transfer": {"mid_position": 0.4 + 0.05 * k}}})
        tf_changes = [
            lambda i: {"mid_position": 0.3 + 0.02 * (i % 10)},
            lambda i: {"low": [0.3, 0.1 + 0.01 * (i % 10), 0.05]},
            lambda i: {"opacity": [[0, 0], [0.15, 0], [0.3, 0.4 + 0.02 * (i % 10)], [1, 1]]},
            lambda i: {"scale": 20.0 + i},
        ]
        results = {
            "transfer function, 512x512": measure(
                viewer, lambda i: {"state": {"transfer": tf_changes[i % 4](i)}}, args.runs),
            "camera orbit, 512x512": measure(
                viewer, lambda i: {"state": {"camera": {"origin": [3.2 * np.cos(0.05 * i), -2.0 - 0.05 * i, 1.2]}}},
                args.runs),
        }
        orbit = lambda i: {"state": {"camera": {"origin": [3.2 * np.cos(0.03 * i), -2.0 - 0.03 * i, 1.2]}}}  # noqa: E731
        for level in range(len(LEVELS)):        # compiles each level's kernels once
            post(viewer, {**orbit(0), "view": VIEW, "level": level})
        levels = {}
        for level in range(len(LEVELS)):
            h = {}
            post(viewer, {**orbit(1), "view": VIEW, "level": level}, h)
            levels[f"level {level}, {h['X-Image-Size']}, {h['X-Spp']} spp, step x{LEVELS[level].step_factor:g}"] = \
                measure(viewer, lambda i, lv=level: {**orbit(i), "view": VIEW, "level": lv}, args.runs)
        drags = {
            "orbit drag, 936x750 view": drag(viewer, orbit, 3 * args.runs),
            "mid-position drag, 936x750 view": drag(
                viewer, lambda i: {"state": {"transfer": {"mid_position": 0.3 + 0.01 * (i % 40)}}}, 3 * args.runs),
        }
    finally:
        viewer.stop()
    print(f"{'change':52} {'server ms':>10} {'round trip ms':>14} {'min..max ms':>14} {'compiled':>9}")
    for name, r in (results | levels).items():
        print(f"{name:52} {r['server_ms']:10.1f} {r['round_trip_ms']:14.1f} "
              f"{r['server_min_ms']:6.1f}..{r['server_max_ms']:<6.1f} {r['compiled']:9d}")
    print(f"\n{'drag (budget 50 ms)':34} {'median':>7} {'p90':>6} {'max':>6} {'rtt':>6}  {'refined':>8} {'rtt':>6}  levels")
    for name, r in drags.items():
        print(f"{name:34} {r['server_ms']:7.1f} {r['server_p90_ms']:6.1f} {r['server_max_ms']:6.1f} "
              f"{r['round_trip_ms']:6.1f}  {r['refined_server_ms']:8.1f} {r['refined_round_trip_ms']:6.1f}  "
              f"{r['levels']}  compiled {r['compiled']}")
    print(json.dumps({"frames": results, "levels": levels, "drags": drags}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
