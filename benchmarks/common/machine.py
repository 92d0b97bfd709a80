"""What a benchmark ran on: CPU model, cores, memory, OS, library versions, the date.

:func:`describe` returns a JSON-able dict (stored with every result file) and
:func:`markdown` one paragraph of it for a report fragment, so that every fragment
says which machine its numbers come from, whichever run produced it.
"""

from __future__ import annotations

import datetime
import os
import platform


def _cpuinfo() -> dict:
    """The first processor's entries of ``/proc/cpuinfo`` (empty where there is none)."""
    info = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break
                key, _, value = line.partition(":")
                info[key.strip()] = value.strip()
    except OSError:
        pass
    return info


def _cpu_model(info: dict) -> str:
    """Model name, and family/model/stepping, which a virtual machine's generic name hides."""
    name = info.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in info:
        name += f" (family {info['cpu family']}, model {info.get('model')}, stepping {info.get('stepping')})"
    return name


def _simd(info: dict) -> str | None:
    """The widest vector instruction set Dr.Jit's LLVM backend can use."""
    flags = set(info.get("flags", "").split())
    for name in ("avx512f", "avx2", "avx", "sse4_2", "asimd", "neon"):
        if name in flags:
            return name.upper()
    return None


def _memory_gib() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def _os_name() -> str:
    try:
        with open("/etc/os-release") as f:
            for line in f:
                if line.startswith("PRETTY_NAME="):
                    return line.split("=", 1)[1].strip().strip('"')
    except OSError:
        pass
    return platform.platform()


def _libllvm() -> str | None:
    path = os.environ.get("DRJIT_LIBLLVM_PATH")
    return os.path.basename(path) if path else None


def jit_vector() -> dict:
    """What Dr.Jit's LLVM backend compiles for, read from a tiny kernel's IR: the SIMD
    width (float32 lanes per vector) and LLVM's ``target-cpu``. Empty off the LLVM
    backend or when the IR does not say."""
    import re

    import drjit as dr
    import mitsuba as mi
    if not mi.variant() or not mi.variant().startswith("llvm"):
        return {}
    dr.kernel_history()                                 # clear
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        x = dr.arange(mi.Float, 97) * dr.opaque(mi.Float, 2.5) + 1.0
        dr.eval(x)
        history = dr.kernel_history()
    out = {}
    for k in history:
        if k["type"] == dr.KernelType.JIT and "ir" in k:
            ir = k["ir"].getvalue()
            lanes = sorted({int(n) for n in re.findall(r"<(\d+) x float>", ir)})
            cpu = re.search(r'"target-cpu"="([^"]*)"', ir)
            if lanes:
                out["simd_lanes"] = lanes[-1]
            if cpu:
                out["llvm_target_cpu"] = cpu.group(1)
            break
    return out


def describe() -> dict:
    """The machine and software, and the time now (UTC, ISO 8601)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    info = _cpuinfo()
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "cpu": _cpu_model(info),
        "simd": _simd(info),
        "cores": os.cpu_count(),
        "memory_gib": _memory_gib(),
        "os": _os_name(),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "mitsuba": mi.__version__,
        "drjit": dr.__version__,
        "numpy": np.__version__,
        "variant": mi.variant(),
        "libllvm": _libllvm(),
        "drjit_threads": dr.thread_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "isa": platform.machine(),
        **jit_vector(),
    }


def markdown(m: dict) -> str:
    """One paragraph: machine, software and date of a run."""
    mem = f", {m['memory_gib']:.0f} GiB" if m.get("memory_gib") else ""
    llvm = f", {m['libllvm']}" if m.get("libllvm") else ""
    load = m.get("load_average")
    load = f" Load average when it started: {load[0]:.2f} (the cores are shared)." if load else ""
    simd = f", {m['simd']}" if m.get("simd") else ""
    if m.get("simd_lanes"):
        simd += (f" ({m.get('isa', '')} kernels {m['simd_lanes']} float32 lanes wide"
                 + (f", LLVM target `{m['llvm_target_cpu']}`" if m.get("llvm_target_cpu") else "") + ")")
    return (f"Measured on {m['date'][:10]} on **{m['cpu']}**{simd}, {m['cores']} cores "
            f"({m['drjit_threads']} Dr.Jit threads){mem}, {m['os']} (Linux {m['kernel']}); Python {m['python']}, "
            f"Mitsuba {m['mitsuba']}, Dr.Jit {m['drjit']}{llvm}, variant `{m['variant']}`.{load}")
