"""Gathers without the symbolic loop's mask, where every index is clamped into its array.

Dr.Jit applies the active mask of the enclosing symbolic loop or ``if`` (its mask
stack) to every gather traced inside it, so the march's gathers are always
``llvm.masked.gather`` with a variable mask. LLVM 19's cost model for the AVX2 targets
``haswell``, ``znver2`` and ``znver3`` (no fast gathers) scalarizes a masked gather
into a branch and a load per lane; an *unmasked* one (a constant all-ones mask) into
loads without branches. :func:`unmasked` pushes a literal ``True`` on the mask stack,
so that the gathers traced inside it carry no mask. Measured on the peer scene (Intel
Xeon, 2 shared cores, the kernel compiled for ``haswell`` at 8 lanes, masked against
unmasked alternating in one process, best of 11): the unshaded march loop goes from
1128 instructions with 125 conditional branches to 766 with 3 (shaded: 3576 and 499
to 2090 and 4), frames 116 → 105 ms unshaded and 215 → 198 ms shaded (16-bit texels:
107 → 109 ms and 179 → 171 ms); at 16 lanes (AVX-512, real gathers) 61 → 59 ms and
137 → 125 ms (docs/benchmarks/31-roofline.md).

An unmasked gather also reads for inactive lanes and for the lanes past the end of the
last packet, whose loop state can be anything (NaN, infinities, stale values). So it
is used only where every index is clamped *as an integer* into the array before the
gather, whatever the lane's coordinates: the packed texels (:mod:`mitvol.media.texels`),
the 27-voxel gradient (:func:`mitvol.shading.gradient.grid_gradient`), the brick
distances of :mod:`mitvol.skipping`, and the ``Texture3f`` lookups of Mitsuba's
``gridvolume``, mitvol's placed grid and pre-classification (the texture clamps its
integer texel indices: ``smax``/``smin`` after ``fptosi`` in its IR). Values in active
lanes are the same, so images are bit for bit those of masked gathers
(tests/test_gathers.py).

Only inside mitvol's own marchers (:func:`allowed`: the emission–absorption protocol's
``eval_ea`` and ``eval_value`` and the empty-space leap enter it) and there inside symbolic code
(``dr.while_loop``, symbolic ``if``), only on the LLVM backend (CUDA's gathers are not
scalarized: nothing changes there), and only where the gathered array is not attached
to AD (a differentiated gather's reverse pass scatters, and keeps its mask). Not inside
Dr.Jit's symbolic *calls*: Mitsuba's ``volpath`` reaches a medium through a virtual call,
whose body reads each array's address per lane from the call's table, null in the
lanes outside the call, so that an unmasked gather there dereferences null (a
segmentation fault, seen). mitvol's marchers trace their loops in Python and call the
medium directly. ``MITVOL_MASKED_GATHERS=1`` in the environment (read at import), or
:func:`set_enabled` (False), keeps every gather masked.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading

import drjit as dr

_enabled = os.environ.get("MITVOL_MASKED_GATHERS", "") in ("", "0")
_lib = None
_local = threading.local()            # the depth of allowed() per thread (Dr.Jit's mask stack is per thread)


def enabled() -> bool:
    """Whether :func:`unmasked` drops the masks (the default)."""
    return _enabled


def set_enabled(on: bool) -> bool:
    """Drop the masks (True) or keep them (False) in kernels traced from now on; returns
    the previous setting. Kernels already traced keep theirs (Dr.Jit caches by IR, so
    both settings' kernels can live side by side)."""
    global _enabled
    previous, _enabled = _enabled, bool(on)
    return previous


def _core():
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
        push = lib._Z17jit_var_mask_push10JitBackendj       # jit_var_mask_push(JitBackend, uint32_t)
        push.argtypes, push.restype = [ctypes.c_int, ctypes.c_uint32], None
        pop = lib._Z16jit_var_mask_pop10JitBackend          # jit_var_mask_pop(JitBackend)
        pop.argtypes, pop.restype = [ctypes.c_int], None
        _lib = (push, pop)
    return _lib


@contextlib.contextmanager
def allowed():
    """The block is mitvol's own march, traced in Python, not inside a Dr.Jit symbolic
    call: :func:`unmasked` may drop masks there (see the module)."""
    _local.depth = getattr(_local, "depth", 0) + 1
    try:
        yield
    finally:
        _local.depth -= 1


@contextlib.contextmanager
def unmasked(active, *sources):
    """The mask to give the gathers from ``sources`` traced inside the block: ``True``
    with the mask stack's top a literal ``True`` (unmasked gathers), or ``active`` as it
    was (outside :func:`allowed`, outside a symbolic loop or branch, another backend, a
    source attached to AD, or disabled). The caller promises that every index is
    clamped into its array as an integer.

    Lanes where ``active`` is false then read real voxels instead of zeros: inside a
    symbolic loop or ``if`` Dr.Jit discards what inactive lanes compute, and mitvol's
    callers select by their own masks (``sample_media``: ``σ`` where active). Outside
    symbolic code (direct calls, whose callers may read masked lanes as zeros) the
    masks are kept: no hot kernel runs there."""
    if (not _enabled or not sources or not getattr(_local, "depth", 0) or not dr.flag(dr.JitFlag.SymbolicScope)
            or any(dr.backend_v(s) != dr.JitBackend.LLVM or dr.grad_enabled(s) for s in sources)):
        yield active
        return
    push, pop = _core()
    true = dr.llvm.Bool(True)              # referenced until popped
    push(dr.JitBackend.LLVM.value, true.index)
    try:
        yield True
    finally:
        pop(dr.JitBackend.LLVM.value)
