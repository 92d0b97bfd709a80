"""``raymarch``'s ``tolerance`` against its contract, on the benchmark's scenes: at each
requested tolerance, the largest pixel-centre error (jitter off) against the float64
reference must be at most the tolerance, and the render no more than 2× slower than
the best step set by hand that meets it (same opacity threshold).

    python -m benchmarks.accuracy.tolerance [--width 128] [--out docs/benchmarks]

writes ``tolerance.json`` and the fragment ``15-tolerance.md`` of docs/performance.md.
The unit tests (tests/test_tolerance.py) check the error side on small versions of the
same scenes with :func:`errors`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mitsuba as mi
import numpy as np

#: The tolerances of the contract.
TOLERANCES = (1e-2, 1e-3, 1e-4)
#: Hand-picked steps: the chosen step times powers of this factor.
FACTOR = 2.0 ** 0.25
#: The hand-picked steps' exponents k of FACTOR^k (up to 64× the chosen step).
SWEEP = range(-4, 25)
#: Grid sizes of the unit tests' small scenes (the benchmark uses the scenes' own).
SMALL = {"homogeneous": None, "transmittance": 16, "marschner_lobb": 24, "ct_like": 32, "dense": 24}


def _scene(scene, width, integrator):
    from benchmarks.accuracy.sweeps import CENTRE_SAMPLER
    return scene.load(integrator, CENTRE_SAMPLER, width)


def errors(scene, width: int, tolerance: float, ref, factors=(1.0, 2.0)) -> dict:
    """The max error with ``tolerance``, what it chose, and the max error of the same
    scene by hand at ``factors`` × the chosen step (same threshold)."""
    s = _scene(scene, width, {"type": "raymarch", "tolerance": float(tolerance)})
    image = np.array(mi.render(s))
    choice = s.integrator().choice
    out = {"tolerance": tolerance, "step": choice.step, "bound_step": choice.bound_step, "estimate": choice.estimate, "probe_s": choice.probe_s, "threshold": choice.threshold, "bound": choice.bound,
           "max_error": ref.error(image)["max_error"], "finite": bool(np.all(np.isfinite(image)))}
    if np.isfinite(choice.step):
        hand = _scene(scene, width, {"type": "raymarch", "jitter": False, "step_size": choice.step,
                                     "opacity_threshold": choice.threshold})
        params = mi.traverse(hand)
        out["by_hand"] = {}
        for f in factors:
            params["integrator.step_size"] = choice.step * f
            params.update()
            out["by_hand"][f] = ref.error(np.array(mi.render(hand)))["max_error"]
    return out


def alternate(first, second, min_pairs: int = 15, max_pairs: int = 61, budget_s: float = 4.0):
    """Best-of-N wall times of two scenes rendered in turn, and their ratio (``first``
    over ``second``): renders next to each other see the same load on shared cores, and
    the fastest of each is the one least slowed by others (the cores are shared)."""
    import time

    from benchmarks.common.timing import time_frame
    time_frame(first)                     # compiles
    time_frame(second)
    t_first, t_second, ratios = [], [], []
    start = time.perf_counter()
    while len(ratios) < max_pairs and (len(ratios) < min_pairs or time.perf_counter() - start < budget_s):
        a = time_frame(first, seed=len(ratios) + 1)[1]["wall_s"]
        b = time_frame(second, seed=len(ratios) + 1)[1]["wall_s"]
        t_first.append(a)
        t_second.append(b)
        ratios.append(a / b)
    return min(t_first), min(t_second), min(t_first) / min(t_second)


def contract(scene, width: int, tolerance: float, ref) -> dict:
    """:func:`errors`, with the best hand-picked step (the fastest of the chosen step ×
    ``FACTOR``^k, k in ``SWEEP``, that meets the tolerance) and the two timed in turn."""
    row = errors(scene, width, tolerance, ref, factors=())
    s = _scene(scene, width, {"type": "raymarch", "tolerance": float(tolerance)})
    if not np.isfinite(row["step"]):      # one exact step per segment: nothing to pick by hand
        t, _, _ = alternate(s, s)
        row.update(best_step=row["step"], best_time_s=t, time_s=t, ratio=1.0, best_error=row["max_error"])
        return row
    hand = _scene(scene, width, {"type": "raymarch", "jitter": False, "step_size": row["step"],
                                 "opacity_threshold": row["threshold"]})
    params = mi.traverse(hand)
    best = None
    for k in SWEEP:
        h = row["step"] * FACTOR ** k
        params["integrator.step_size"] = h
        params.update()
        e = ref.error(np.array(mi.render(hand)))["max_error"]
        if e <= tolerance:
            best = (h, e, k == SWEEP[-1])   # the largest step that meets it (the fastest)
    if best is None:
        row.update(best_step=None, best_time_s=None, ratio=None, best_error=None, time_s=alternate(s, s)[0])
        return row
    params["integrator.step_size"] = best[0]
    params.update()
    t, tb, ratio = alternate(s, hand)
    row.update(time_s=t, best_step=best[0], best_error=best[1], best_time_s=tb, ratio=ratio, best_at_end=best[2])
    return row


def fragment(rows, machine: str, width: int) -> str:
    lines = [
        "## `tolerance`: the step chosen for an error",
        "",
        machine,
        "",
        f"`raymarch` with `tolerance` on the benchmark's scenes at {width}×{width} pixels, jitter off, against "
        "the float64 reference through the pixel centres (`python -m benchmarks.accuracy.tolerance`). "
        "*Achieved*: the largest error over the covered pixels and channels. *Best by hand*: the fastest "
        f"step among the chosen one × 2^(k/4), k = {SWEEP[0]}…{SWEEP[-1]}, that meets the tolerance, at the same "
        "opacity threshold (≥: the sweep's largest step met it, the best may be larger still). The two are rendered in turn (at least 15 pairs, 4 s); times are the best of their "
        "renders, the ratio theirs, the tolerance's time over the best hand step's (the contract: at most 2). "
        "*Bound's step*: the a-priori bound's (`choice.bound_step`), which the probe rays lengthen to the chosen "
        "step (`mitvol/integrators/probes.py`; docs/raymarch.md); *probes*: their time, once per tolerance and "
        "transfer function, kernels compiled (the first tolerance of a scene) included; *estimate*: the error "
        "the probes stand for.",
        "",
        "| scene | tolerance | achieved | estimate | bound's step | chosen step | threshold | best step by hand | "
        "its error | time | best hand time | ratio | probes |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "refused" in r:
            least = r["refused"].rsplit(">= ", 1)[-1]
            lines.append(f"| `{r['scene']}` | {r['tolerance']:g} | refused: the bound's float32 floor is {least} "
                         "| | | | | | | | | | |")
            continue
        step = "∞ (one step per segment)" if not np.isfinite(r["step"]) else f"{r['step']:.3g}"
        best = "—" if r.get("best_step") is None or not np.isfinite(r["best_step"]) else f"{r['best_step']:.3g}"
        if r.get("best_at_end"):
            best = "≥ " + best
        bound_step = "∞" if not np.isfinite(r["bound_step"]) else f"{r['bound_step']:.3g}"
        lines.append(f"| `{r['scene']}` | {r['tolerance']:g} | {r['max_error']:.2g} | {r['estimate']:.2g} | "
                     f"{bound_step} | {step} | "
                     f"{r['threshold']:.5g} | {best} | "
                     + ("—" if r.get("best_error") is None else f"{r['best_error']:.2g}")
                     + f" | {r['time_s'] * 1e3:.3g} ms | "
                     + ("—" if r.get("best_time_s") is None else f"{r['best_time_s'] * 1e3:.3g} ms")
                     + " | " + ("—" if r.get("ratio") is None else ("≥ " if r.get("best_at_end") else "") + f"{r['ratio']:.2f}")
                     + f" | {r['probe_s']:.2g} s |")
    taken = [r for r in rows if "refused" not in r]
    met = sum(r["max_error"] <= r["tolerance"] for r in taken)
    within = sum(r.get("ratio") is not None and r["ratio"] <= 2.0 for r in taken)
    lines += ["", f"Refused (below the float32 floor of the scene's bound): {len(rows) - len(taken)} of {len(rows)}. "
              f"Of those taken, within the tolerance: {met} of {len(taken)}; within 2× of the best hand step: "
              f"{within} of {len(taken)}.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401
    from benchmarks.accuracy import references, scenes
    from benchmarks.common import machine
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--scenes", nargs="*", default=list(scenes.SCENES))
    p.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    p.add_argument("--cache", type=Path, default=Path("out/bench-cache"))
    a = p.parse_args(argv)
    m = machine.describe()
    rows = []
    for name in scenes.check_names(a.scenes):
        scene = scenes.make(name)
        ref = references.centre(scene, a.width, a.cache)
        for tol in TOLERANCES:
            try:
                row = contract(scene, a.width, tol, ref)
            except Exception as e:            # mi.render wraps the integrator's ValueError
                row = {"tolerance": tol, "refused": str(e.__cause__ or e)}
            row["scene"] = name
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "by_hand"}), flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "tolerance.json").write_text(json.dumps({"machine": m, "width": a.width, "rows": rows}, indent=1,
                                                     default=str))
    (a.out / "15-tolerance.md").write_text(fragment(rows, machine.markdown(m), a.width))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
