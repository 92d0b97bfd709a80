"""The ``mitvol`` command line, run as a user runs it (a subprocess)."""

import os
import subprocess
import warnings
import sys

import mitsuba as mi
import numpy as np
import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")
SCENE = os.path.join(ROOT, "scenes", "heterogeneous_box.xml")


def _mitvol(*args):
    return subprocess.run([sys.executable, "-m", "mitvol.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_render_writes_exr_equal_to_a_python_render(tmp_path):
    out = tmp_path / "box.exr"
    run = _mitvol("render", SCENE, "-o", str(out), "-D", "res=24", "--spp", "2", "--seed", "3")
    assert run.returncode == 0, run.stderr
    assert "rendered in" in run.stdout and " s" in run.stdout
    written = np.array(mi.Bitmap(str(out)))
    scene = mi.load_file(SCENE, res="24")
    expected = np.array(mi.render(scene, spp=2, seed=3))
    assert written.shape == expected.shape
    np.testing.assert_allclose(written, expected, atol=1e-6)


def test_render_png_and_volpath(tmp_path):
    out = tmp_path / "ref.png"
    run = _mitvol("render", SCENE, "-o", str(out), "-D", "res=16", "-D", "integrator=volpath", "--spp", "4")
    assert run.returncode == 0, run.stderr
    img = np.array(mi.Bitmap(str(out)))
    assert img.shape == (16, 16, 3) and img.dtype == np.uint8


@pytest.mark.parametrize("args, message", [
    (["render", "missing.xml", "-o", "x.exr"], "does not exist"),
    (["render", SCENE, "-o", "x.tiff"], "unsupported extension"),
    (["render", SCENE, "-o", "x.exr", "-D", "novalue"], "expected key=value"),
    (["render", SCENE, "-o", "x.exr", "--spp", "-1"], "--spp -1"),
    (["render", SCENE, "-o", "x.exr", "--variant", "nonsense"], "--variant 'nonsense'"),
])
def test_bad_arguments_are_refused_by_name(args, message, tmp_path):
    run = _mitvol(*[str(tmp_path / a) if a.startswith("x.") else a for a in args])
    assert run.returncode != 0
    assert message in run.stderr
    assert not list(tmp_path.iterdir())       # nothing half-written


def test_failed_render_leaves_no_output(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><integrator type="raymarch"/>'
                   '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>'
                   '<integer name="height" value="8"/></film></sensor>'
                   '<shape type="sphere"/></scene>')      # no volume: the render fails
    out = tmp_path / "out.exr"
    run = _mitvol("render", str(bad), "-o", str(out))
    assert run.returncode != 0
    assert "no volume" in run.stderr
    assert "Traceback" not in run.stderr          # a message, not a crash
    assert not out.exists()


def test_errors_and_warnings_are_one_line_each(monkeypatch, capsys):
    # what any subcommand raises or warns, through main: 'mitvol: ...', one line each
    from mitvol import cli

    def noisy(args):
        warnings.warn("first line\nsecond line")
        raise KeyError("k")
    monkeypatch.setattr(cli, "cmd_render", noisy)
    assert cli.main(["render", SCENE, "-o", "x.exr"]) == 1
    err = capsys.readouterr().err
    assert err == "mitvol: warning: first line second line\nmitvol: KeyError: 'k'\n"


def test_help_says_which_formats_keep_the_aovs():
    run = _mitvol("render", "--help")
    assert run.returncode == 0
    text = " ".join(run.stdout.split())
    assert ".exr keeps every channel of the film (its AOVs included)" in text
    assert "leave out the AOVs" in text
