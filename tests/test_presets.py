"""Presets (mitvol.transfer.presets, the classified medium's ``preset``) against the
table of docs/transfer_functions.md, read here, and computed here in float64: every
preset renders on the CT-like scan and the MRI; a preset's transfer function is the
documented points in data units, so the same HU get the same colour and opacity
whatever the scan's range; conflicting input is refused by name; a DICOM series'
WindowCenter/WindowWidth seed the window preset; the first run (make render) renders."""

import math
import os
import re
import shlex
import subprocess

import mitsuba as mi
import numpy as np
import pytest
from pydicom import uid
from pydicom.dataset import Dataset
from pydicom.sequence import Sequence

from mitvol import io
from mitvol.io.scene_dict import classified_volume
from mitvol.media.classified import ClassifiedMedium
from mitvol.transfer import presets
import dicomtools

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = os.path.join(ROOT, "scenes")
DOC = os.path.join(ROOT, "docs", "transfer_functions.md")
RAMP = 9                                    # the documented ramps' point count


# ---------------------------------------------------------------------- the documented table


def srgb_decode(c):
    """IEC 61966-2-1's sRGB decoding, written out here (display value to linear)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def documented():
    """name -> row of the Presets table: colour and opacity points (or ramp ends), shading."""
    text = open(DOC, encoding="utf-8").read()
    section = text.split("\n## Presets\n", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 6 or not cells[0].startswith("`"):
            continue
        name, _, colour, opacity, shading, _ = cells
        rows[name.strip("`")] = {"colour": colour, "opacity": opacity, "shading": shading}
    return rows


def points(cell, channels):
    """``"x: a b c; x: …"`` -> float64 array (n, 1 + channels)."""
    out = []
    for item in cell.split(";"):
        x, values = item.split(":")
        row = [float(x)] + [float(v) for v in values.split()]
        assert len(row) == 1 + channels, cell
        out.append(row)
    return np.array(out)


def ramp(cell, window=None):
    """A documented grey ramp's ends (``c - w/2`` and ``c + w/2`` for the window's)."""
    m = re.fullmatch(r"grey ramp: display 0 at (.+) to 1 at (.+)", cell)
    assert m, cell
    if window is not None:
        c, w = window
        return c - w / 2, c + w / 2
    return float(m.group(1)), float(m.group(2))


def shading_of(cell):
    if cell == "none":
        return None
    m = re.fullmatch(r"Blinn–Phong (.+)", cell)
    assert m, cell
    return {k: float(v) for k, v in (item.split() for item in m.group(1).split(", "))}


DOCUMENTED = documented()


def truth(name, x, window=None):
    """The documented preset at data values ``x`` (float64): linear-RGB colour (n, 3),
    per-voxel alpha (n,). Colour points are linearised, then interpolated (np.interp:
    linear, clamped); a ramp is display value 0 to 1 at its 9 evenly spaced points."""
    row = DOCUMENTED[name]
    x = np.asarray(x, np.float64)
    if row["colour"].startswith("grey ramp"):
        a, b = ramp(row["colour"], window)
        t = np.linspace(0, 1, RAMP)
        grey = np.interp(x, a + t * (b - a), srgb_decode(t))
        colour = np.stack([grey] * 3, axis=1)
    else:
        pts = points(row["colour"], 3)
        lin = srgb_decode(pts[:, 1:])
        colour = np.stack([np.interp(x, pts[:, 0], lin[:, k]) for k in range(3)], axis=1)
    if window is not None:
        c, w = window
        alpha = np.interp(x, [c - w / 2, c + w / 2], [0.0, 0.5])
    else:
        pts = points(row["opacity"], 1)
        alpha = np.interp(x, pts[:, 0], pts[:, 1])
    return colour, alpha


def test_documented_table_is_the_module():
    """Every preset is in the table and the table's points are the module's."""
    assert sorted(DOCUMENTED) == sorted(presets.names())
    for name, row in DOCUMENTED.items():
        p = presets.get(name)
        assert shading_of(row["shading"]) == p.shading, name
        if p.window:
            continue
        colour, opacity = p.points()
        if row["colour"].startswith("grey ramp"):
            a, b = ramp(row["colour"])
            np.testing.assert_allclose(colour[:, 0], np.linspace(a, b, RAMP), rtol=0, atol=1e-9)
            np.testing.assert_allclose(colour[:, 1:], np.repeat(np.linspace(0, 1, RAMP)[:, None], 3, 1))
        else:
            np.testing.assert_array_equal(colour, points(row["colour"], 3), err_msg=name)
        np.testing.assert_array_equal(opacity, points(row["opacity"], 1), err_msg=name)


# ---------------------------------------------------------------------- media of synthetic scans


def ramp_grid(lo, hi, n=8):
    """A grid whose voxels run from ``lo`` to ``hi`` (float32), as a gridvolume dict."""
    data = np.linspace(lo, hi, n ** 3, dtype=np.float64).reshape(n, n, n, 1).astype(np.float32)
    return {"type": "gridvolume", "data": mi.TensorXf(data),
            "to_world": mi.ScalarTransform4f().scale(0.5)}           # voxel edge 0.5 / 8


def medium(volume, **props):
    """The classified medium built directly, so that its ValueError is raised as is."""
    p = mi.Properties("classified")
    p["volume"] = mi.load_dict(volume) if isinstance(volume, dict) else volume
    for key, value in props.items():
        p[key] = mi.load_dict(value) if isinstance(value, dict) else value
    return ClassifiedMedium(p)


def classify(m, raw):
    """The medium's transfer function at raw data values: (colour (n, 3), alpha per voxel)."""
    lo, hi = float(m.range_min[0]), float(m.range_max[0])
    u = mi.Float(((np.asarray(raw, np.float64) - lo) / (hi - lo)).astype(np.float32))
    tf = m.transfer_function
    colour = np.array(tf.eval_colour(u), np.float64).T
    σ = np.array(tf.eval_extinction(u), np.float64) * float(m.scale[0])
    voxel = 0.5 / 8
    return colour, 1.0 - np.exp(-σ * voxel)


def probe(name, lo, hi, window=None):
    """Data values to check at: every documented point in [lo, hi], the midpoints between
    them and a few values each side of them (not on a step, where float32 rounding of the
    position decides the side)."""
    row = DOCUMENTED[name]
    xs = []
    for cell, ch in ((row["colour"], 3), (row["opacity"], 1)):
        if cell.startswith("grey ramp"):
            a, b = ramp(cell, window)
            xs += list(np.linspace(a, b, 2 * RAMP - 1))
        elif "c - w/2" not in cell:
            xs += list(points(cell, ch)[:, 0])
    xs = np.unique(np.clip(xs, lo, hi))
    mids = (xs[1:] + xs[:-1]) / 2
    near = np.concatenate([xs - 3.0, xs + 3.0])
    return np.unique(np.clip(np.concatenate([xs, mids, near]), lo, hi))


@pytest.mark.parametrize("name", [n for n in presets.names() if not presets.get(n).window])
def test_transfer_function_is_the_documented_points_in_data_units(name):
    lo, hi = -1024.0, 3071.0
    m = medium(ramp_grid(lo, hi), preset=name)
    assert (float(m.range_min[0]), float(m.range_max[0])) == (lo, hi)   # the data's, then fixed
    x = probe(name, lo, hi)
    # Steps of the opacity are 1 HU wide (ct-lung: 0 to 0.15 from -600 to -599): float32 u
    # of a 4095 HU range is good to 2.4e-4 HU there
    colour, alpha = classify(m, x)
    want_colour, want_alpha = truth(name, x)
    np.testing.assert_allclose(colour, want_colour, rtol=0, atol=2e-5, err_msg=name)
    np.testing.assert_allclose(alpha, np.minimum(want_alpha, 1 - 1e-7), rtol=0, atol=1e-4, err_msg=name)
    assert float(m.scale[0]) == presets.get(name).scale
    assert (m.shading is None) == (presets.get(name).shading is None)
    if m.shading is not None:
        for key, value in presets.get(name).shading.items():
            assert float(getattr(m.shading, key)[0]) == pytest.approx(value, rel=1e-7)


def test_same_hu_same_colour_whatever_the_range():
    """Three scans: HU over [-1024, 3071], HU over [-900, 1800] and 12-bit CT stored as
    uint16 with an offset (v = HU + 1024, rescale_intercept -1024): at the same HU the
    same colour and opacity, and both the documented ones."""
    hu = np.array([-850.0, -600.5, -300, -16.4458, 0, 200, 641.385, 1000, 1750])
    for name in ("ct-bone", "ct-lung", "ct-muscle"):
        a = medium(ramp_grid(-1024, 3071), preset=name)
        b = medium(ramp_grid(-900, 1800), preset=name)
        c = medium(ramp_grid(0, 4095), preset=name, rescale_intercept=-1024.0)
        ca, aa = classify(a, hu)
        cb, ab = classify(b, hu)
        cc, ac = classify(c, hu + 1024)
        want, want_alpha = truth(name, hu)
        for colour, alpha in ((ca, aa), (cb, ab), (cc, ac)):
            np.testing.assert_allclose(colour, want, rtol=0, atol=2e-5, err_msg=name)
            np.testing.assert_allclose(alpha, want_alpha, rtol=0, atol=1e-4, err_msg=name)
        # The ranges differ, so the points' u positions do
        pa, pb = (np.array(m.transfer_function.colour_positions) for m in (a, b))
        assert pa.shape != pb.shape or not np.allclose(pa, pb)


def test_explicit_range_scale_and_shading_win():
    shading = {"type": "blinn_phong", "k_s": 0.7}
    m = medium(ramp_grid(-1024, 3071), preset="ct-bone", range_min=-500.0, range_max=1000.0, scale=2.5,
               shading=shading)
    assert (float(m.range_min[0]), float(m.range_max[0]), float(m.scale[0])) == (-500.0, 1000.0, 2.5)
    assert float(m.shading.k_s[0]) == pytest.approx(0.7)
    x = np.array([-400.0, -16.4458, 300, 641.385, 900])
    colour, alpha = classify(m, x)
    want, want_alpha = truth("ct-bone", x)
    np.testing.assert_allclose(colour, want, rtol=0, atol=2e-5)
    # σ scaled by 2.5: alpha at one voxel is 1 - (1 - α)^2.5
    np.testing.assert_allclose(alpha, 1 - (1 - want_alpha) ** 2.5, rtol=0, atol=1e-4)


def test_window_preset_maps_the_windows_ends_to_0_and_1():
    m = medium(ramp_grid(-1024, 3071), preset="ct-window", window_center=40.0, window_width=400.0)
    x = np.array([-1000, -160, -159, -60, 40, 140, 239, 240, 1000], np.float64)
    colour, alpha = classify(m, x)
    want, want_alpha = truth("ct-window", x, window=(40.0, 400.0))
    np.testing.assert_allclose(colour, want, rtol=0, atol=2e-5)
    np.testing.assert_allclose(alpha, want_alpha, rtol=0, atol=1e-4)
    ends, _ = classify(m, [-160.0, 240.0])
    np.testing.assert_allclose(ends, [[0, 0, 0], [1, 1, 1]], rtol=0, atol=1e-6)
    # Without a window: the data's range is the window
    m = medium(ramp_grid(-1000, 2000), preset="ct-window")
    ends, alpha = classify(m, [-1000.0, 500.0, 2000.0])
    np.testing.assert_allclose(ends[[0, 2]], [[0, 0, 0], [1, 1, 1]], rtol=0, atol=1e-6)
    np.testing.assert_allclose(ends[1], srgb_decode([0.5] * 3), rtol=0, atol=3e-3)   # 9-point ramp


# ---------------------------------------------------------------------- refusals


def one_line(error, *parts):
    text = str(error.value)
    assert "\n" not in text, text
    for p in parts:
        assert p in text, (p, text)


@pytest.mark.parametrize("props, parts", [
    ({"preset": "ct-bone", "transfer_function": {"type": "threecolour"}},
     ('preset = "ct-bone"', "a transfer_function (threecolour)", "expected one")),
    ({"preset": "ct-bones"}, ('preset = "ct-bones" is not known', "ct-bone", "mr-t1-brain")),
    ({"window_center": 40.0, "window_width": 400.0}, ("window_center, window_width given without a preset",)),
    ({"rescale_slope": 2.0}, ("rescale_slope given without a preset",)),
    ({"preset": "ct-window", "window_center": 40.0}, ("window_center is given without window_width",)),
    ({"preset": "ct-bone", "window_center": 40.0, "window_width": 400.0},
     ('preset = "ct-bone" does not take one', 'expected preset = "ct-window"')),
    ({"preset": "ct-window", "window_center": 40.0, "window_width": 0.0},
     ("window_center = 40.0, window_width = 0.0 is invalid",)),
    ({"preset": "ct-bone", "rescale_slope": 0.0}, ("rescale_slope = 0.0 is invalid", "> 0")),
    ({"preset": "ct-bone", "rescale_intercept": math.inf}, ("rescale_intercept = inf is invalid",)),
    ({"preset": "ct-bone", "window_width": "wide"}, ("window_width = 'wide' is invalid", "a number")),
])
def test_conflicting_or_bad_input_refused_by_name(props, parts):
    with pytest.raises(ValueError) as e:
        medium(ramp_grid(-1024, 3071), **props)
    one_line(e, "classified", *parts)


def test_python_api_refusals_and_listing():
    assert presets.names("ct") == [n for n in presets.names() if n.startswith("ct-")]
    assert presets.names("MR") == ["mr-default", "mr-t1-brain"]
    with pytest.raises(ValueError) as e:
        presets.names("PET")
    one_line(e, "modality = 'PET' is invalid", "CT, MR")
    with pytest.raises(ValueError) as e:
        presets.build("ct-bone", (3071, -1024))
    one_line(e, "data range = (3071.0, -1024.0) is invalid")
    with pytest.raises(ValueError) as e:
        presets.build("ct-bone", (-1024, 3071), voxel_size=0)
    one_line(e, "voxel size = 0.0 is invalid")
    for name in presets.names():
        text = presets.describe(name)
        assert text.startswith(f"{name} (") and "source:" in text


# ---------------------------------------------------------------------- DICOM's window


def write_windowed_series(folder, center, width):
    """Four 5×6 CT slices (HU = stored − 1024), each stating the window(s) given."""
    stored = (np.arange(4 * 5 * 6).reshape(4, 5, 6) * 20 + 24).astype(np.uint16)
    series, study = uid.generate_uid(), uid.generate_uid()
    os.makedirs(folder, exist_ok=True)
    for k, plane in enumerate(stored):
        ds = dicomtools.image_dataset(plane, series=series, study=study, position=(0.0, 0.0, 1.25 * k),
                                      orientation=dicomtools.AXIAL, instance=k + 1)
        if center is not None:
            ds.WindowCenter, ds.WindowWidth = center, width
        dicomtools.save(ds, os.path.join(folder, f"IM{k}"))
    return stored.astype(np.int32) - 1024


def test_dicom_window_kept_and_seeds_the_window_preset(tmp_path):
    hu = write_windowed_series(tmp_path / "ct", "40", "400")
    vol = io.load(tmp_path / "ct")
    np.testing.assert_array_equal(vol.data, hu)
    assert vol.metadata == {"WindowCenter": 40.0, "WindowWidth": 400.0}
    assert presets.window_of(vol) == (40.0, 400.0)
    c, w = presets.window_of(vol)
    box = classified_volume(vol.data)
    box["interior"].update(preset="ct-window", window_center=c, window_width=w)
    m = mi.load_dict(box).interior_medium()
    lo, hi = float(m.range_min[0]), float(m.range_max[0])
    assert (lo, hi) == (float(hu.min()), float(hu.max()))
    u = mi.Float(((np.array([c - w / 2, c + w / 2]) - lo) / (hi - lo)).astype(np.float32))
    ends = np.array(m.transfer_function.eval_colour(u), np.float64).T
    np.testing.assert_allclose(ends, [[0, 0, 0], [1, 1, 1]], rtol=0, atol=1e-6)


def test_dicom_several_windows_keep_the_first_and_none_keeps_none(tmp_path):
    write_windowed_series(tmp_path / "two", ["40", "300"], ["400", "1500"])
    assert io.load(tmp_path / "two").metadata == {"WindowCenter": 40.0, "WindowWidth": 400.0}
    write_windowed_series(tmp_path / "none", None, None)
    vol = io.load(tmp_path / "none")
    assert vol.metadata == {} and presets.window_of(vol) is None


def test_enhanced_dicom_window_from_the_frame_voi_lut_sequence(tmp_path):
    stored = (np.arange(3 * 4 * 5).reshape(3, 4, 5) * 10 + 24).astype(np.uint16)
    positions = [(0.0, 0.0, 2.0 * k) for k in range(3)]
    ds = dicomtools.enhanced_ct(stored, positions, dicomtools.AXIAL, (0.5, 0.5), slope=1, intercept=-1024)
    voi = Dataset()
    voi.WindowCenter, voi.WindowWidth = "-500", "1400"
    ds.SharedFunctionalGroupsSequence[0].FrameVOILUTSequence = Sequence([voi])
    dicomtools.save(ds, str(tmp_path / "enhanced.dcm"))
    assert io.load(tmp_path / "enhanced.dcm").metadata == {"WindowCenter": -500.0, "WindowWidth": 1400.0}


# ---------------------------------------------------------------------- renders


def render(scene_file, **defines):
    scene = mi.load_file(os.path.join(SCENES, scene_file), res="12", **defines)
    return np.array(mi.render(scene, spp=1), np.float64)


#: Which presets are meant for which scan (the others must still render finite images;
#: ct-lung's -600..-400 HU, say, is not in an 8-bit MRI at all).
OWN = {"first_run_ct.xml": [n for n in presets.names() if n.startswith("ct-")],
       "first_run_mri.xml": presets.names("MR") + ["ct-window"]}


@pytest.mark.parametrize("scene_file", ["first_run_ct.xml", "first_run_mri.xml"])
def test_every_preset_renders_finite_images_on_the_ct_like_scan_and_the_mri(scene_file):
    background = None
    for name in presets.names():
        image = render(scene_file, preset=name)
        assert np.all(np.isfinite(image)), name
        if background is None:
            # The corner pixel sees the environment only (the volumes sit in the middle)
            background = image[0, 0, :3]
        if name in OWN[scene_file]:
            assert np.abs(image[..., :3] - background).max() > 0.02, (scene_file, name)
    # The MIP preset in the mode it is meant for
    scene = mi.load_file(os.path.join(SCENES, scene_file), res="12", preset="ct-angio-mip")
    mip = np.array(mi.render(scene, integrator=mi.load_dict({"type": "raymarch", "mode": "mip"}), spp=1))
    assert np.all(np.isfinite(mip)) and mip[..., :3].max() > 0.1


def make_recipe(target):
    """The commands of a Makefile target (tab-indented lines after ``target:``)."""
    lines = open(os.path.join(ROOT, "Makefile"), encoding="utf-8").read().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"{target}:"))
    recipe = []
    for line in lines[start + 1:]:
        if not line.startswith("\t"):
            break
        recipe.append(line.strip().lstrip("@"))
    return recipe


def test_make_render_renders_the_first_run(tmp_path):
    """``make render``'s commands, run as written (set-up aside) in a copy of the root:
    each writes its PNG, and the volumes show in it."""
    for entry in ("scenes", "docs", "mitvol", ".venv"):
        os.symlink(os.path.join(ROOT, entry), tmp_path / entry)
    written = []
    for command in make_recipe("render"):
        command = command.replace("$(BIN)", os.path.join(ROOT, ".venv", "bin"))
        if command.startswith("mkdir"):
            os.makedirs(tmp_path / "out", exist_ok=True)
            continue
        argv = shlex.split(command)
        done = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, (command, done.stderr)
        written.append(argv[argv.index("-o") + 1])
    assert written == ["out/first_run.png", "out/tf_three_colour.png"]
    first = np.array(mi.Bitmap(str(tmp_path / "out" / "first_run.png")), np.float64)
    assert first.shape == (384, 768, 3)
    for half in (first[:, :384], first[:, 384:]):             # the MRI, the CT-like scan
        assert np.abs(half - half[0, 0]).max() > 50, "a panel shows its background only"
    three = np.array(mi.Bitmap(str(tmp_path / "out" / "tf_three_colour.png")), np.float64)
    assert np.abs(three - three[0, 0]).max() > 50


def test_readme_opens_with_the_first_run_picture():
    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    head = readme.split("\n## ", 1)[0]
    assert "![" in head and "docs/first_run.png" in head and "docs/first_run.py" in readme
    picture = os.path.join(ROOT, "docs", "first_run.png")
    assert os.path.getsize(picture) <= 300_000
    assert np.array(mi.Bitmap(picture)).shape == (384, 768, 3)
