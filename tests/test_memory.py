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


SCENE_SCRIPT = textwrap.dedent("""
    import json, sys
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import drjit as dr, mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol

    def status_mib(key):
        for line in open("/proc/self/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024

    with open("/proc/self/clear_refs", "w") as f:    # the high-water mark from here on
        f.write("5")
    base = status_mib("VmRSS")
    scene = mi.load_file(sys.argv[1])
    img = mi.render(scene)
    dr.eval(img)
    dr.sync_thread()
    print(json.dumps({"peak_above_mib": status_mib("VmHWM") - base, "mean": float(dr.mean(img.array)[0])}))
""")

SCENE = """<scene version="3.0.0">
    <integrator type="raymarch"><boolean name="jitter" value="false"/></integrator>
    <sensor type="perspective"><float name="fov" value="30"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="64"/></film></sensor>
    <shape type="volumebox"><string name="filename" value="{path}"/><float name="spacing" value="{spacing}"/>
        <medium type="classified" name="interior">
            <volume type="datavolume" name="volume"><string name="filename" value="{path}"/>
                <float name="spacing" value="{spacing}"/></volume>
            <texture type="threecolour" name="transfer_function"><string name="opacity" value="0 0, 0.5 0, 1 20"/></texture>
            <texture type="blinn_phong" name="shading"/>
        </medium></shape>
    <emitter type="directional"><vector name="direction" value="0, 0, -1"/></emitter>
    <emitter type="constant"/>
</scene>"""


def test_a_scene_naming_a_512_cubed_uint8_file_peaks_below_five_bytes_per_voxel(tmp_path):
    # Issue 13's memory goal: the data's own size (1 B/voxel) + 4 B/voxel while rendering
    # shaded. The file is read straight into the float32 grid (widened in place) and the
    # brick ranges are reduced a layer at a time, so the peak is the grid and little more
    n = 512
    data = np.zeros((n, n, n), np.uint8)
    data[100:400, 50:450, 200:300] = 200
    np.save(tmp_path / "v.npy", data)
    del data
    (tmp_path / "v.xml").write_text(SCENE.format(path=tmp_path / "v.npy", spacing=1.0 / n))    # a unit cube
    run = subprocess.run([sys.executable, "-c", SCENE_SCRIPT, str(tmp_path / "v.xml")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    stats = json.loads(run.stdout.strip().splitlines()[-1])
    per_voxel = stats["peak_above_mib"] * 2**20 / n**3
    assert 4.0 <= per_voxel < 5.0, stats                 # the float32 grid is there, and not much else
    assert 0.0 < stats["mean"] < 1.0                     # it rendered something
