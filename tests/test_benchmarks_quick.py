"""The benchmark suite cannot rot: ``benchmarks/accuracy/run.py --quick`` runs (in a
process of its own, as ``make bench-quick`` does), writes its result files, plots,
fragments and report, and its measured errors meet the documented bounds of
``benchmarks/accuracy/checks.py``. Nothing about time is asserted.

Also, quickly and without rendering: refusals of bad input by name, the report's
fragment assembly, and the equal-error arithmetic on synthetic curves.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"


def run_bench(*args, timeout=300):
    return subprocess.run([sys.executable, str(BENCH / "accuracy" / "run.py"), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench-quick")
    run = run_bench("--quick", "--out", str(out))
    assert run.returncode == 0, run.stderr[-4000:]
    with open(out / "results.json") as f:
        return out, json.load(f), run.stderr


def test_quick_run_writes_its_files(quick):
    out, res, _ = quick
    names = ["results.json", "sweeps.csv", "per_ray.csv", "equal_error.csv", "compile.csv", "scaling_image.csv",
             "scaling_steps.csv", "scaling_grid.csv", "10-speed-vs-error.md", "20-scaling.md", "performance.md",
             "convergence.png", "thresholds.png", "scaling_image.png", "scaling_steps.png", "scaling_grid.png",
             "memory.png"] + [f"error_time_{n}.png" for n in res["scenes"]]
    for name in names:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in [n for n in names if n.endswith(".png")]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert set(res["scenes"]) == {"homogeneous", "transmittance", "marschner_lobb", "ct_like", "dense"}
    assert res["machine"]["cores"] >= 1 and res["machine"]["cpu"] and res["machine"]["date"]

    with open(out / "sweeps.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(res["sweeps"]) > 0
    assert {r["method"] for r in rows} == {"raymarch", "volpath"}
    # volpath only where it can compare: the transmittance scenes.
    assert {r["scene"] for r in rows if r["method"] == "volpath"} == {"homogeneous", "transmittance"}

    report = (out / "performance.md").read_text()
    for heading in ("## Speed against error", "### Equal-error comparison", "### Convergence order",
                    "## Scaling of `raymarch`", "### Grid resolution and memory"):
        assert heading in report, heading
    assert "volpath` has no emission in Mitsuba 3.9" in report
    assert "error_time_marschner_lobb.png" in report and res["machine"]["cpu"] in report


def test_quick_run_meets_the_documented_bounds(quick):
    _, res, stderr = quick
    failed = [c for c in res["checks"] if not c["ok"]]
    assert not failed, failed
    kinds = {c["check"] for c in res["checks"]}
    assert {"exact scheme (RMSE)", "default step RMSE", "order, jitter off", "order, jitter per ray",
            "early termination", "volpath RMSE", "jitter on RMSE", "no recompiles", "files"} <= kinds
    assert "checks:" in stderr


def test_quick_run_errors_independently(quick):
    """A few of the bounds recomputed here from the raw rows, not trusting checks.py."""
    _, res, _ = quick
    rows = res["sweeps"]
    assert all(math.isfinite(r["rmse"]) and math.isfinite(r["max_error"]) for r in rows)
    homogeneous = [r for r in rows if r["scene"] == "homogeneous" and r["sweep"] == "step" and not r["jitter"]]
    assert max(r["max_error"] for r in homogeneous) < 5e-5            # every step is exact
    for r in rows:
        if r["method"] == "volpath":                                   # Bernoulli: L_bg = 1
            assert r["rmse"] < 1.0 / math.sqrt(r["spp"]) + 1e-3, r
        if r["sweep"] == "threshold":                                  # docs/raymarch.md's bound
            assert r["ert_delta_max"] <= r["ert_bound"] + 1e-5, r
    for name, o in res["derived"]["orders"].items():
        if name != "homogeneous":
            assert abs(o["jitter_off"]["order"] - 2.0) < 0.5, (name, o)
    assert res["derived"]["orders"]["ct_like"]["jitter_per_ray"]["predicted"] == 2.0      # empty border
    assert res["derived"]["orders"]["marschner_lobb"]["jitter_per_ray"]["predicted"] == 1.0


def test_unknown_scene_is_refused_by_name(tmp_path):
    run = run_bench("--quick", "--scenes", "homogeneous,nosuch", "--out", str(tmp_path), timeout=120)
    assert run.returncode == 2
    assert "nosuch" in run.stderr and "marschner_lobb" in run.stderr
    assert not any(tmp_path.iterdir())
    run = run_bench("--quick", "--parts", "errors,speed", "--out", str(tmp_path), timeout=120)
    assert run.returncode == 2 and "'speed'" in run.stderr


# ------------------------------------------------------------------ no rendering

@pytest.fixture
def bench_modules(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))
    from benchmarks.accuracy import analysis
    from benchmarks.common import report
    return analysis, report


def test_report_assembles_fragments_in_order_and_refuses_strays(tmp_path, bench_modules):
    _, report = bench_modules
    frag = tmp_path / "frags"
    frag.mkdir()
    (frag / "30-peer.md").write_text("## Peer comparison\n\nthird\n")
    (frag / "10-speed-vs-error.md").write_text("## Speed\n\nfirst\n")
    (frag / "20-scaling.md").write_text("## Scaling\n\nsecond\n")
    text = report.assemble(frag, tmp_path / "performance.md").read_text()
    assert text.index("first") < text.index("second") < text.index("third")
    assert "- [Peer comparison](#peer-comparison)" in text and "do not edit" in text

    # The report may be written among its fragments, and assembled again.
    again = report.assemble(frag, frag / "performance.md").read_text()
    assert report.assemble(frag, frag / "performance.md").read_text() == again
    (frag / "performance.md").unlink()

    (frag / "notes.md").write_text("## Notes\n")
    with pytest.raises(ValueError, match="notes.md"):
        report.assemble(frag, tmp_path / "performance.md")
    (frag / "notes.md").unlink()
    (frag / "10-other.md").write_text("## Other\n")
    with pytest.raises(ValueError, match="order number"):
        report.assemble(frag, tmp_path / "performance.md")
    (frag / "10-other.md").unlink()
    (frag / "40-no-heading.md").write_text("no heading\n")
    with pytest.raises(ValueError, match="level-2 heading"):
        report.assemble(frag, tmp_path / "performance.md")


def test_time_to_reach_interpolates_bounds_and_extrapolates(bench_modules):
    analysis, _ = bench_modules
    t = [1.0, 2.0, 4.0, 8.0]
    e = [1e-1, 1e-2, 1e-3, 5e-3]            # the last point is dominated: off the Pareto front
    r = analysis.time_to_reach(t, e, 10 ** -1.5)
    assert r["status"] == "interpolated" and math.isclose(r["time_s"], math.sqrt(2.0))
    assert analysis.time_to_reach(t, e, 0.5) == {"time_s": 1.0, "status": "at most"}
    assert analysis.time_to_reach(t, e, 1e-4)["status"] == "not reached"
    mc = analysis.time_to_reach(t, e, 1e-4, monte_carlo=True)       # error ∝ t^-½ from (4, 1e-3)
    assert mc["status"] == "extrapolated" and math.isclose(mc["time_s"], 400.0)
    s = analysis.speedup(mc, {"time_s": 2.0, "status": "at most"})
    assert math.isclose(s["ratio"], 200.0) and s["qualifier"] == "≳"


def test_convergence_order_leaves_out_the_float32_floor(bench_modules):
    analysis, _ = bench_modules
    h = [0.08, 0.04, 0.02, 0.01, 0.005, 0.0025]
    e = [3 * x * x for x in h]
    e[-2:] = [1e-6, 1e-6]                   # at the floor
    o = analysis.convergence_order(h, e, voxel=0.02)   # steps of at most two voxels: 0.04, 0.02, 0.01
    assert math.isclose(o["order"], 2.0) and o["points"] == 3 and o["step_range"] == [0.01, 0.04]


def test_modes_comparison_quick_run_writes_its_files(tmp_path):
    """``benchmarks/peer/modes_compare.py --quick`` (issue 15) on two modes: its files,
    every mode measured, mitvol's average on the exact reference. With VTK installed
    (the bench extra) VTK's side runs too and its images come close to mitvol's; without
    it the script is told so (``--no-vtk``) and measures mitvol alone."""
    import importlib.util

    has_vtk = importlib.util.find_spec("vtk") is not None
    args = ["--quick", "--modes", "mip,average", "--out", str(tmp_path)] + ([] if has_vtk else ["--no-vtk"])
    run = subprocess.run([sys.executable, str(BENCH / "peer" / "modes_compare.py"), *args], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-4000:]
    for name in ("35-modes.md", "modes.json", "modes_vtk.png"):
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    assert (tmp_path / "modes_vtk.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = json.loads((tmp_path / "modes.json").read_text())
    assert res["quick"] and res["vtk"] == has_vtk
    assert [r["mode"] for r in res["results"]] == ["mip", "average"]
    for r in res["results"]:
        mv = r["mitvol"]
        assert len(mv["runs_s"]) == 5 and mv["kernels_compiled_first"] > 0 and mv["kernels_compiled_steady"] == 0
        assert len(r["peers"]) == (1 if has_vtk else 0) and not r["skipped"]
        for p in r["peers"]:
            assert len(p["runs_s"]) == 5 and p["mean_abs_diff_away"] < 0.05, p
    ref = res["results"][1]["reference"]
    assert ref["rays"] > 100 and ref["max_error"] < 1e-3, ref
    text = (tmp_path / "35-modes.md").read_text()
    assert text.startswith("## Rendering modes against VTK") and "`--quick`" in text
    assert ("VTK was not measured" in text) != has_vtk
