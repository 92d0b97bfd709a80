"""Writes the phantom of the transfer-function scenes (scenes/tf_*.xml).

    python scenes/data/make_tf_data.py            # writes tf_phantom_32.vol next to this script
    python scenes/data/make_tf_data.py --check    # exits 1 if the shipped file differs

``tf_phantom_32.vol``: a 32³ head-like phantom in the value range of uint8 CT data
(0–255, stored as float32 in Mitsuba's .vol format, 131 kB), sampled at the texel
centres of [-1, 1]³:

=============  ===================================================  =========
region         where                                                value
=============  ===================================================  =========
air            outside the skull                                    0
skull          a shell 0.72 < r < 0.86                              130
brain          inside, rising gently towards the top (z)           55 – 85
two lesions    Gaussian blobs (σ = 0.16) in the brain               + 160

The lesions are the brightest structure, so that the soft edges of the skull
(which pass through every value from 0 to 130) never classify as lesion.
=============  ===================================================  =========

Edges are soft (a logistic step about a voxel wide) so that no transfer function
sees a jump between two voxels. numpy only, deterministic.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
NAME = "tf_phantom_32.vol"


def phantom(n: int = 32) -> np.ndarray:
    """The phantom, ``[z, y, x]``, float32 in [0, 255]."""
    c = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x ** 2 + y ** 2 + (1.15 * z) ** 2)
    width = 0.5 / n                                   # a quarter voxel: 90 % of a step within a voxel

    def inside(d):                                    # soft indicator of d < 0
        return 1.0 / (1.0 + np.exp(d / width))

    brain = inside(r - 0.72)
    skull = inside(r - 0.86) - brain
    lesions = sum(np.exp(-((x - a) ** 2 + (y - b) ** 2 + (z - h) ** 2) / (2 * 0.16 ** 2))
                  for a, b, h in ((0.25, -0.2, 0.15), (-0.3, 0.25, -0.2)))
    value = 130.0 * skull + brain * (70.0 + 15.0 * z + 160.0 * lesions)
    return np.clip(value, 0.0, 255.0).astype(np.float32)


def vol_bytes(data: np.ndarray) -> bytes:
    """Mitsuba's .vol format: ``VOL``, version 3, float32 encoding, x y z channels,
    the bounding box (ignored unless ``use_grid_bbox``), then data ``[z][y][x]``."""
    z, y, x = data.shape
    header = b"VOL" + struct.pack("<B", 3) + struct.pack("<5i", 1, x, y, z, 1)
    return header + struct.pack("<6f", 0, 0, 0, 1, 1, 1) + np.ascontiguousarray(data, "<f4").tobytes()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the shipped file instead of writing")
    args = parser.parse_args(argv)
    path = os.path.join(HERE, NAME)
    content = vol_bytes(phantom())
    if args.check:
        with open(path, "rb") as f:
            same = f.read() == content
        print(f"{NAME}: {'up to date' if same else 'differs'}")
        return 0 if same else 1
    with open(path, "wb") as f:
        f.write(content)
    print(f"wrote {path} ({len(content)} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
