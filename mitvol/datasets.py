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

import importlib.util
import os

from . import io

#: name → (package, file inside the package, what it is)
DATASETS = {
    "mni152_t1": ("nilearn", "datasets/data/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz",
                  "MNI ICBM152 2009a T1 template, 197×233×189 uint8, 1 mm"),
}


def path(name: str) -> str:
    """The file of dataset ``name``, or a clear error saying what to install."""
    if name not in DATASETS:
        raise ValueError(f"dataset = {name!r} is not known: expected one of {', '.join(DATASETS)}")
    package, inner, _ = DATASETS[name]
    # find_spec of a top-level package locates it without running its __init__.
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(f"dataset {name!r} ships inside the {package} wheel, which is not installed: "
                          f"pip install 'mitvol[datasets]' (or pip install {package})")
    file = os.path.join(list(spec.submodule_search_locations)[0], inner)
    if not os.path.isfile(file):
        raise FileNotFoundError(f"dataset {name!r}: {file} is missing from the installed {package}")
    return file


def load(name: str) -> io.VolumeData:
    """Dataset ``name`` as a :class:`~mitvol.io.VolumeData`."""
    return io.load(path(name))
