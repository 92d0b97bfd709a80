"""Renders the README's opening picture: the MRI and the CT-like scan through presets.

    .venv/bin/python docs/first_run.py                      # writes docs/first_run.png
    .venv/bin/python docs/first_run.py -o out/first_run.png # what `make render` does

Left, the MNI152 T1 template (scenes/first_run_mri.xml, preset mr-t1-brain; needs the
``datasets`` extra, which the ``test`` extra installs); right, the shipped procedural
CT-like scan (scenes/first_run_ct.xml, preset ct-bone). Without nilearn the picture
holds the CT-like scan alone, and the script says so. A few seconds at the default
384² per panel.
"""

import argparse
import importlib.util
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from mitvol.llvm import select_libllvm  # noqa: E402

select_libllvm()            # before drjit is imported
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

mi.set_variant("llvm_ad_rgb")
import mitvol  # noqa: E402,F401
from mitvol.io.images import write_image_atomic  # noqa: E402

#: (scene, what it shows), left to right.
PANELS = [("scenes/first_run_mri.xml", "MNI152 T1, mr-t1-brain"),
          ("scenes/first_run_ct.xml", "CT-like scan, ct-bone")]


def render(scene_file: str, res: int) -> np.ndarray:
    scene = mi.load_file(os.path.join(ROOT, scene_file), res=str(res))
    return np.array(mi.render(scene, spp=1), np.float32)[..., :3]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", default=os.path.join(ROOT, "docs", "first_run.png"))
    parser.add_argument("--res", type=int, default=384, help="pixels per panel side (default 384)")
    args = parser.parse_args(argv)
    if args.res < 8:
        parser.error(f"--res {args.res} is invalid: expected at least 8")

    panels = PANELS
    if importlib.util.find_spec("nilearn") is None:
        # The MRI ships inside nilearn's wheel: without it the first run still shows a scan
        print("first_run: nilearn is not installed (pip install 'mitvol[datasets]'): "
              "rendering the CT-like scan alone", file=sys.stderr)
        panels = [p for p in PANELS if "mri" not in p[0]]
    start = time.perf_counter()
    images = [render(scene, args.res) for scene, _ in panels]
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    write_image_atomic(mi.Bitmap(np.concatenate(images, axis=1)), args.output)
    print(f"wrote {args.output} ({' | '.join(label for _, label in panels)}) in "
          f"{time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
