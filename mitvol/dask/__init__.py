"""mitvol beyond one machine, on Dask (``pip install 'mitvol[dask]'``).

* :func:`render_many` (:mod:`mitvol.dask.batch`): many frames, streamed back and
  written as they arrive, resumable; ``mitvol render-many SPEC`` on the command line
  (:mod:`mitvol.dask.cli`, specs in :mod:`mitvol.dask.spec`).
* :func:`render_sort_last` (:mod:`mitvol.dask.sortlast`): one volume split into bricks,
  rendered where its bricks are and composited front to back on the workers.
* :func:`write_chunk_stats` (:mod:`mitvol.dask.stats`): a Zarr store's per-chunk
  statistics counted on the workers and written into it (``mitvol stats STORE
  --scheduler ...``), so that sort-last reads no brick its transfer function empties.

Importing this package imports neither Dask nor the renderer: the names above load
their modules when first used (see docs/distributed.md).
"""

from __future__ import annotations

_LAZY = {"render_many": "batch", "render_job": "batch", "render_sort_last": "sortlast",
         "write_chunk_stats": "stats"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        module = importlib.import_module(f"{__name__}.{_LAZY[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
