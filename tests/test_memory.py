"""A 512³ uint8 volume loads and renders (raymarch, 64×64), within a bounded peak memory.

Runs in a fresh process so that the peak resident size is this volume's alone.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent("""
    import json, resource, sys, time
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import drjit as dr, mitsuba as mi, numpy as np
    mi.set_variant("llvm_ad_rgb")
    import mitvol
    from mitvol import io

    def peak_mib():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    out = {"start_mib": peak_mib()}
    t = time.perf_counter()
    vol = io.load(sys.argv[1])
    out["load_s"], out["load_mib"] = time.perf_counter() - t, peak_mib()
    t = time.perf_counter()
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raymarch", "jitter": False},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 1600], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}},
        "box": io.shape_dict(vol, scale=0.01),
        "env": {"type": "constant"},
    })
    del vol
    out["scene_s"], out["scene_mib"] = time.perf_counter() - t, peak_mib()
    grid = mi.traverse(scene)["box.interior_medium.sigma_t.data"]
    out["grid_shape"], out["grid_bytes"] = list(grid.shape), dr.width(grid.array) * 4
    t = time.perf_counter()
    img = mi.render(scene)
    dr.eval(img)
    dr.sync_thread()
    out["render_s"], out["render_mib"] = time.perf_counter() - t, peak_mib()
    np.save(sys.argv[2], np.array(img)[..., 0])
    print(json.dumps(out))
""")


def test_512_cubed_uint8_loads_and_renders(tmp_path):
    n = 512
    path = tmp_path / f"big_{n}x{n}x{n}_uint8.raw"
    a = np.zeros((n, n, n), np.uint8)
    a[:, 128:384, 256:] = 1          # a slab filling the +x half of the middle rows
    a.tofile(path)
    del a
    image = tmp_path / "img.npy"
    run = subprocess.run([sys.executable, "-c", SCRIPT, str(path), str(image)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    stats = json.loads(run.stdout.strip().splitlines()[-1])
    print(stats)
    assert stats["grid_shape"] == [n, n, n, 1]
    assert stats["grid_bytes"] == 4 * n ** 3              # float32 on the device: 4 B/voxel
    # Peak: the uint8 file (128 MiB) plus about three float32 copies during set-up.
    assert stats["render_mib"] < 2600, stats
    # Looking down -z with +y up: the slab is the right half of the middle rows.
    img = np.load(image)
    assert img[32, 48] < 0.05 and img[32, 16] > 0.99 and img[4, 48] > 0.99
