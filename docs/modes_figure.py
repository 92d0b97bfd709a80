"""Renders docs/modes.png: every mode of raymarch on the MRI and the CT-like scan.

    .venv/bin/python docs/modes_figure.py        (about a minute on two cores)
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mitvol.llvm import select_libllvm  # noqa: E402

select_libllvm()
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

mi.set_variant("llvm_ad_rgb")
import mitvol  # noqa: E402,F401
from mitvol.io.images import write_image_atomic  # noqa: E402

RES = 160
MODES = [("composite", {}), ("mip", {}), ("minip", {"window_max": 0.6}), ("average", {"window_max": 0.35}),
         ("attenuated_mip", {"attenuation": 0.05}), ("additive", {}), ("iso", {"iso_value": 90.0})]
SCENES = ["mni152", "ct_like"]


def render(scene_name, mode, extra):
    scene = mi.load_file(os.path.join("scenes", f"{scene_name}.xml"), res=str(RES))
    integrator = mi.load_dict({"type": "raymarch", "jitter": False, "mode": mode, **extra})
    image = np.array(mi.render(scene, integrator=integrator, spp=1))[..., :3]
    return np.clip(image if mode != "additive" else image / max(image.max(), 1e-6), 0, 1)


rows = [np.concatenate([render(s, m, e) for m, e in MODES], axis=1) for s in SCENES]
grid = np.concatenate(rows, axis=0).astype(np.float32)
write_image_atomic(mi.Bitmap(grid), os.path.join(os.path.dirname(os.path.abspath(__file__)), "modes.png"))
print("wrote docs/modes.png:", " | ".join(m for m, _ in MODES), "; rows:", ", ".join(SCENES))
