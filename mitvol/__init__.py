"""mitvol: direct volume rendering inside Mitsuba 3.

``import mitvol`` registers mitvol's plugins (the ``raymarch`` integrator and the
media, volumes and transfer functions that go with it) in Mitsuba's active
variant, and again whenever ``mi.set_variant`` switches variants. Call
:func:`register` to register by hand, e.g. after a variant was set in a way that
bypassed the callback.

Typical use::

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol
    scene = mi.load_file("scenes/homogeneous_box.xml")
    image = mi.render(scene)
"""

from __future__ import annotations

from .llvm import select_libllvm

select_libllvm()    # must run before drjit is first imported

import importlib  # noqa: E402
import sys  # noqa: E402

import mitsuba as mi  # noqa: E402

from .llvm import check_llvm_version  # noqa: E402

__version__ = "0.1.0"

#: Plugin modules, in dependency order. Each registers its plugins when (re)loaded,
#: defining its classes against the active variant's Mitsuba types.
PLUGIN_MODULES = (
    "mitvol.integrators.raymarch",
    "mitvol.volumes.datavolume",
    "mitvol.shapes.volumebox",
    "mitvol.volumes.implicit",
    "mitvol.shading.blinn_phong",
)

DEFAULT_VARIANT = "llvm_ad_rgb"


def register() -> None:
    """Register mitvol's plugins in the active Mitsuba variant."""
    if mi.variant() is None:
        raise RuntimeError("mitvol.register(): no Mitsuba variant is active; "
                           f"call mi.set_variant(...) first (e.g. '{DEFAULT_VARIANT}')")
    if not supports(mi.variant()):
        raise RuntimeError(f"mitvol.register(): variant '{mi.variant()}' is not supported: "
                           "mitvol needs a JIT variant with AD, e.g. 'llvm_ad_rgb' or 'cuda_ad_rgb'")
    for name in PLUGIN_MODULES:
        if name in sys.modules:
            importlib.reload(sys.modules[name])
        else:
            importlib.import_module(name)


def supports(variant: str | None) -> bool:
    """Whether mitvol's plugins can run on ``variant`` (JIT, AD, not polarized)."""
    return (variant is not None and variant.split("_")[0] in ("llvm", "cuda")
            and "_ad_" in variant and "polarized" not in variant)


def _on_variant_change(old, new) -> None:
    if supports(new):
        register()


mi.detail.add_variant_callback(_on_variant_change)
check_llvm_version()
if supports(mi.variant()):
    register()
