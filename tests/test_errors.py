"""Bad input gets one line: it names what was refused, its value and what was
expected; the exit status is non-zero; nothing is written and an old output is
kept byte for byte; ``--debug`` shows the traceback. The command line is run as a
user runs it (a subprocess); the readers are called directly."""

import os
import struct
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

import mitvol.io as io

ROOT = os.path.join(os.path.dirname(__file__), "..")
SCENE = os.path.join(ROOT, "scenes", "heterogeneous_box.xml")
TINY = ["-D", "res=8", "-D", "spp=1"]
OLD = b"the previous output, which a failed command must leave as it was"


def _mitvol(*args):
    return subprocess.run([sys.executable, "-m", "mitvol.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


def _refused(run, status=None):
    """The one line of a refusal (asserted to be one line, without a traceback)."""
    assert run.returncode != 0, run.stdout + run.stderr
    if status is not None:
        assert run.returncode == status, run.stderr
    assert "Traceback" not in run.stderr
    lines = run.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mitvol: "), run.stderr
    assert "rendered in" not in run.stdout
    return lines[0]


@pytest.fixture
def old_output(tmp_path):
    out = tmp_path / "out.exr"
    out.write_bytes(OLD)
    yield out
    assert out.read_bytes() == OLD                       # the old output kept
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def _scene(tmp_path, body, name="scene.xml"):
    path = tmp_path / name
    path.write_text(f'<scene version="3.0.0">{body}</scene>')
    return path


SENSOR = ('<sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" '
          'up="0, 1, 0"/></transform><sampler type="independent"><integer name="sample_count" value="1"/>'
          '</sampler><film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>'
          '<string name="pixel_format" value="{pixel_format}"/></film></sensor>')
SPHERE = '<shape type="sphere"><bsdf type="diffuse"/></shape><emitter type="constant"/>'


# ------------------------------------------------------------ spp, seed, film


def test_zero_spp_from_the_scene_is_refused_before_rendering(old_output):
    # the scene's <default name="spp"> set to 0 with -D: a SIGFPE with no message before
    run = _mitvol("render", SCENE, "-o", old_output, "-D", "res=8", "-D", "spp=0")
    line = _refused(run, 1)
    assert "sample_count is 0" in line and "at least 1" in line


@pytest.mark.parametrize("option", [["--spp", "0"], ["--spp", "-1"], ["--seed", "-1"],
                                    ["--seed", str(2 ** 32)]])
def test_spp_and_seed_out_of_range_are_refused_by_name(option, old_output):
    # --spp 0 rendered the scene's count; --seed -1 printed a nanobind type dump
    line = _refused(_mitvol("render", SCENE, "-o", old_output, *TINY, *option), 2)
    assert f"{option[0]} {option[1]} is invalid: expected an integer" in line


@pytest.mark.parametrize("res", ["0", "60000"])
def test_film_size_out_of_range_is_refused_with_the_cap(res, old_output):
    # Dr.Jit's "jit_var_shr(...): operands have incompatible sizes" before
    line = _refused(_mitvol("render", SCENE, "-o", old_output, "-D", f"res={res}", "-D", "spp=1"), 1)
    assert f"film's size {res}×{res} is invalid" in line and "1 to 16384" in line


def test_too_many_samples_for_one_pass_are_refused_before_rendering(old_output):
    line = _refused(_mitvol("render", SCENE, "-o", old_output, "-D", "res=16384", "-D", "spp=17"), 1)
    assert "16384×16384 pixels at 17 spp" in line and "2^32" in line


# ------------------------------------------------------------ output


def test_formats_without_aovs_write_the_image_and_say_so_before_rendering(tmp_path):
    # .hdr and .pfm failed with a traceback after the whole render
    scene = _scene(tmp_path, '<integrator type="aov"><string name="aovs" value="dd:depth"/>'
                   '<integrator type="path"/></integrator>' + SENSOR.format(pixel_format="rgb") + SPHERE)
    for ext in ("hdr", "pfm"):
        out = tmp_path / f"image.{ext}"
        run = _mitvol("render", scene, "-o", out)
        assert run.returncode == 0, run.stderr
        assert run.stderr.startswith(f"mitvol: note: {out} holds the image only") and "Traceback" not in run.stderr
        assert "dd are left out (write .exr to keep them)" in run.stderr
        image = mi.Bitmap(str(out))
        assert image.pixel_format() == mi.Bitmap.PixelFormat.RGB and list(image.size()) == [8, 8]


def test_png_keeps_the_alpha_of_an_rgba_film(tmp_path):
    scene = _scene(tmp_path, '<integrator type="path"/>' + SENSOR.format(pixel_format="rgba")
                   + '<shape type="sphere"><bsdf type="diffuse"/></shape>')
    assert _mitvol("render", scene, "-o", tmp_path / "a.exr", "--seed", "5").returncode == 0
    assert _mitvol("render", scene, "-o", tmp_path / "a.png", "--seed", "5").returncode == 0
    exr = np.array(mi.Bitmap(str(tmp_path / "a.exr")))
    png = np.array(mi.Bitmap(str(tmp_path / "a.png")))
    assert png.shape == (8, 8, 4)
    assert 0 < exr[..., 3].min() < 1 or exr[..., 3].min() == 0 < exr[..., 3].max()   # a real alpha
    np.testing.assert_allclose(png[..., 3], np.round(255 * exr[..., 3]), atol=1)


def test_output_folder_missing_is_refused_before_rendering(tmp_path):
    out = tmp_path / "missing" / "out.exr"
    line = _refused(_mitvol("render", SCENE, "-o", out, *TINY), 2)
    assert str(out) in line and "does not exist" in line
    assert not (tmp_path / "missing").exists()


def test_output_that_is_a_folder_is_refused(tmp_path):
    out = tmp_path / "out.exr"
    out.mkdir()
    line = _refused(_mitvol("render", SCENE, "-o", out, *TINY), 2)
    assert f"{out}: is a folder" in line
    assert out.is_dir() and not list(out.iterdir())


def test_output_below_a_file_is_refused(tmp_path, old_output):
    line = _refused(_mitvol("render", SCENE, "-o", old_output / "x.exr", *TINY), 2)
    assert "is not a folder" in line


def test_output_in_an_unwritable_folder_is_one_line():
    # /sys refuses new files even to root (for whom os.access says yes, so this is
    # the failure of the write itself, after rendering)
    line = _refused(_mitvol("render", SCENE, "-o", "/sys/mitvol-test.exr", *TINY))
    assert "/sys/mitvol-test.exr" in line and "ermission" in line
    assert not os.path.exists("/sys/mitvol-test.exr")


@pytest.mark.parametrize("name", ["out\n.exr", "out\r.png", "o\x1but.exr"])
def test_output_names_with_control_characters_are_refused(name, tmp_path):
    line = _refused(_mitvol("render", SCENE, "-o", tmp_path / name, *TINY), 2)
    assert "control character" in line
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------ variant, scene, plugins


def test_a_non_jit_variant_is_refused_naming_the_expected_ones(old_output):
    line = _refused(_mitvol("render", SCENE, "-o", old_output, *TINY, "--variant", "scalar_rgb"), 2)
    assert "--variant 'scalar_rgb' is not supported" in line and "llvm_ad_rgb" in line


@pytest.mark.parametrize("args", [
    ["render", "missing.xml", "-o", "OUT"],
    ["render", SCENE, "-o", "OUT", "-D", "novalue"],
    ["render", SCENE],                                     # no -o: argparse's error
    ["render", SCENE, "-o", "OUT", "--spp", "many"],
    ["view", SCENE, "-D", "=3"],                           # -D checked before the viewer starts
])
def test_command_line_errors_are_one_line_with_status_2(args, old_output):
    _refused(_mitvol(*[old_output if a == "OUT" else a for a in args]), 2)


@pytest.mark.parametrize("body, expected", [
    ('<integrator type="raymarch"><float name="step_size" value="-1"/></integrator>',
     "scene.xml (line 1, col 25): raymarch: step_size = -1.0 is invalid: expected a finite value > 0"),
    ('<texture type="colourmap"><integer name="samples" value="1"/></texture>',
     "scene.xml (line 1, col 25): colourmap: samples = 1 is invalid"),
    ('<shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior">'
     '<volume type="datavolume" name="sigma_t"><string name="filename" value="nothing.raw"/></volume>'
     '</medium></shape>', 'datavolume: filename = "nothing.raw" was not found'),
    ('<integrator type="path"><integer name="max_depth" value="-5"/></integrator>',
     'scene.xml (line 1, col 25): integrator "path": [MonteCarloIntegrator] "max_depth" must be'),
    ('<integrator type="path">', "Parsing of XML file"),
], ids=["raymarch_step", "colourmap_samples", "datavolume_file", "path_max_depth", "xml_syntax"])
def test_scene_errors_are_mitsubas_location_and_the_plugins_message(body, expected, tmp_path, old_output):
    # Mitsuba put the Python traceback of the plugin's constructor inside its message
    line = _refused(_mitvol("render", _scene(tmp_path, body), "-o", old_output), 1)
    assert expected in line
    assert "[parser.cpp" not in line and "File " not in line


def test_unused_defines_are_listed_on_one_line(old_output):
    line = _refused(_mitvol("render", SCENE, "-o", old_output, *TINY, "-D", "foo=1", "-D", "bar=2"), 1)
    assert "Found unused parameters: $foo=1, $bar=2" in line


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_shows_the_traceback(where, tmp_path, old_output):
    scene = _scene(tmp_path, '<integrator type="raymarch"><float name="step_size" value="-1"/></integrator>')
    args = ["render", scene, "-o", old_output]
    run = _mitvol(*(["--debug", *args] if where == "before" else [*args, "--debug"]))
    assert run.returncode == 1
    assert "Traceback (most recent call last)" in run.stderr and "raymarch.py" in run.stderr
    assert run.stderr.splitlines()[-1].startswith("mitvol: ") and "step_size = -1.0" in run.stderr


# ------------------------------------------------------------ convert


def _npy_header(text: str) -> bytes:
    head = text.encode()
    head += b" " * (63 - (10 + len(head)) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(head)) + head


@pytest.mark.parametrize("name, data, expected", [
    ("cut.npy", _npy_header("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2, 2), "),
     "not a readable .npy file: the header is not a dictionary"),
    ("empty.npy", b"", "the file is empty"),
    ("short_4x4x4_uint8.raw", bytes(60), "4×4×4 uint8 voxels need 64 bytes: the file is truncated"),
    ("text.vol", b"hello", "not a Mitsuba .vol file"),
    ("v2.vol", struct.pack("<3sBi3ii6f", b"VOL", 2, 1, 1, 1, 1, 1, 0, 0, 0, 1, 1, 1) + bytes(4),
     ".vol version is 2: expected 3"),
], ids=["cut_npy_header", "empty_npy", "short_raw", "text_as_vol", "vol_version_2"])
def test_convert_of_a_bad_file_is_one_line_and_keeps_the_output(name, data, expected, tmp_path):
    source = tmp_path / name
    source.write_bytes(data)
    out = tmp_path / "out.vol"
    out.write_bytes(OLD)
    line = _refused(_mitvol("convert", source, out, "--no-progress"), 1)
    assert line.startswith(f"mitvol: convert: {source}: ") and expected in line
    assert out.read_bytes() == OLD


def test_convert_onto_a_folder_is_one_line(tmp_path):
    source = tmp_path / "v.npy"
    np.save(source, np.zeros((2, 2, 2), np.float32))
    (tmp_path / "out.vol").mkdir()
    line = _refused(_mitvol("convert", source, tmp_path / "out.vol", "--no-progress"), 1)
    assert f"{tmp_path / 'out.vol'}: is a folder" in line


# ------------------------------------------------------------ readers and writers


def test_reader_errors_name_the_file(tmp_path):
    raw = tmp_path / "v.raw"
    raw.write_bytes(bytes(8))
    for options in (dict(dims=(2, 2, 0), dtype="uint8"), dict(dims=(2, 2, 2), dtype="float16"),
                    dict(dims=(2, 2, 2), dtype="uint8", byte_order="middle"),
                    dict(dims=(2, 2, 2), dtype="uint8", spacing=(1, 1)),
                    dict(dims=(2, 2, 2), dtype="uint8", offset="a")):
        with pytest.raises(ValueError, match=f"^{raw}: "):
            io.load(raw, **options)
    npy = tmp_path / "flat.npy"
    np.save(npy, np.zeros((2, 0, 2), np.float32))
    with pytest.raises(ValueError, match=f"^{npy}: dims = .* is invalid"):
        io.load(npy)


def test_raw_channels_and_offset_must_be_whole_numbers(tmp_path):
    raw = tmp_path / "v_2x2x2_uint8.raw"
    raw.write_bytes(bytes(16))
    with pytest.raises(ValueError, match=r"channels = 2\.5 is invalid: expected an integer >= 1"):
        io.load(raw, channels=2.5)            # was read as 2 channels
    with pytest.raises(ValueError, match=r"offset = 8\.5 is invalid: expected an integer >= 0"):
        io.load(raw, offset=8.5)


@pytest.mark.parametrize("name", ["e_2x2x2_uint8.raw", "e.npy", "e.vol"])
def test_empty_files_are_called_empty(name, tmp_path):
    path = tmp_path / name
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=f"^{path}: .*empty"):
        io.load(path)


@pytest.mark.parametrize("name", ["a\nb.npy", "tab\t.vol", "del\x7f.raw"])
def test_writers_refuse_control_characters_in_file_names(name, tmp_path):
    volume = io.VolumeData(np.zeros((2, 2, 2), np.uint8))
    with pytest.raises(ValueError, match="control character"):
        io.save(tmp_path / name, volume)
    assert not list(tmp_path.iterdir())


def test_a_long_file_name_that_fits_can_be_written(tmp_path):
    # the temporary file's name was the target's plus 10 characters: past 255 bytes
    path = tmp_path / ("v" * 246 + ".npy")
    io.save(path, io.VolumeData(np.arange(8, dtype=np.uint8).reshape(2, 2, 2)))
    np.testing.assert_array_equal(io.load(path).data, np.arange(8).reshape(2, 2, 2))


# ------------------------------------------------------------ colour map


def test_colour_map_samples_are_capped():
    mi.set_variant("llvm_ad_rgb")
    import mitvol
    mitvol.register()
    with pytest.raises(RuntimeError, match=r"samples = 100000 is invalid: expected an integer from 2 to 65536"):
        mi.load_dict({"type": "colourmap", "samples": 100000})
    mi.load_dict({"type": "colourmap", "samples": 65536})


def test_a_fractional_offset_in_a_scene_is_refused(tmp_path):
    # the plugins' int() read 36.5 as 36 without a word
    raw = tmp_path / "v_2x2x2_uint8.raw"
    raw.write_bytes(bytes(44))
    mi.set_variant("llvm_ad_rgb")
    import mitvol
    mitvol.register()
    with pytest.raises(RuntimeError, match=r"v_2x2x2_uint8\.raw: offset = 36\.5 is invalid: expected an integer"):
        mi.load_dict({"type": "datavolume", "filename": str(raw), "offset": 36.5})
    assert mi.load_dict({"type": "datavolume", "filename": str(raw), "offset": 36}) is not None


def test_a_file_name_too_long_is_refused_before_writing(tmp_path):
    # the temporary file was written in full, then could not take the name
    path = tmp_path / ("v" * 300 + ".npy")
    with pytest.raises(OSError, match=r"the file name is 304 bytes long, expected at most 255"):
        io.save(path, io.VolumeData(np.zeros((2, 2, 2), np.uint8)))
    assert not list(tmp_path.iterdir())
