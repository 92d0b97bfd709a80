"""Per-chunk statistics of Zarr arrays (mitvol.io.chunk_stats): written by
zarr_store.write and mitvol convert, added to foreign stores by mitvol stats (here and on
Dask workers), checked against numpy's counts of each chunk, refused when stale."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
import zarr

from mitvol.cli import main
from mitvol.io import chunk_stats, zarr_store
from mitvol.io.volume_data import VolumeData


def _noisy(shape, seed=0):
    """float32 with NaN, ±inf, one chunk of 4³ all NaN and float64 values beyond float32
    (±inf once read as float32, as a grid reads them)."""
    rng = np.random.default_rng(seed)
    data = rng.normal(size=shape) * 50.0
    data[0:4, 0:4, 0:4] = np.nan
    data[5, 2, 9] = np.inf
    data[12, 6, 10] = -np.inf
    data[6, 5, 1] = 1e300                 # +inf as float32
    data[9, 1, 4] = -1e300                # -inf as float32
    return data


def _numpy_counts(block):
    """A chunk's counts, independently: numpy over its float32 voxels."""
    with np.errstate(over="ignore"):             # beyond float32: ±inf, counted so
        v = block.astype(np.float32).ravel()
    finite = v[np.isfinite(v)]
    return dict(size=v.size, nan=int(np.isnan(v).sum()), pos=int((v == np.inf).sum()), neg=int((v == -np.inf).sum()),
                low=float(finite.min()) if finite.size else None, high=float(finite.max()) if finite.size else None)


def _check_against_numpy(counts, data, chunks):
    """Each chunk's own counts and those of the chunk with one voxel around it (clamped)."""
    grid = chunk_stats.chunk_grid(data.shape, chunks)
    assert set(counts) == set(itertools.product(*[range(n) for n in grid]))
    for index, (core, haloed) in counts.items():
        lo = [i * c for i, c in zip(index, chunks)]
        hi = [min((i + 1) * c, n) for i, c, n in zip(index, chunks, data.shape)]
        want = _numpy_counts(data[tuple(slice(a, b) for a, b in zip(lo, hi))])
        assert {k: getattr(core, k) for k in want} == want, index
        want = _numpy_counts(data[tuple(slice(max(a - 1, 0), b + 1) for a, b in zip(lo, hi))])
        assert {k: getattr(haloed, k) for k in want} == want, index


@pytest.mark.parametrize("shape, edge", [((13, 7, 11), 4), ((1, 1, 1), 4), ((5, 1, 3), 1)])
def test_write_stores_every_chunk_s_counts(tmp_path, shape, edge):
    data = _noisy((13, 7, 11))[:shape[0], :shape[1], :shape[2]]
    store = str(tmp_path / "v.zarr")
    zarr_store.write(store, VolumeData(data, (1.0, 1.0, 1.0)), chunks=edge)
    vol = zarr_store.open_volume(store)
    counts, why = chunk_stats.read(vol)
    assert why == "" and counts is not None
    _check_against_numpy(counts, data, vol.chunks)
    total = chunk_stats.volume_counts(counts)
    assert total.size == data.size


def test_region_counts_bound_a_brick_s_region(tmp_path):
    """For a brick of any cores, the haloed counts of the chunks its core touches bound
    its region (core and one voxel, clamped); for a brick of whole chunks they give its
    region's range exactly."""
    data = _noisy((13, 7, 11), seed=2)
    counts = chunk_stats.compute(_written(tmp_path, data, 4))
    rng = np.random.default_rng(1)
    cases = [([0, 0, 4], [8, 4, 11]), ([4, 4, 0], [12, 7, 8])]                   # whole chunks
    for _ in range(40):
        lo = [int(rng.integers(0, n)) for n in data.shape]
        cases.append((lo, [int(rng.integers(a + 1, n + 1)) for a, n in zip(lo, data.shape)]))
    for k, (lo, hi) in enumerate(cases):
        got = chunk_stats.region_counts(counts, (4, 4, 4), lo, hi)
        want = _numpy_counts(data[tuple(slice(max(a - 1, 0), b + 1) for a, b in zip(lo, hi))])
        if k < 2:                # the same range, and the same kinds of non-finite voxel (overlaps count twice)
            assert (got.low, got.high) == (want["low"], want["high"]), (lo, hi)
            assert [getattr(got, f) > 0 for f in ("nan", "pos", "neg")] == [want[f] > 0 for f in ("nan", "pos", "neg")]
        if want["low"] is not None:
            assert got.low <= want["low"] and got.high >= want["high"]
        assert got.nan >= want["nan"] and got.pos >= want["pos"] and got.neg >= want["neg"]


def _written(tmp_path, data, edge, name="v.zarr"):
    store = str(tmp_path / name)
    zarr_store.write(store, VolumeData(data, (1.0, 1.0, 1.0)), chunks=edge)
    return zarr_store.open_volume(store)


def test_stale_statistics_are_not_used(tmp_path):
    """Statistics of another shape, chunking or version are refused, saying why."""
    data = np.arange(5 * 6 * 7, dtype=np.uint8).reshape(5, 6, 7)
    vol = _written(tmp_path, data, 4)
    value = vol.attrs[chunk_stats.KEY]
    for change, why in ((dict(shape=[5, 6, 8]), r"written for shape \[5, 6, 8\] and chunks \[4, 4, 4\], the array "
                                                r"has \[5, 6, 7\] and \[4, 4, 4\]"),
                        (dict(chunks=[2, 4, 4]), "written for shape"),
                        (dict(version=2), "version 2: expected 1"),
                        (dict(halo=2), "version 1: expected 1 \\(as float32, halo 1\\)"),
                        (dict(haloed=dict(value["haloed"], low=value["haloed"]["low"][:-1])),
                         "expected 8 entries per field")):
        counts, reason = chunk_stats.decode(dict(value, **change), vol.shape, vol.chunks)
        assert counts is None
        assert re.match(why, reason), reason
    assert chunk_stats.decode(None, vol.shape, vol.chunks) == (None, "absent")


def test_mitvol_stats_writes_them_into_a_foreign_store(tmp_path, capsys):
    """A plain Zarr v2 array written by zarr itself has none; mitvol stats adds them,
    equal to numpy's counts per chunk, the voxels untouched."""
    with np.errstate(over="ignore"):
        data = _noisy((13, 7, 11), seed=4).astype(np.float32)
    path = str(tmp_path / "foreign.zarr")
    z = zarr.create_array(path, shape=data.shape, chunks=(5, 3, 4), dtype=data.dtype, zarr_format=2)
    z[:] = data
    assert chunk_stats.read(zarr_store.open_volume(path)) == (None, "absent")
    assert main(["stats", path]) == 0                                  # 3 × 3 × 3 chunks of 5×3×4
    assert capsys.readouterr().out.startswith(f"{path}: statistics of 27 chunks written (1001 voxels, 68 not finite")
    counts, why = chunk_stats.read(zarr_store.open_volume(path))
    assert why == ""
    _check_against_numpy(counts, data, (5, 3, 4))
    np.testing.assert_array_equal(zarr_store.open_volume(path).read().data, data)     # voxels untouched


def test_convert_to_zarr_writes_them(tmp_path):
    data = np.random.default_rng(5).integers(0, 255, (9, 10, 11)).astype(np.uint8)
    np.save(tmp_path / "v.npy", data)
    assert main(["convert", str(tmp_path / "v.npy"), str(tmp_path / "v.zarr"), "--no-progress"]) == 0
    vol = zarr_store.open_volume(str(tmp_path / "v.zarr"))
    counts, why = chunk_stats.read(vol)
    assert why == ""
    _check_against_numpy(counts, data, vol.chunks)


def test_mitvol_stats_on_dask_workers_and_its_refusals(tmp_path, capsys):
    """--scheduler local:1 counts on a LocalCluster's worker: the same statistics as in
    this process; a bad --scheduler and an array with a channel axis are refused in one line."""
    data = np.random.default_rng(6).integers(0, 255, (7, 9, 5)).astype(np.uint16)
    path = str(tmp_path / "plain.zarr")
    z = zarr.create_array(path, shape=data.shape, chunks=(3, 4, 5), dtype=data.dtype)
    z[:] = data
    assert main(["stats", path, "--scheduler", "local:1"]) == 0
    counts, why = chunk_stats.read(zarr_store.open_volume(path))
    assert why == ""
    _check_against_numpy(counts, data, (3, 4, 5))
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["stats", path, "--scheduler", "lokal:2"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mitvol: --scheduler 'lokal:2' is invalid: expected tcp://HOST:PORT (a running Dask scheduler) "
                   "or local[:N] with N >= 1 (see mitvol stats --help)"], err
    channels = str(tmp_path / "c.zarr")
    zarr.create_array(channels, shape=(1, 4, 4, 4), chunks=(1, 4, 4, 4), dtype="uint8",
                      dimension_names=["c", "z", "y", "x"])
    assert main(["stats", channels]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "chunk statistics are for (z, y, x) arrays" in err[0], err
