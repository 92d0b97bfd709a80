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
    scene = mi.load_file("scenes/heterogeneous_box.xml")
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
    "mitvol.transfer.base",
    "mitvol.transfer.piecewise",
    "mitvol.transfer.three_colour",
    "mitvol.transfer.colour_map",
    "mitvol.media.classified",
    "mitvol.volumes.implicit",
    "mitvol.volumes.placed",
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
                           "mitvol needs a JIT variant with AD in RGB or mono, e.g. 'llvm_ad_rgb' or 'cuda_ad_rgb'")
    _refresh_mitsuba_ad()
    for name in PLUGIN_MODULES:
        if name in sys.modules:
            importlib.reload(sys.modules[name])
        else:
            importlib.import_module(name)


def _refresh_mitsuba_ad() -> None:
    """Make Mitsuba's Python AD integrators (our base class) those of the active variant.

    Mitsuba 3.9 does not re-import ``mitsuba.ad.integrators`` on ``mi.set_variant``:
    after a switch its ``RBIntegrator`` still derives from the previous variant's
    C++ base, and plugins built on it would not be integrators of the new one.
    """
    import mitsuba.ad.integrators as ad_integrators
    if ad_integrators.common.ADIntegrator.__mro__[1] is not mi.CppADIntegrator:
        importlib.reload(ad_integrators)


def supports(variant: str | None) -> bool:
    """Whether mitvol's plugins can run on ``variant``: JIT with AD, RGB or monochrome
    (emitted colours are RGB; spectral variants would need spectral upsampling)."""
    return (variant is not None and variant.split("_")[0] in ("llvm", "cuda")
            and "_ad_" in variant and variant.split("_")[-1] in ("rgb", "mono"))


def show(scene_or_file, **kwargs):
    """The interactive viewer inline in a Jupyter notebook (``pip install
    'mitvol[notebook]'``); see :func:`mitvol.viewer.widget.show`. Sets the default
    variant first if none that mitvol supports is active."""
    if not supports(mi.variant()):
        mi.set_variant(DEFAULT_VARIANT)
    from .notebook import show as _show
    return _show(scene_or_file, **kwargs)


def show_image(image) -> None:
    """Show what ``mi.render`` returns (or an ``mi.Bitmap``, a numpy array) inline in
    a notebook, as sRGB; see :func:`mitvol.notebook.png_bytes`."""
    from .notebook import show_image as _show_image
    _show_image(image)


def __getattr__(name):
    # The Python API's builders, importable once a variant is set (their plugins'
    # classes derive from the active variant's Mitsuba types).
    if name == "classified_volume":
        from .io.scene_dict import classified_volume
        return classified_volume
    if name == "transfer":
        return importlib.import_module("mitvol.transfer")
    raise AttributeError(f"module 'mitvol' has no attribute {name!r}")


def _on_variant_change(old, new) -> None:
    if supports(new):
        register()


mi.detail.add_variant_callback(_on_variant_change)
check_llvm_version()
if supports(mi.variant()):
    register()
