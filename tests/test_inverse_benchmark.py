"""The density-fit benchmark (``benchmarks/inverse/density_fit.py``, docs/inverse.md)
cannot rot: a tiny run writes its result file and plot, and both fits lower the error
of their grid as the common evaluator sees it. Nothing about time is asserted."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_tiny_density_fit_writes_its_files(tmp_path):
    sys.path.insert(0, str(ROOT))
    from benchmarks.inverse import density_fit

    out, plot = tmp_path / "fit.json", tmp_path / "fit.png"
    assert density_fit.main(["--iterations", "5", "--raymarch-iterations", "10", "--ref-spp", "16",
                             "--out", str(out), "--plot", str(plot)]) == 0
    result = json.loads(out.read_text())
    assert plot.stat().st_size > 0
    assert result["uniform_start_prbvolpath_max_gradient"] == 0.0      # the documented dead start
    for name, iterations in (("raymarch", 10), ("prbvolpath", 5)):
        fit = result["fits"][name]
        assert len(fit["losses"]) == len(fit["seconds"]) == iterations
        assert fit["final_mse"] < fit["start_mse"], name
    assert result["fits"]["raymarch"]["longest_mse"] < result["fits"]["raymarch"]["final_mse"]
