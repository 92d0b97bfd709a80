"""Images out: the formats ``mitvol render`` and the viewer write, and an atomic writer.

======  =================================================================
format  what is written
======  =================================================================
.exr    every channel of the film (its AOVs and alpha included), float
.png    8-bit sRGB; the alpha channel of an ``rgba`` film, made straight
.jpg    8-bit sRGB
.hdr    linear RGBE (the image only)
.pfm    linear RGB (the image only)
======  =================================================================
"""

from __future__ import annotations

import os

from .files import atomic_write

IMAGE_EXTENSIONS = (".exr", ".png", ".jpg", ".jpeg", ".hdr", ".pfm")

#: Formats that hold one image, not the film's AOV channels: what is written to them.
IMAGE_ONLY = {".png": "8-bit sRGB", ".jpg": "8-bit sRGB", ".jpeg": "8-bit sRGB",
              ".hdr": "linear RGBE", ".pfm": "linear RGB"}


def check_image_path(path: str) -> str:
    """The lower-case extension of an output image path; refuses unknown formats."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in IMAGE_EXTENSIONS:
        raise ValueError(f"output {path!r} has an unsupported extension: "
                         f"expected one of {', '.join(IMAGE_EXTENSIONS)}")
    return ext


def image_bitmap(bitmap, ext: str):
    """The bitmap to write as ``ext``: all of the film's channels for ``.exr``, its image
    alone (no AOVs) for the others, converted to what each format holds."""
    import mitsuba as mi

    if ext == ".exr":
        return bitmap
    image = dict(bitmap.split()).get("<root>", bitmap)
    Pixel = mi.Bitmap.PixelFormat
    if ext == ".png" and image.has_alpha():
        # PNG's alpha is straight; the film holds premultiplied colour
        return image.convert(Pixel.RGBA, mi.Struct.Type.UInt8, srgb_gamma=True,
                             alpha_transform=mi.Bitmap.AlphaTransform.Unpremultiply)
    if ext in (".png", ".jpg", ".jpeg"):
        return image.convert(Pixel.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    return image.convert(Pixel.RGB, mi.Struct.Type.Float32, srgb_gamma=False)


def write_image_atomic(bitmap, path: str) -> None:
    """Write ``bitmap`` to ``path`` (format from the extension) via a temporary file,
    so that a failed write never leaves a half-written image behind."""
    bitmap = image_bitmap(bitmap, check_image_path(path))
    with atomic_write(path) as tmp:
        bitmap.write(tmp)
