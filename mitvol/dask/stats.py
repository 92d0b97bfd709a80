"""A Zarr store's per-chunk statistics (:mod:`mitvol.io.chunk_stats`) computed by Dask
workers, for a store written by another tool::

    from mitvol.dask.stats import write_on_workers
    write_on_workers(client, "scan.ome.zarr")       # or: mitvol stats scan.ome.zarr --scheduler tcp://...

Each task reads a run of chunks from the store itself (the path must be readable on
every worker) and returns their counts, a few numbers each; no voxel reaches the
client, which writes the attribute (metadata only) once all are in.
"""

from __future__ import annotations

from ..io import chunk_stats, zarr_store

#: Chunks this worker process read to count them (``client.run(worker_reads)``).
READS = {"chunks": 0}


def worker_reads() -> dict:
    return dict(READS)


def count_chunks(path: str, level, indices) -> dict:
    """Counts of the chunks ``indices`` of the array at ``path`` (a Dask task)."""
    volume = zarr_store.open_volume(path, level=level)
    out = chunk_stats.compute(volume, [tuple(i) for i in indices])
    READS["chunks"] += len(out)
    return out


def compute(client, path: str, level=None, tasks_per_worker: int = 4) -> dict:
    """Chunk index -> counts of every chunk, counted on ``client``'s workers."""
    volume = zarr_store.open_volume(path, level=level)
    chunk_stats.check_spatial(volume, path)
    order = chunk_stats.chunk_indices(volume.shape, volume.chunks)
    workers = max(1, len(client.scheduler_info()["workers"]))
    run = max(1, -(-len(order) // (tasks_per_worker * workers)))
    futures = [client.submit(count_chunks, path, level, order[i:i + run], pure=False)
               for i in range(0, len(order), run)]
    counts = {}
    for part in client.gather(futures):
        counts.update(part)
    return counts


def write_on_workers(client, path: str, level=None) -> dict:
    """:func:`compute`, then the attribute written by the client (metadata only)."""
    return zarr_store.write_chunk_stats(path, compute(client, path, level), level=level)


#: The package's name for it (``mitvol.dask.write_chunk_stats``).
write_chunk_stats = write_on_workers
