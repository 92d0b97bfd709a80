"""The demo files in scenes/data/ are what their generator makes, and small."""

from __future__ import annotations

import importlib.util
import os

import mitsuba as mi
import numpy as np

from mitvol.geometry import box_edge_lengths, cube_to_world

ROOT = os.path.join(os.path.dirname(__file__), "..")
DATA = os.path.join(ROOT, "scenes", "data")


def generator():
    spec = importlib.util.spec_from_file_location("make_demo_data", os.path.join(DATA, "make_demo_data.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_shipped_files_match_the_generator(tmp_path):
    gen = generator()
    assert gen.main(["--check"]) == 0
    # ...and --check can fail: a file that differs by one voxel is reported.
    assert gen.main(["--out", str(tmp_path)]) == 0
    path = tmp_path / "shell_48.npy"
    a = np.load(path)
    a[0, 0, 0] ^= 1
    np.save(path, a)
    assert gen.main(["--check", "--out", str(tmp_path)]) == 1


def test_demo_data_is_small():
    total = sum(os.path.getsize(os.path.join(DATA, f)) for f in os.listdir(DATA))
    assert total < 2 << 20


def test_thin_sheets_scene_is_a_cube_through_its_spacing():
    scene = mi.load_file(os.path.join(ROOT, "scenes", "thin_sheets.xml"), res="16")
    np.testing.assert_allclose(box_edge_lengths(cube_to_world(scene.shapes()[0])), (64, 64, 64), rtol=1e-6)
