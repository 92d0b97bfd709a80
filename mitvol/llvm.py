"""Choosing the system LLVM that Dr.Jit's CPU backend loads.

Dr.Jit 1.5 emits ``llvm.maximum``/``llvm.minimum`` for ``dr.maximum``/``dr.minimum``.
LLVM 15's x86 backend cannot lower the vector forms and aborts the whole process
(``LLVM ERROR: Cannot select: ... fmaximum``); LLVM 19 lowers them. Dr.Jit reads
``DRJIT_LIBLLVM_PATH`` once, when ``drjit`` is first imported, so the choice has to be
made before that import.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import warnings

#: Oldest LLVM major version known to compile every kernel mitvol emits.
MIN_LLVM_MAJOR = 16

_SEARCH = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
           "/usr/local/lib", "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib")


def _major(path: str) -> int:
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else -1


def newest_libllvm(dirs=_SEARCH) -> str | None:
    """The path of the newest versioned ``libLLVM`` shared library in ``dirs``, or None."""
    found = [p for d in dirs for p in glob.glob(os.path.join(d, "libLLVM*.so*"))
             + glob.glob(os.path.join(d, "libLLVM*.dylib"))]
    found = [p for p in found if _major(p) >= 0]
    return max(found, key=_major) if found else None


def select_libllvm() -> None:
    """Point Dr.Jit at the newest system LLVM unless the user already chose one.

    Does nothing once ``drjit`` is imported (the choice is fixed by then) or when
    ``DRJIT_LIBLLVM_PATH`` is set.
    """
    if "drjit" in sys.modules or os.environ.get("DRJIT_LIBLLVM_PATH"):
        return
    path = newest_libllvm()
    if path is not None and _major(path) >= MIN_LLVM_MAJOR:
        os.environ["DRJIT_LIBLLVM_PATH"] = path


def check_llvm_version() -> None:
    """Warn when the LLVM that Dr.Jit loaded is known to abort mitvol's kernels."""
    import drjit as dr
    try:
        major = dr.detail.llvm_version()[0]
    except Exception:  # LLVM backend unavailable: nothing of ours will run on it
        return
    if major < MIN_LLVM_MAJOR:
        warnings.warn(
            f"Dr.Jit loaded LLVM {major}; mitvol needs LLVM >= {MIN_LLVM_MAJOR} "
            "(LLVM 15 aborts kernels that use dr.maximum). Install a newer libLLVM "
            "(Debian 12: apt-get install libllvm19) and set DRJIT_LIBLLVM_PATH to it "
            "before importing drjit or mitsuba.", RuntimeWarning, stacklevel=3)
