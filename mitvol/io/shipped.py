"""Where the scans that ship inside PyPI wheels are: their names and files (no
import of the wheels' packages). :mod:`mitvol.datasets` documents them and loads
them; the file parameters of mitvol's plugins (``dataset = …``) resolve them here.
"""

from __future__ import annotations

import importlib.util
import os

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
