"""What bounds the march's loop at 8 lanes: LLVM's machine models of the compiled loop,
beside its measured cost per iteration.

    python benchmarks/peer/loop_model.py [--runs 7] [--out docs/benchmarks]

Needs Debian's ``llvm-19`` (``opt-19``, ``llc-19`` and ``llvm-mca-19``; ``make bench``
installs it). For each AVX2 code generation of :data:`CODEGENS`, a fresh process forced
to 8 lanes for that target (:mod:`benchmarks.common.width`) renders the unshaded peer
frame with float32 and with 16-bit texels, keeps the march kernel's IR and its execution
time (Dr.Jit's kernel history, median of ``runs`` frames) and counts its iterations (the
``steps`` AOV: an 8-lane packet iterates as long as its longest ray). ``opt-19 -O3`` and ``llc-19 -O3``
then compile that IR for the target it names, and ``llvm-mca-19`` runs two paths of the
innermost loop through the target's machine model (the model of this CPU, Rocket Lake,
for the Intel targets, as the code runs here):

- *a sampled step*: every block of the loop but the empty-space leap's, the path of
  nearly every iteration of the peer frame (it leaps on 0.6 of its 38.7 iterations per
  ray);
- *the step's plan alone*: the loop without the leap's and the sampling branch's
  blocks, its control and the plan of the next step (the brick read included).

For each it reports the cycles per iteration in steady state, the micro-operations, the
throughput bound (the busiest execution port's cycles) and the share of cycles where
dispatch stalled on a full scheduler. A model is not the machine: it takes every load
from the L1 cache and knows nothing of the other threads. The measured nanoseconds per
iteration beside the modelled cycles give the clock the model would need to match
(this CPU's nominal clock is in the report).
"""

from __future__ import annotations

import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

from benchmarks.common.width import AVX2_TARGET  # noqa: E402

FEATURES = AVX2_TARGET[1]

#: Code generation -> (LLVM target CPU, features, the llvm-mca model that runs it).
CODEGENS = {
    "haswell": (b"haswell", FEATURES, "rocketlake"),
    "haswell+fast-gather": (b"haswell", FEATURES + b",+fast-gather", "rocketlake"),
    "znver2": (b"znver2", FEATURES, "znver2"),
    "znver2+fast-gather": (b"znver2", FEATURES + b",+fast-gather", "znver2"),
    "znver3": (b"znver3", FEATURES, "znver3"),
    "znver3+fast-gather": (b"znver3", FEATURES + b",+fast-gather", "znver3"),
}

TEXELS = ("float", "uint16")
TOOLS = ("opt-19", "llc-19", "llvm-mca-19")
#: Processes per code generation: the cores are shared, and a round's processes run
#: minutes apart; each row keeps the faster process's frames.
ROUNDS = 2
MCA_ITERATIONS = 200


# ---------------------------------------------------------------------- the child: IR and time


def child(codegen: str, runs: int, res: int, out: Path) -> dict:
    """This process, forced to 8 lanes for ``codegen``: per texel kind, the march kernel's
    IR (written to ``out``), the frame's median time and its packet iterations."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from benchmarks.common.width import force_vector_width
    from benchmarks.peer.peer import N
    from benchmarks.peer.peer_mitvol import peer_scene
    from mitvol.volumes.procedural import marschner_lobb

    cpu, features, _ = CODEGENS[codegen]
    lanes = force_vector_width(8, (cpu, features))
    data = marschner_lobb(N)
    rows = []
    for texels in TEXELS:
        scene = peer_scene(data, res=res, texels=texels)
        for _ in range(3):                                      # compiled, and warm
            dr.eval(mi.render(scene))
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        march_s = []
        for _ in range(runs):
            dr.kernel_history()
            dr.eval(mi.render(scene))
            dr.sync_thread()
            kernels = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT and "ir" in k]
            march = max(kernels, key=lambda k: k.get("operation_count", 0))
            march_s.append(march["execution_time"] / 1e3)        # milliseconds in the history
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        (out / f"{codegen}-{texels}.ll").write_text(march["ir"].getvalue())
        counted = peer_scene(data, res=res, texels=texels, integrator={"aovs": "n:steps"})
        steps = np.array(mi.render(counted))[..., -1].reshape(-1)
        packets = steps[:steps.size // lanes * lanes].reshape(-1, lanes).max(axis=1)
        rows.append({"texels": texels, "march_s": statistics.median(march_s), "march_runs_s": march_s,
                     "packet_iterations": float(packets.sum()), "lane_steps": float(steps.sum()),
                     "threads": dr.thread_count()})
    return {"codegen": codegen, "lanes": lanes, "rows": rows}


# ---------------------------------------------------------------------- the loop and its model


#: A block's label in ``llc``'s listing, with the IR block's name where it has one.
LABEL = re.compile(r"^(\.LBB\d+_\d+|# %bb\.\d+):\s*(?:#\s*(%\S+))?")


def loop_blocks(asm: str) -> list[tuple[str, list[str]]]:
    """The blocks of ``llc``'s output inside its innermost loop (``Depth=2``: the march's
    loop inside the kernel's loop over packets), in layout order: ``(name, instructions)``,
    labels, comments, directives and jumps dropped (llvm-mca reads straight-line code)."""
    lines = asm.split("\n")
    blocks, current = [], None
    for i, line in enumerate(lines):
        label = LABEL.match(line)
        if label:
            comments = []                            # the label's own comment lines (its loop depth)
            for following in lines[i + 1:]:
                if not following.strip().startswith("#") or LABEL.match(following):
                    break
                comments.append(following)
            current = (label.group(2) or label.group(1), []) if "Depth=2" in " ".join(comments) else None
            if current is not None:
                blocks.append(current)
            continue
        text = line.strip()
        if current is None or not text or text.startswith(("#", ".")) or re.match(r"j[a-z]+\s", text):
            continue
        current[1].append(line)
    return blocks


def loop_paths(asm: str) -> dict:
    """The two paths the report models: the branches of the loop are the blocks named
    ``…_t`` (Dr.Jit's symbolic ``if``); the sampling branch, which reads the voxels, is
    the longest, the empty-space leap the other."""
    blocks = loop_blocks(asm)
    branches = sorted((b for b in blocks if b[0].endswith("_t")), key=lambda b: len(b[1]))
    if len(branches) != 2:
        raise RuntimeError(f"expected the leap's and the sampling branch in the march's loop, found "
                           f"{[b[0] for b in branches]}")
    leap, sampling = branches
    keep = lambda drop: "\n".join(line for name, body in blocks if name not in drop for line in body)
    return {"sampled step": keep({leap[0]}), "plan alone": keep({leap[0], sampling[0]})}


def mca(code: str, model: str, tmp: Path) -> dict:
    """llvm-mca's steady state of ``code`` on ``model``: cycles and micro-operations per
    iteration, the throughput bound and the share of cycles dispatch stalled on a full
    scheduler."""
    path = tmp / "loop.s"
    path.write_text(code + "\n")
    out = subprocess.run(["llvm-mca-19", f"-mcpu={model}", f"-iterations={MCA_ITERATIONS}", "-all-stats",
                          str(path)], capture_output=True, text=True, check=True).stdout
    number = lambda key: float(re.search(rf"{key}:\s+([\d.]+)", out).group(1))
    stalls = re.search(r"SCHEDQ\s+-\s+Scheduler full:\s+\d+\s+\(([\d.]+)%\)", out)
    return {"cycles": number("Total Cycles") / MCA_ITERATIONS, "uops": number("Total uOps") / MCA_ITERATIONS,
            "throughput_bound": number("Block RThroughput"),
            "scheduler_full": float(stalls.group(1)) / 100.0 if stalls else 0.0,
            "instructions": len(code.split("\n"))}


def compile_ir(ir: Path, tmp: Path) -> str:
    """``opt -O3`` and ``llc -O3`` of a kernel's IR, for the target its attributes name."""
    optimised = tmp / "kernel.opt.ll"
    asm = tmp / "kernel.s"
    subprocess.run(["opt-19", "-O3", str(ir), "-S", "-o", str(optimised)], check=True)
    subprocess.run(["llc-19", "-O3", str(optimised), "-o", str(asm)], check=True)
    return asm.read_text()


def measure(runs: int, res: int) -> dict:
    from benchmarks.common import machine

    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        raise SystemExit(f"loop_model: {', '.join(missing)} not found: expected Debian's llvm-19 "
                         "(apt-get install llvm-19)")
    results = {"machine": machine.describe(), "nominal_mhz": _nominal_mhz(), "res": res, "runs": runs,
               "codegens": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rounds = {}
        for r in range(ROUNDS):                     # a round's processes one after another, forwards then back
            for codegen in (list(CODEGENS) if r % 2 == 0 else list(CODEGENS)[::-1]):
                path = tmp / "rows.json"
                subprocess.run([sys.executable, __file__, "--child", codegen, "--runs", str(runs), "--res",
                                str(res), "--json", str(path)], check=True)
                rounds.setdefault(codegen, []).append(json.loads(path.read_text()))
        for codegen, (_, _, model) in CODEGENS.items():
            for row in rounds[codegen][0]["rows"]:
                # The faster process's frames, per texel kind; its IR is the same in every round
                times = [g["rows"][i]["march_s"] for g in rounds[codegen]
                         for i, other in enumerate(g["rows"]) if other["texels"] == row["texels"]]
                row["march_s_rounds"], row["march_s"] = times, min(times)
            got = rounds[codegen][0]
            for row in got["rows"]:
                asm = compile_ir(tmp / f"{codegen}-{row['texels']}.ll", tmp)
                paths = loop_paths(asm)
                row["hardware_gathers"] = len(re.findall(r"\bvp?gather\w+", paths["sampled step"]))
                row["model"] = model
                row["paths"] = {name: mca(code, model, tmp) for name, code in paths.items()}
                row["ns_per_iteration"] = row["march_s"] * row["threads"] / row["packet_iterations"] * 1e9
            results["codegens"].append(got)
    return results


def _nominal_mhz() -> float | None:
    try:
        found = re.search(r"cpu MHz\s*:\s*([\d.]+)", Path("/proc/cpuinfo").read_text())
    except OSError:
        return None
    return float(found.group(1)) if found else None


# ---------------------------------------------------------------------- report


def fragment(results: dict) -> str:
    from benchmarks.common import machine

    mhz = results["nominal_mhz"]
    lines = ["## What bounds the 8-lane loop: LLVM's machine models", "", machine.markdown(results["machine"]), "",
             "The unshaded peer frame at 8 lanes (`benchmarks/peer/loop_model.py`): one fresh process per code "
             "generation renders it (the march kernel's time, median of "
             f"{results['runs']} frames, per iteration of one 8-lane packet, which iterates as long as its longest "
             f"ray, on both cores; the faster of {ROUNDS} processes run a minute apart, as the cores are shared), "
             "and LLVM 19's `opt -O3`, `llc -O3` and `llvm-mca` model the compiled march loop on "
             "the target's machine model: Rocket Lake (this CPU) for the Intel targets, AMD's Zen 2 and Zen 3 for "
             "theirs. *Sampled step* is the loop's path but for the empty-space leap (nearly every iteration of "
             "this frame), *plan alone* the loop's control and the next step's plan without the sampling branch. "
             "A model takes every load from the L1 cache; it is not the machine. The AMD rows are models only "
             "(no AMD CPU was at hand), and their measured times are of their code on this Intel CPU."
             + (f" This CPU's nominal clock: {mhz:.0f} MHz." if mhz else ""), "",
             "| code generation | model | texels | hardware gathers in the loop | measured per iteration | sampled step: cycles "
             "| µops | throughput bound | scheduler full | plan alone: cycles | its throughput bound |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for cg in results["codegens"]:
        for row in cg["rows"]:
            step, plan = row["paths"]["sampled step"], row["paths"]["plan alone"]
            lines.append(f"| `{cg['codegen']}` | {row['model']} | {row['texels']} | {row['hardware_gathers']} | "
                         f"{row['ns_per_iteration']:.0f} ns | {step['cycles']:.0f} | {step['uops']:.0f} | "
                         f"{step['throughput_bound']:.0f} | {step['scheduler_full'] * 100:.0f} % | "
                         f"{plan['cycles']:.0f} | {plan['throughput_bound']:.0f} |")
    lines += ["", reading(results)]
    return "\n".join(lines + [""])


def reading(results: dict) -> str:
    """The paragraph under the table, from its numbers."""
    rows = {(cg["codegen"], r["texels"]): r for cg in results["codegens"] for r in cg["rows"]}
    base = rows[("haswell", "uint16")]
    step, plan = base["paths"]["sampled step"], base["paths"]["plan alone"]
    clock = step["cycles"] / base["ns_per_iteration"]
    cycles = lambda cg: rows[(cg, "uint16")]["paths"]["sampled step"]["cycles"]
    return ("**Reading it.** With 16-bit texels the `haswell` loop models at "
            f"{step['cycles']:.0f} cycles an iteration against a throughput bound of {step['throughput_bound']:.0f}, "
            f"and dispatch waits on a full scheduler on {step['scheduler_full'] * 100:.0f} % of the cycles: the "
            "model's core is held up by micro-operations waiting on their operands, not by its execution ports. "
            "The loop's control and the next step's plan alone (its brick's read included) model at "
            f"{plan['cycles']:.0f} cycles, at a throughput bound of {plan['throughput_bound']:.0f}. The measured "
            f"iteration and the model agree at a clock of {clock:.2f} GHz. Hardware gathers (the same IR with "
            f"`+fast-gather`) model at {cycles('haswell+fast-gather'):.0f} against {cycles('haswell'):.0f} "
            f"cycles on Rocket Lake, {cycles('znver2+fast-gather'):.0f} against {cycles('znver2'):.0f} on Zen 2 "
            f"and {cycles('znver3+fast-gather'):.0f} against {cycles('znver3'):.0f} on Zen 3: LLVM's choice of "
            "one load per lane for both AMD targets agrees with its own Zen 2 model and not with its Zen 3 one. "
            "Neither was measured on an AMD core.")


def main(argv=None) -> int:
    from benchmarks.common import children
    return children.main(argv, __doc__, child, measure, fragment, "loop_model.json", "34-loop-model.md")


if __name__ == "__main__":
    sys.exit(main())
