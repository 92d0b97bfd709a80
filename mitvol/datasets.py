"""Real scans that ship inside PyPI wheels: no network needed, optional.

===============  ===========================================================================
name             volume
===============  ===========================================================================
mni152_t1        MNI ICBM152 2009a nonlinear symmetric T1 template, the average of 152
                 adult brain MRIs: 197×233×189 uint8, 1 mm isotropic, in RAS+ world mm
                 (origin -98, -134, -72). Shipped in the nilearn wheel
                 (``nilearn/datasets/data/``); read with nibabel. Fonov et al., NeuroImage
                 54 (2011) and 47 (2009); see nilearn's ``icbm152_2009`` documentation for
                 its terms of use.
===============  ===========================================================================

Install with ``pip install 'mitvol[datasets]'`` (nibabel and nilearn). nilearn is
only located, never imported, so its own dependencies are not loaded at run time.

    vol = mitvol.datasets.load("mni152_t1")       # a VolumeData
    path = mitvol.datasets.path("mni152_t1")      # the .nii.gz inside nilearn

Scenes name them with ``<string name="dataset" value="mni152_t1"/>`` in place of a
``filename`` (``datavolume`` and ``volumebox``).
"""

from __future__ import annotations

from . import io
from .io.shipped import DATASETS, path

__all__ = ["DATASETS", "load", "path"]


def load(name: str) -> io.VolumeData:
    """Dataset ``name`` as a :class:`~mitvol.io.VolumeData`."""
    return io.load(path(name))
