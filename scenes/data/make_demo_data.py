"""Regenerates the demo volumes in scenes/data/ from mitvol's procedural volumes.

    python scenes/data/make_demo_data.py            # writes the files next to this script
    python scenes/data/make_demo_data.py --check    # exits 1 if a shipped file differs

Deterministic: the same mitvol gives the same bytes (tests/test_demo_data.py checks
it). Small on purpose (< 2 MB together); the full-size ``ct_like(256)`` is made in
memory by whoever needs it.

==================================  ===========================================================
file                                content
==================================  ===========================================================
marschner_lobb_41x41x41_uint8.raw   Marschner–Lobb signal at 41³ texel centres, × 255
ct_like.nrrd                        ``ct_like(128)`` × 255, uint8, gzip, spacing 1 (a potted tree)
sheets_64x64x32_uint8.raw           five tilted sheets 0.04 thick in [-1, 1]³ sampled at
                                    64×64×32, × 255: spacing 1, 1, 2 shows them as a cube
shell_48.npy                        a spherical shell of thickness 0.03 at 48³, × 255, uint8
==================================  ===========================================================
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def to_uint8(data: np.ndarray) -> np.ndarray:
    """[0, 1] floats to uint8 with rounding (255 = 1)."""
    return np.clip(np.rint(np.asarray(data, np.float64) * 255.0), 0, 255).astype(np.uint8)


def demo_volumes():
    """file name → VolumeData, in the order of the module's table."""
    from mitvol import io
    from mitvol.volumes import procedural as pv

    sheets = pv.sheets((64, 64, 32), count=5, thickness=0.04)
    shell = pv.shell(48, 0.7, 0.03)
    return {
        "marschner_lobb_41x41x41_uint8.raw": io.VolumeData(to_uint8(pv.marschner_lobb(41))),
        "ct_like.nrrd": io.VolumeData(to_uint8(pv.ct_like(128))),
        # The cube sampled at 64×64×32 voxels: spacing 1, 1, 2 makes it a cube again.
        "sheets_64x64x32_uint8.raw": io.VolumeData(to_uint8(sheets / sheets.max())),
        "shell_48.npy": io.VolumeData(to_uint8(shell / shell.max())),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare with the shipped files, write nothing")
    parser.add_argument("--out", default=HERE, help="folder to write to (default: this script's)")
    args = parser.parse_args(argv)
    from mitvol import io

    differ = []
    for name, volume in demo_volumes().items():
        path = os.path.join(args.out, name)
        if args.check:
            if not os.path.exists(path) or not np.array_equal(io.load(path).data, volume.data):
                differ.append(name)
            continue
        io.save(path, volume)
        print(f"{path}: {volume.describe()}, {os.path.getsize(path)} bytes")
    if differ:
        print(f"differ from the generator: {', '.join(differ)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
