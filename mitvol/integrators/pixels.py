"""A film's image block written with one camera ray per pixel.

Mitsuba's ``ADIntegrator.render`` splats every sample into an ``ImageBlock`` with a
scatter-add. On the LLVM backend Dr.Jit expands such a reduction into one copy of the
block per thread, zeroes the copies before the kernel (threads × pixels × channels
floats) and sums them after it: at 512² with RGB and weight on 2 threads, a memset of
8 MiB and a reduction of 4 MiB, about 1.3 ms of every frame whatever the scene.

With one sample per pixel through a box filter (and no border) each pixel receives
exactly one sample, of filter weight 1, at the ray's own index (``sample_rays`` numbers
the rays row by row over the crop window): the block is then the samples themselves.
:func:`block` writes them in pixel order with one plain scatter, fused into the
marching kernel, and wraps that tensor as the block; ``Film.put_block`` and
``develop()`` go on as before, so the film is the same bit for bit (tested against the
splat). Anything else (several samples per pixel, another filter, a film that samples
its border or a special film) keeps Mitsuba's splat.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def writes_directly(film: mi.Film, spp: int) -> bool:
    """Whether every pixel of ``film`` receives exactly one sample of weight 1 at ``spp``
    samples per pixel: one sample, a box filter, no border, an RGB film."""
    return (spp == 1 and mi.is_rgb and film.rfilter().is_box_filter() and not film.sample_border()
            and not mi.has_flag(film.flags(), mi.FilmFlags.Special))


def channels(film: mi.Film, value: mi.Spectrum, alpha, aovs: list) -> list:
    """The block's channels for one sample per pixel, in the order of Mitsuba's
    ``ADIntegrator._splat_to_block`` for an RGB film: colour, alpha where the film has
    it, the weight (1), then the AOVs."""
    rgb = [value.x, value.y, value.z]
    if mi.has_flag(film.flags(), mi.FilmFlags.Alpha):
        rgb.append(mi.Float(alpha))
    return rgb + [mi.Float(1.0)] + [mi.Float(a) for a in aovs]


def block(film: mi.Film, values: list) -> mi.ImageBlock:
    """An image block over ``film``'s crop window holding ``values`` (one ``Float`` per
    channel, one entry per pixel in row order) as they are. The scatter is a side effect
    of the kernel that computes the values; the block's settings are the film's."""
    width, height = film.crop_size()
    count = len(values)
    data = dr.empty(mi.Float, width * height * count)
    dr.scatter(data, mi.ArrayXf(values), dr.arange(mi.UInt32, width * height))   # pixel p: data[p·count + c]
    like = film.create_block()
    return mi.ImageBlock(mi.TensorXf(data, (height, width, count)), film.crop_offset(), film.rfilter(),
                         border=False, normalize=like.normalize(), coalesce=like.coalesce(),
                         warn_negative=like.warn_negative(), warn_invalid=like.warn_invalid())
