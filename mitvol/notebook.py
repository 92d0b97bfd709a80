"""mitvol in Jupyter notebooks: ``mitvol.show`` and ``mitvol.show_image``.

``mitvol.show(scene_or_file)`` shows the interactive viewer inline, through
Jupyter's own comm channel (an anywidget: ``pip install 'mitvol[notebook]'``); see
:mod:`mitvol.viewer.widget`. ``mitvol.show_image(image)`` shows an image inline
without widgets: what ``mi.render`` returns (a tensor, linear RGB), an
``mi.Bitmap`` or a numpy array, as the PNG ``mitvol render`` would write (sRGB, 8
bits). (An ``mi.Bitmap`` shows itself too, through Mitsuba's ``_repr_html_``; a
tensor does not.)
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np


def show(scene_or_file, **kwargs):
    """The interactive view of ``scene_or_file`` inline; see :func:`mitvol.viewer.widget.show`."""
    try:
        from .viewer.widget import show as _show
    except ImportError as e:
        raise ImportError(f"mitvol.show needs the notebook extra ({e.name} is missing): "
                          "pip install 'mitvol[notebook]'") from None
    return _show(scene_or_file, **kwargs)


def _expected() -> str:
    return ("what mi.render returns (a tensor of shape (height, width, channels)), an mi.Bitmap, or a numpy "
            "array (height, width) or (height, width, 1, 3 or more channels)")


def png_bytes(image) -> bytes:
    """``image`` as PNG bytes: sRGB, 8 bits, its first three channels (the AOVs of a
    wider film are left out); one channel is shown grey. A float image is linear (it
    gets the sRGB curve); an 8-bit one is sRGB already (as read from a PNG)."""
    if isinstance(image, mi.Bitmap):
        bitmap = image
        channels = bitmap.channel_count()
        if channels == 2 or channels == 0:
            raise ValueError(f"image = Bitmap with {channels} channels is invalid: expected {_expected()}")
        fmt = mi.Bitmap.PixelFormat.Y if channels == 1 else mi.Bitmap.PixelFormat.RGB
        if channels > 4:
            bitmap = mi.Bitmap(np.array(bitmap)[..., :3])
    else:
        try:
            array = np.array(image)
        except Exception:
            array = None
        if array is None or array.dtype == object or array.ndim not in (2, 3) or min(array.shape[:2], default=0) < 1 \
                or (array.ndim == 3 and array.shape[2] == 2) or not (np.issubdtype(array.dtype, np.floating)
                                                                     or array.dtype == np.uint8):
            shape = getattr(image, "shape", None)          # the input's own (a tensor's, an array's)
            shape = None if shape is None else tuple(shape)
            raise ValueError(f"image = {type(image).__name__}{'' if shape is None else ' of shape ' + str(shape)}"
                             f" is invalid: expected {_expected()}")
        if array.ndim == 3 and array.shape[2] >= 3:
            array = array[..., :3]
        elif array.ndim == 3:
            array = array[..., 0]
        if array.dtype != np.uint8:
            array = np.nan_to_num(array.astype(np.float32), nan=0.0, posinf=1.0, neginf=0.0)
        fmt = mi.Bitmap.PixelFormat.Y if array.ndim == 2 else mi.Bitmap.PixelFormat.RGB
        bitmap = mi.Bitmap(np.ascontiguousarray(array), fmt)
        if array.dtype == np.uint8:
            bitmap.set_srgb_gamma(True)
    shown = bitmap.convert(fmt, mi.Struct.Type.UInt8, srgb_gamma=True)
    stream = mi.MemoryStream()
    shown.write(stream, mi.Bitmap.FileFormat.PNG)
    return bytes(stream.raw_buffer()[:stream.size()])


def show_image(image) -> None:
    """Show ``image`` inline in the notebook (see :func:`png_bytes` for what it takes)."""
    from IPython.display import Image, display
    display(Image(data=png_bytes(image), format="png"))
