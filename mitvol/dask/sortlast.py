"""Sort-last rendering of one volume split into bricks, on Dask.

::

    from mitvol.dask.sortlast import Frame, SortLastRenderer, VolumeSource

    source = VolumeSource("scan.ome.zarr")                  # read by the workers themselves
    renderer = SortLastRenderer(client, source, to_world=box, brick=(64, 64, 64))
    frame = Frame(origin=(3, -3, 1), target=(0, 0, 0), up=(0, 0, 1), fov=35, width=256, height=256,
                  transfer_function={"type": "piecewise", ...}, value_range=(0, 255), scale=20)
    image = renderer.render(frame)                          # (H, W, 3) float32, numpy

**What is exact, and why.** The single-process image marches each ray from its entry
into the whole box on one step lattice, ``u_k = k·Δt`` from the entry (the last step cut
at the exit), samples step ``k`` at ``u_k + ξ·Δ_k`` and composites front to back. Here every
brick worker renders its brick with ``raymarch`` itself, in a scene whose cube is the whole
volume's box (so every ray's entry, exit and step lattice are the whole volume's, from the
same float32 transform the integrator recovers from the cube's mesh) filled by a grid of
the brick's voxels over its region, with ``own_min``/``own_max`` the brick's core: of the
whole lattice's steps it composites only those whose *sample* lies in the core (half-open
in the box's ``[0, 1]³``, the same float operations on every worker, so each step has
exactly one owner), and marches only the steps from just before the core to just after it.
The rays and ``ξ`` per sample are the sensor's sampler's, seeded and drawn as
``ADIntegrator.render`` and ``raymarch`` draw them. A brick holds its core and a one-voxel
halo (clamped at the volume's faces, like the whole grid's edge), so a trilinear lookup
anywhere in the core sees the voxels the whole grid would blend. Each brick returns, per
sample, its premultiplied colour ``L_b`` and transmittance ``T_b`` over its own steps
(``raymarch``'s ``L`` without a background and its ``opacity`` AOV); the bricks a ray
crosses hold consecutive runs of its steps (bricks are convex), and ``(L_f, T_f) over
(L_b, T_b) = (L_f + T_f·L_b, T_f·T_b)`` is associative, so compositing them in an order
that every ray respects gives the single-process sums up to float32 rounding (the tests:
1e-5). Such an order: for a perspective camera, the Manhattan distance, in bricks, from
the camera's brick cell (the index along each axis moves monotonically away from the
camera's along every ray). The background is added
last, ``L + T·L_bg``, and the samples are splatted into the film as ``ADIntegrator``
splats them.

**Early termination is off** (``opacity_threshold = 1``): a brick cannot know the
transmittance in front of it without waiting for it. The single-process image to compare
with is rendered with ``opacity_threshold = 1`` (:func:`single_process_scene`); against a
threshold ``θ < 1`` the image differs by at most ``(1 − θ)·max(c, L_bg)`` (docs/raymarch.md).

**Empty-space skipping inside a brick** (``Frame.skip_empty``; composite, additive): the
brick's grid is a piece of the whole one (the medium's ``piece_offset``,
``whole_resolution``), so the medium gives the whole volume's skipping bricks in the box's
frame, a window of them classified over their footprints clipped to the brick's voxels
(:func:`mitvol.skipping.piece_brick_reduce`), occupied outside it. A leaped step the brick
owns lies in its core, where those voxels are all its lookups blend: it would have added
``α = 0``. The image is the one without skipping, bit for bit (docs/distributed.md).

**Projections** (``Frame.mode`` mip, minip, average): each brick returns, from
``raymarch.project``, the maximum or minimum of the samples it owns on the same lattice
(the chord's ends included, each owned by one brick), or its share ``Σ s·Δ / chord`` of
the average, before the window; the tree reduces them by max, min or sum
(:func:`combine`), and :func:`finish` windows and colours the result as ``raymarch``
does. A brick that cannot change any ray's value gets no task (:func:`projection_skips`:
the single process's own criteria). ``additive``: each brick's sums of ``α·c`` and ``α``
(:class:`Sums`), added up. ``attenuated_mip`` and ``iso`` are refused (:func:`check_mode`).

**Where it runs.** Bricks are read by the workers (``load_brick`` tasks: a Zarr store or a
``.npy`` file that every worker can open), kept resident as Dask futures held by the
renderer, and rendered where they live; a camera or transfer-function change moves no
voxel. The bricks stay in the store's type (uint8 for most scans); each worker
converts a brick to its float32 grid when it first renders it and keeps these grids up
to ``PART_SHARE`` of its ``memory_limit`` (a brick beyond that is converted again when
next rendered), writing a new transfer function's values into them in place. Partial
images are composited by a **reduction tree** of ``over`` tasks on the workers, pairs of
neighbours in the visibility order, ``ceil(log2 n)`` levels; only the last (one image)
reaches the client. Each worker summarises the bricks it read (a few numbers each: the
non-finite policy's counts, :class:`mitvol.io.finite.FiniteCounts`); from these the
client finds, once per volume, the volume's fill of NaN/±inf voxels (the single
process's: its smallest and largest finite values) and each brick's value range. A
Zarr store with mitvol's per-chunk statistics (:mod:`mitvol.io.chunk_stats`) gives both
without any read: then a brick is read by the first frame that marches it, and one the
transfer function empties never is (without them, or with stale ones, every brick is
read when the renderer starts). Once
per frame it evaluates the transfer function over all the ranges at once; a brick it
makes empty gets no task (it is neither converted nor marched, and nothing moves for
it). A lost worker's bricks are read again elsewhere from the store (Dask's lineage).

Why not ``crop_min``/``crop_max``: a crop box cuts the volume's *segment* and the march
restarts its lattice at the cut entry, so a brick rendered through it would sample at
other points than the whole volume does; ``own_min``/``own_max`` keep the whole lattice.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import threading
import time

import mitsuba as mi
import numpy as np

from ..io.finite import FiniteCounts, counts_fill, filled, finite_counts, merged

#: Voxels of halo around each brick: the trilinear footprint.
HALO = 1


# ----------------------------------------------------------------- descriptions (client and workers)


@dataclasses.dataclass(frozen=True)
class VolumeSource:
    """Where the voxels are, for the workers to read: a Zarr store or OME-Zarr image
    (``level``, ``channel``, ``time`` as :func:`mitvol.io.zarr_store.open_volume` takes
    them), or a ``.npy`` file (memory-mapped). The path must be readable on every worker."""

    path: str
    level: int | None = None
    channel: int | None = None
    time: int | None = None

    def open(self):
        """``(shape (Z, Y, X), dtype, chunks or None, read(zyx slices) -> numpy)``."""
        if self.path.lower().endswith(".npy"):
            array = np.load(self.path, mmap_mode="r")
            if array.ndim != 3:
                raise ValueError(f"{self.path}: array of shape {array.shape}: expected (z, y, x)")
            return tuple(array.shape), array.dtype, None, lambda zyx: np.ascontiguousarray(array[zyx])
        from ..io import zarr_store
        vol = zarr_store.open_volume(self.path, level=self.level, channel=self.channel, time=self.time)
        return tuple(vol.shape), vol.dtype, tuple(vol.chunks), vol.read_region

    def chunk_stats(self):
        """``(counts, chunks)``: the store's per-chunk statistics (:mod:`mitvol.io.chunk_stats`;
        chunk index -> :class:`FiniteCounts`, read from the array's attributes, no voxel), or
        None: a ``.npy`` file, or a store without them. Statistics that do not match the
        array (another version, shape or chunks) are ignored with a warning."""
        if self.path.lower().endswith(".npy"):
            return None
        import warnings

        from ..io import chunk_stats, zarr_store
        vol = zarr_store.open_volume(self.path, level=self.level, channel=self.channel, time=self.time)
        counts, why = chunk_stats.read(vol)
        if counts is None:
            if why != "absent" and chunk_stats.KEY in vol.attrs:
                warnings.warn(f"sort-last: {self.path}: its {chunk_stats.KEY} are ignored ({why}): every brick "
                              "is read once first (mitvol stats STORE writes them anew)", stacklevel=3)
            return None
        return counts, tuple(vol.chunks)


@dataclasses.dataclass(frozen=True)
class Layout:
    """The bricks of a ``shape`` ``(Z, Y, X)`` volume: ``brick`` voxels ``(bz, by, bx)``
    each (the last along an axis may be smaller), ``count`` of them along z, y, x."""

    shape: tuple
    brick: tuple

    @property
    def count(self) -> tuple:
        return tuple(-(-n // b) for n, b in zip(self.shape, self.brick))

    def indices(self):
        nz, ny, nx = self.count
        return [(z, y, x) for z in range(nz) for y in range(ny) for x in range(nx)]

    def core(self, index) -> tuple:
        """``(lo, hi)`` voxel indices ``(z, y, x)`` of the brick itself."""
        lo = tuple(i * b for i, b in zip(index, self.brick))
        hi = tuple(min((i + 1) * b, n) for i, b, n in zip(index, self.brick, self.shape))
        return lo, hi

    def region(self, index, halo: int = HALO) -> tuple:
        """The core and ``halo`` voxels around it, clamped to the volume."""
        lo, hi = self.core(index)
        return (tuple(max(v - halo, 0) for v in lo), tuple(min(v + halo, n) for v, n in zip(hi, self.shape)))


@dataclasses.dataclass(frozen=True)
class Frame:
    """One image: a perspective camera (look-at, ``fov`` in degrees along x), the film
    (``width``, ``height``, ``spp`` on a box filter), ``seed``; the march (``step_size`` in
    world units, None: half the smallest voxel as ``raymarch``; ``jitter``); the
    classification (a transfer function as an ``mi.load_dict`` dictionary of plain values,
    the intensity ``value_range`` and the extinction ``scale``); a constant environment
    ``background`` (RGB radiance, None: black); ``raymarch``'s ``mode`` (one of
    :data:`MODES`) and, for a projection, its ``window`` ``(min, max)`` in the normalised
    intensity (None: ``raymarch``'s default, the whole volume's value range);
    ``skip_empty``: empty-space skipping inside each brick (composite and additive; the
    image is the same either way, bit for bit)."""

    origin: tuple
    target: tuple
    up: tuple
    fov: float
    width: int
    height: int
    transfer_function: dict
    value_range: tuple
    scale: float = 1.0
    spp: int = 1
    seed: int = 0
    step_size: float | None = None
    jitter: bool = False
    background: tuple | None = None
    mode: str = "composite"
    window: tuple | None = None
    skip_empty: bool = True

    def sensor_dict(self):
        import mitsuba as mi
        return {"type": "perspective", "fov": float(self.fov), "fov_axis": "x",
                "to_world": mi.ScalarTransform4f().look_at(origin=list(self.origin), target=list(self.target),
                                                           up=list(self.up)),
                "sampler": {"type": "independent", "sample_count": int(self.spp)},
                "film": {"type": "hdrfilm", "width": int(self.width), "height": int(self.height),
                         "rfilter": {"type": "box"}, "pixel_format": "rgb"}}

    def scene_entries(self) -> dict:
        """The scene without its volume: sensor, and the environment if any."""
        out = {"sensor": self.sensor_dict()}
        if self.background is not None:
            out["background"] = {"type": "constant", "radiance": {"type": "rgb", "value": list(self.background)}}
        return out


def default_step(to_world, shape) -> float:
    """``raymarch``'s default step: half the smallest voxel extent."""
    from ..geometry import box_edge_lengths
    extent = box_edge_lengths(np.asarray(to_world, np.float64))
    return 0.5 * float(np.min(extent / np.asarray(shape[::-1], np.float64)))


def single_process_scene(frame: Frame, data: np.ndarray, to_world) -> dict:
    """The single-process scene of ``frame`` over the whole ``data`` (z, y, x) in the box
    ``to_world`` (a cube's), as ``mi.load_dict`` takes it: the image sort-last equals."""
    from ..io.scene_dict import classified_volume
    step = frame.step_size if frame.step_size is not None else default_step(to_world, data.shape)
    scene = {"type": "scene",
             "integrator": {"type": "raymarch", "step_size": float(step), "jitter": bool(frame.jitter),
                            "opacity_threshold": 1.0, "mode": frame.mode},
             "volume": classified_volume(data, frame.transfer_function, to_world=np.asarray(to_world, np.float64),
                                         value_range=frame.value_range, scale=frame.scale)}
    if frame.window is not None:
        scene["integrator"]["window_min"], scene["integrator"]["window_max"] = (float(w) for w in frame.window)
    scene.update(frame.scene_entries())
    return scene


#: The modes sort-last renders: composite (``over``), the projections whose value over
#: a ray is an associative reduction of the bricks' (max, min, sum) and ``additive`` (the
#: sums of ``α·c`` and ``α``). ``attenuated_mip`` is not (a sample's attenuation
#: integrates all in front of it); ``iso`` is not done (a crossing's bisection spans two
#: samples, which two bricks may own).
MODES = ("composite", "mip", "minip", "average", "additive")


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f'sort-last: mode = "{mode}" is invalid: expected one of {", ".join(MODES)} '
                         "(attenuated_mip attenuates by all in front of a sample; iso: not done)")
    return mode


def default_window(ranges, value_range) -> tuple[float, float]:
    """``raymarch``'s default window of a projection over the whole volume
    (``modes.value_range``: the bounds of the classified medium's normalised intensity
    over its bricks), from the bricks' value ranges ``(n, 2)`` in data units, in the same
    float64 operations on the same float32 range."""
    ranges = np.asarray(ranges, np.float64).reshape(-1, 2)
    lo, hi = (float(np.float32(v)) for v in value_range)
    a = float(np.clip((ranges[:, 0].min() - lo) / (hi - lo), 0, 1))
    b = float(np.clip((ranges[:, 1].max() - lo) / (hi - lo), 0, 1))
    return (a, b) if b > a else (a, a + 1.0)


@dataclasses.dataclass
class Brick:
    """One brick's voxels as a worker holds them: ``data`` ``(z, y, x)`` of its region
    (core and halo) in the store's type (non-finite voxels as they are stored), ``lo``/
    ``hi`` of that region and of its core, and what the non-finite policy needs of its
    voxels read as float32 (:class:`mitvol.io.finite.FiniteCounts`): ``core`` for the
    volume's fill (the cores partition the volume), ``region`` for the brick's value
    range once filled (its trilinear footprint)."""

    index: tuple
    region_lo: tuple
    region_hi: tuple
    core_lo: tuple
    core_hi: tuple
    shape: tuple                 # the whole volume's (Z, Y, X)
    data: np.ndarray
    core: FiniteCounts
    region: FiniteCounts

    @classmethod
    def of(cls, layout: "Layout", index, data: np.ndarray) -> "Brick":
        """Brick ``index`` of ``layout`` holding ``data``, its region's voxels."""
        lo, hi = layout.region(index)
        core_lo, core_hi = layout.core(index)
        inner = data[tuple(slice(a - r, b - r) for a, b, r in zip(core_lo, core_hi, lo))]
        # As float32, the grid's type: what the single process's fill sees
        return cls(tuple(index), lo, hi, core_lo, core_hi, tuple(layout.shape), data,
                   finite_counts(inner, np.float32), finite_counts(data, np.float32))

    def summary(self) -> tuple:
        """``(index, core, region)``: what the client needs of the brick (no voxel)."""
        return self.index, self.core, self.region


def volume_fill(bricks, source: str) -> tuple[float, float] | None:
    """The fill of the whole volume's non-finite voxels (:mod:`mitvol.io.finite`: NaN and
    −inf as its smallest finite value, +inf as its largest) from its bricks'
    ``(index, core, region)`` summaries: the single process's fill, found without the
    voxels meeting anywhere. Warns with the volume's counts; refuses a volume with no
    finite voxel."""
    return counts_fill(merged(core for _, core, _ in bricks), source, stacklevel=3)


def brick_range(region: FiniteCounts, fill) -> tuple[float, float]:
    """The value range of a brick's region (its ``region`` counts) once its non-finite
    voxels hold the volume's ``fill``: the values it then holds are its finite ones and
    the fills of the kinds it had."""
    values = [] if region.low is None else [region.low, region.high]
    if region.nan + region.neg:
        values.append(fill[0])
    if region.pos:
        values.append(fill[1])
    return min(values), max(values)


def empty_bricks(ranges: np.ndarray, frame: Frame) -> np.ndarray:
    """Which bricks, of value ranges ``ranges`` ``(n, 2)``, the transfer function of
    ``frame`` gives zero extinction over their whole range (the trilinear footprint of
    brick and halo): they add nothing to any ray. The transfer function is loaded once
    and bounds every brick at once."""
    import mitsuba as mi
    ranges = np.asarray(ranges, np.float64).reshape(-1, 2)
    if frame.scale == 0.0:
        return np.ones(len(ranges), bool)
    lo, hi = frame.value_range
    u = np.clip((ranges - lo) / (hi - lo), 0.0, 1.0)
    _ensure_variant()                   # on the client, which may not have set one
    tf = mi.load_dict(frame.transfer_function)
    return np.atleast_1d(np.asarray(tf.max_extinction(u[:, 0], u[:, 1]), np.float64)) == 0.0


#: The modes whose bricks the transfer function's extinction empties (:func:`empty_bricks`;
#: additive too: a sample of zero extinction adds α = 0); the others are projections.
EXTINCTION_MODES = ("composite", "additive")


def left_out(ranges, frame: Frame) -> tuple[np.ndarray, tuple | None]:
    """``(empty, window)`` for bricks of value ranges ``ranges`` (data units): which get
    no task (:func:`empty_bricks`, or in a projection :func:`projection_skips`), and a
    projection's window (the frame's, or :func:`default_window`; None in the other modes)."""
    if frame.mode in EXTINCTION_MODES:
        return empty_bricks(ranges, frame), None
    window = frame.window if frame.window is not None else default_window(ranges, frame.value_range)
    return projection_skips(ranges, frame, window), window


def projection_skips(ranges, frame: Frame, window) -> np.ndarray:
    """Which bricks, of value ranges ``ranges`` ``(n, 2)`` in data units, a projection
    leaves out with the image unchanged on every ray (the criteria of the single
    process's brick skipping, ``modes.mode_bricks``, on the normalised intensity ``u``,
    clamped to [0, 1]): ``mip``, a brick whose largest ``u`` is at most the window's
    minimum (on a ray where another brick's maximum is larger, the maximum is that one;
    where none is, both maxima are at most the window's minimum, which the window maps to
    0); ``minip``, one whose smallest ``u`` is at least the window's maximum (the same,
    mirrored); ``average``, one whose every ``u`` is 0 (its share ``Σ s·Δ`` is 0). The
    transfer function's opacity plays no part: a projection colours the windowed value.
    Whether a ray crosses the volume is each brick's answer (the whole box's chord), so
    the first brick in the order is kept when every brick could go."""
    ranges = np.asarray(ranges, np.float64).reshape(-1, 2)
    lo, hi = (float(np.float32(v)) for v in frame.value_range)
    u = np.clip((ranges - lo) / (hi - lo), 0.0, 1.0)
    if frame.mode == "mip":
        skip = u[:, 1] <= window[0]
    elif frame.mode == "minip":
        skip = u[:, 0] >= window[1]
    elif frame.mode == "average":
        skip = u[:, 1] == 0.0
    else:
        raise ValueError(f'sort-last: projection_skips takes mode mip, minip or average: got "{frame.mode}"')
    if len(skip) and skip.all():
        skip[0] = False
    return skip


@dataclasses.dataclass
class Partial:
    """A partial image per sample: premultiplied colour ``L`` ``(n, 3)`` and transmittance
    ``T`` ``(n,)``, over the bricks ``bricks`` (consecutive in the visibility order)."""

    L: np.ndarray
    T: np.ndarray
    bricks: tuple
    seconds: float = 0.0         # compute time of the bricks and compositing below
    new_kernels: int = 0         # JIT kernels its march launched that its worker had not launched before
    composite: float = 0.0       # of which compositing (the over tasks)

    @property
    def nbytes(self) -> int:
        return int(self.L.nbytes + self.T.nbytes)


@dataclasses.dataclass
class Sums:
    """An ``additive`` partial image per sample: the sums of ``α·c`` (``L`` ``(n, 3)``) and
    of ``α`` (``A`` ``(n,)``) over the samples of the bricks ``bricks``."""

    L: np.ndarray
    A: np.ndarray
    bricks: tuple
    seconds: float = 0.0
    new_kernels: int = 0
    composite: float = 0.0

    @property
    def nbytes(self) -> int:
        return int(self.L.nbytes + self.A.nbytes)


@dataclasses.dataclass
class Projection:
    """A projection's partial image per sample (``mode`` mip, minip, average): the value
    ``V`` ``(n,)`` of the bricks ``bricks`` before the window (their maximum, minimum, or
    share ``Σ s·Δ / chord`` of the average) and whether the ray crosses the volume,
    ``entered`` ``(n,)``."""

    V: np.ndarray
    entered: np.ndarray
    bricks: tuple
    mode: str
    seconds: float = 0.0
    new_kernels: int = 0
    composite: float = 0.0

    @property
    def nbytes(self) -> int:
        return int(self.V.nbytes + self.entered.nbytes)


def _register_sizes():
    """Tell Dask what a brick and a partial image weigh (their arrays): its default for
    an object is ``sys.getsizeof``, a few dozen bytes, which would hide the bricks from
    its memory accounting and make moving them look free to its work stealing."""
    try:
        from dask.sizeof import sizeof
    except ImportError:           # Dask not installed: nothing to tell it
        return
    sizeof.register(Brick)(lambda b: int(b.data.nbytes) + 512)
    sizeof.register(Partial)(lambda p: p.nbytes + 256)
    sizeof.register(Projection)(lambda p: p.nbytes + 256)
    sizeof.register(Sums)(lambda p: p.nbytes + 256)


_register_sizes()


# ----------------------------------------------------------------- on the workers


_LOCK = threading.Lock()
_PARTS: dict = {}                    # brick key -> _Part (most recently used last)
_KERNELS: set = set()                # hashes of the JIT kernels this worker's bricks launched
_DROPPED = [0]                       # bytes of grids dropped since the last collection
_FRAMES: dict = {}                   # frame geometry key -> the frame's scene (sensor, rays)
LOADS = {"bricks": 0, "bytes": 0, "grids": 0}   # what this worker read from the store, and
                                                 # bricks it converted to float32 grids


def load_brick(source: VolumeSource, layout: Layout, index) -> Brick:
    """Brick ``index`` of ``layout`` read from ``source`` by this worker (a Dask task)."""
    shape, _, _, read = source.open()
    if tuple(shape) != tuple(layout.shape):
        raise ValueError(f"{source.path}: the volume is {shape}, the layout {layout.shape}: expected the same")
    lo, hi = layout.region(index)
    data = read(tuple(slice(a, b) for a, b in zip(lo, hi)))
    LOADS["bricks"] += 1
    LOADS["bytes"] += int(data.nbytes)
    return Brick.of(layout, index, data)


def brick_summary(brick: Brick) -> tuple:
    """:meth:`Brick.summary` (a Dask task: only these few numbers reach the client)."""
    return brick.summary()


def _frame_scene(frame: Frame):
    import mitsuba as mi
    key = (frame.origin, frame.target, frame.up, frame.fov, frame.width, frame.height, frame.spp,
           frame.background)
    if key not in _FRAMES:
        if len(_FRAMES) > 8:
            _FRAMES.clear()
        entries = {"type": "scene", "integrator": {"type": "raymarch", "opacity_threshold": 1.0}}
        entries.update(frame.scene_entries())
        _FRAMES[key] = mi.load_dict(entries)
    return _FRAMES[key]


def frame_rays(frame: Frame):
    """``(scene, sampler, ray, weight, pos)`` of ``frame``: the rays exactly as ``mi.render``
    with ``raymarch`` draws them; ``raymarch.sample`` draws each sample's step offset next."""
    import drjit as dr
    scene = _frame_scene(frame)
    integrator, sensor = scene.integrator(), scene.sensors()[0]
    with dr.suspend_grad():
        sampler, _ = integrator.prepare(sensor=sensor, seed=frame.seed, spp=frame.spp, aovs=[])
        ray, weight, pos = integrator.sample_rays(scene, sensor, sampler)
    return scene, sampler, ray, weight, pos


#: The share of a worker's ``memory_limit`` its bricks' float32 grids may take (the
#: bricks themselves stay resident in the store's type; a brick beyond it is converted
#: again when it is next rendered).
PART_SHARE = 0.1

#: Seconds a renderer waits for a cluster that has no worker yet (workers starting, or a
#: nanny restarting the last one) before it refuses the cluster.
WAIT_FOR_WORKERS_S = 60.0


def part_budget() -> float:
    """Bytes of float32 grids this worker keeps between frames: ``PART_SHARE`` of its
    Dask ``memory_limit``, unbounded without one."""
    try:
        from distributed import get_worker
        limit = get_worker().memory_manager.memory_limit
    except (ImportError, ValueError, AttributeError):
        limit = None
    return math.inf if not limit else PART_SHARE * float(limit)


def skips(frame: Frame) -> bool:
    """Whether a brick skips empty space inside it: in the modes whose skipping the
    extinction decides (``brick_grid``); projections' skipping would need each piece's
    value ranges on the whole lattice, which are not built."""
    return bool(frame.skip_empty) and frame.mode in EXTINCTION_MODES


def part_scene(brick: Brick, frame: Frame, to_world, step: float, fill=None, aovs: str = "a:opacity") -> dict:
    """The scene of :class:`_Part` (``mi.load_dict``'s dictionary): ``raymarch`` with
    ``aovs`` (``a:opacity`` first) over a grid of ``brick``'s voxels, a piece of the whole
    volume whose box is the cube."""
    import mitsuba as mi

    from ..io.scene_dict import classified_volume
    from ..volumes.placed import PlacedGrid
    whole = np.asarray(to_world, np.float64)
    n = np.array(brick.shape[::-1], np.float64)                    # x, y, z voxels
    lo = -1.0 + 2.0 * np.array(brick.region_lo[::-1], np.float64) / n
    hi = -1.0 + 2.0 * np.array(brick.region_hi[::-1], np.float64) / n
    local = np.diag(list((hi - lo) / 2.0) + [1.0])
    local[:3, 3] = (hi + lo) / 2.0
    data = brick.data
    if brick.region.bad:
        data = filled(np.asarray(data, np.float32), fill)
    volume = classified_volume(data, frame.transfer_function, to_world=whole @ local,
                               value_range=frame.value_range, scale=frame.scale)
    # A piece of the whole grid: its skipping bricks are the whole volume's, on the
    # box's lattice, decided by these voxels where they hold a brick's footprint
    volume["interior"]["piece_offset"] = [float(v) for v in brick.region_lo[::-1]]
    volume["interior"]["whole_resolution"] = [float(v) for v in brick.shape[::-1]]
    volume["to_world"] = mi.ScalarTransform4f(whole)
    # The grid's placement opaque (Mitsuba's gridvolume holds it as literals): every
    # brick launches one march kernel (the texture's resolution is an input too), on
    # whichever worker
    grid = volume["interior"]["volume"]
    volume["interior"]["volume"] = PlacedGrid(grid["data"], np.array(grid["to_world"].matrix, np.float64))
    # the same float32 values on every worker: a face two bricks share is one value
    own_min = [float(c / s) for c, s in zip(brick.core_lo[::-1], n)]
    own_max = [float(c / s) for c, s in zip(brick.core_hi[::-1], n)]
    return {
        "type": "scene", "volume": volume,
        "integrator": {"type": "raymarch", "step_size": float(step), "jitter": bool(frame.jitter),
                       "opacity_threshold": 1.0, "hide_emitters": True, "skip_empty": skips(frame),
                       "aovs": aovs, "own_min": own_min, "own_max": own_max,
                       "mode": frame.mode}}


class _Part:
    """One brick as ``raymarch`` renders it on a worker: a scene whose cube is the *whole*
    volume's box (so every ray enters where it enters the whole volume and marches the
    whole volume's step lattice), filled by a grid of the brick's voxels and halo over its
    region (the rest of the box is never sampled: it is not owned), with ``own_min`` /
    ``own_max`` the brick's core in the box's ``[0, 1]³``. The voxels are converted to the
    grid's float32 here, from the brick's compact store type, their non-finite ones
    replaced by the whole volume's ``fill`` (the medium would fill them with the brick's
    own smallest and largest finite values)."""

    def __init__(self, brick: Brick, frame: Frame, to_world, step: float, fill=None):
        import mitsuba as mi
        self.scene = mi.load_dict(part_scene(brick, frame, to_world, step, fill))
        self.integrator = self.scene.integrator()
        self.integrator.prepare_scene(self.scene)
        self.data = brick.data
        self.march = mi.traverse(self.integrator)
        self.medium = mi.traverse(self.scene.shapes()[0].interior_medium())
        self.tf, self.scale = dict(frame.transfer_function), frame.scale
        self.step, self.jitter = float(step), bool(frame.jitter)
        self.nbytes = 4 * int(brick.data.size)                         # its float32 grid

    def set_frame(self, frame: Frame, step: float):
        """Write ``frame``'s transfer function, scale, step and jitter in place (opaque:
        the kernel stays)."""
        import drjit as dr
        import mitsuba as mi
        if self.tf != dict(frame.transfer_function) or self.scale != frame.scale:
            fresh = mi.traverse(mi.load_dict(frame.transfer_function))
            for k in fresh.keys():
                if f"transfer_function.{k}" in self.medium:
                    self.medium[f"transfer_function.{k}"] = fresh[k]
            self.medium["scale"] = float(frame.scale)
            self.medium.update()
            for k in self.medium.keys():
                if k.startswith("transfer_function.") or k == "scale":
                    try:
                        dr.make_opaque(self.medium[k])
                    except Exception:
                        pass
            self.tf, self.scale = dict(frame.transfer_function), frame.scale
            if self.integrator.skip_empty:
                # The skipping bricks follow the transfer function: found again
                self.integrator.prepare_scene(self.scene)
        if self.step != float(step) or self.jitter != bool(frame.jitter):
            self.march["step_size"] = mi.Float(float(step))
            self.march["jitter"] = mi.Bool(bool(frame.jitter))
            self.march.update()
            self.step, self.jitter = float(step), bool(frame.jitter)

    def sample(self, sampler, ray):
        """Per sample ``(L, T)`` of the brick's steps (``ξ`` drawn from ``sampler`` as
        ``mi.render`` draws it)."""
        import drjit as dr
        import mitsuba as mi
        L, _, aovs, _ = self.integrator.sample(mode=dr.ADMode.Primal, scene=self.scene, sampler=sampler, ray=ray,
                                               δL=None, state_in=None, active=mi.Bool(True))
        return L, 1.0 - aovs[0]

    def project(self, sampler, ray):
        """Per sample ``(m, entered)`` of a projection: ``raymarch.project`` over the
        brick's own samples."""
        import mitsuba as mi
        return self.integrator.project(self.scene, sampler, ray, mi.Bool(True))


def _part(brick: Brick, frame: Frame, to_world, step: float, fill=None) -> _Part:
    """The worker's :class:`_Part` of ``brick``, built or kept (most recently used last;
    the least recently used are dropped beyond :func:`part_budget`)."""
    key = (brick.index, brick.region_lo, brick.region_hi, np.asarray(to_world, np.float64).tobytes(),
           frame.transfer_function.get("type"), tuple(frame.value_range), frame.mode, skips(frame))
    part = _PARTS.pop(key, None)
    if part is not None and part.data is brick.data:
        part.set_frame(frame, step)
    else:
        # Room first (the least recently used go), then the new grid: never two at once
        # beyond the budget
        need, budget = 4 * int(brick.data.size), part_budget()
        while _PARTS and sum(p.nbytes for p in _PARTS.values()) + need > budget:
            _DROPPED[0] += _PARTS.pop(next(iter(_PARTS))).nbytes
        if _DROPPED[0] > budget / 2:
            # A scene holds reference cycles: its grid waits for Python's next cyclic
            # collection, which counts objects, not bytes, so a worker converting bricks
            # frame after frame would pile up dropped grids (measured: Dask paused
            # 768 MiB workers 14 times in two frames). Collected here after half the
            # budget's worth (a collection costs ~0.1 s in a busy worker).
            gc.collect()
            _DROPPED[0] = 0
        part = _Part(brick, frame, to_world, step, fill)
        LOADS["grids"] += 1
    _PARTS[key] = part
    return part


def render_brick(brick: Brick, frame: Frame, to_world, step: float, rank: int, fill=None) -> Partial | Projection | Sums:
    """The partial image of ``brick`` for ``frame`` (a Dask task; the client submits none
    for a brick the transfer function makes empty in composite and additive mode,
    :func:`empty_bricks`, or that cannot change a projection, :func:`projection_skips`):
    a :class:`Partial`, a :class:`Sums` (additive), or a :class:`Projection`. ``rank`` is its
    place in the visibility order, ``fill`` the volume's :func:`volume_fill`."""
    import drjit as dr
    _ensure_variant()
    with _LOCK:
        t0 = time.perf_counter()
        part = _part(brick, frame, to_world, step, fill)
        # The march's kernels only: converting a brick's voxels to its grid runs small
        # kernels of its own, whose hashes follow the numpy buffers' alignment
        dr.kernel_history()                                    # clear what came before
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            _, sampler, ray, _, _ = frame_rays(frame)
            L, T = part.sample(sampler, ray) if frame.mode == "composite" else part.project(sampler, ray)
            dr.eval(L, T)
            dr.sync_thread()
            history = dr.kernel_history()
        hashes = {k["hash"] for k in history if k["type"] == dr.KernelType.JIT}
        if frame.mode in EXTINCTION_MODES:
            kind = Partial if frame.mode == "composite" else Sums
            out = kind(np.array(L, np.float32).T.copy(), np.array(T, np.float32).copy(), (rank,))
        else:
            out = Projection(np.array(L, np.float32).copy(), np.array(T, bool).copy(), (rank,), frame.mode)
        out.new_kernels = len(hashes - _KERNELS)
        _KERNELS.update(hashes)
        out.seconds = time.perf_counter() - t0
        return out


def over(front: Partial | None, back: Partial | None) -> Partial | None:
    """``front`` composited over ``back`` (front to back): ``(L_f + T_f·L_b, T_f·T_b)``."""
    if front is None or back is None:
        return back if front is None else front
    t0 = time.perf_counter()
    L = front.L + front.T[:, None] * back.L
    T = front.T * back.T
    dt = time.perf_counter() - t0
    return Partial(L, T, front.bricks + back.bricks, seconds=front.seconds + back.seconds + dt,
                   composite=front.composite + back.composite + dt)


#: How a projection's bricks' values reduce to the whole ray's (each sample of the lattice
#: is one brick's; the average's shares are its ``Σ s·Δ`` over the whole chord).
REDUCE = {"mip": np.maximum, "minip": np.minimum, "average": np.add}


def combine(front, back):
    """Two neighbours of the tree in one: ``over`` for :class:`Partial` images, the mode's
    reduction (:data:`REDUCE`: associative, and order-free) for :class:`Projection` ones."""
    if front is None or back is None:
        return back if front is None else front
    if isinstance(front, Partial):
        return over(front, back)
    t0 = time.perf_counter()
    if isinstance(front, Sums):
        L, A = front.L + back.L, front.A + back.A
        dt = time.perf_counter() - t0
        return Sums(L, A, front.bricks + back.bricks, seconds=front.seconds + back.seconds + dt,
                    composite=front.composite + back.composite + dt)
    V = REDUCE[front.mode](front.V, back.V)
    entered = front.entered | back.entered
    dt = time.perf_counter() - t0
    return Projection(V, entered, front.bricks + back.bricks, front.mode, seconds=front.seconds + back.seconds + dt,
                      composite=front.composite + back.composite + dt)


def finish(partial: Partial | Sums | Projection | None, frame: Frame, window=None) -> np.ndarray:
    """The image of ``frame`` from the composite of every brick: the background behind
    it (a projection: its value through ``window`` and coloured by the transfer function
    where the ray crosses the volume, as ``raymarch`` colours it, the background
    elsewhere), then the samples splatted into the film as ``ADIntegrator.render`` does."""
    import drjit as dr
    import mitsuba as mi
    from mitsuba.ad.integrators.common import ADIntegrator
    _ensure_variant()
    with _LOCK:
        scene, sampler, ray, weight, pos = frame_rays(frame)
        integrator, sensor = scene.integrator(), scene.sensors()[0]
        film = sensor.film()
        n = dr.width(ray.o)
        if isinstance(partial, Projection):
            L = _projected(partial, frame, window, integrator.background(scene, sampler, ray, None, mi.Bool(True))[0], n)
            T = mi.Float(0.0)
        elif partial is None:
            L, T = mi.Spectrum(0.0), mi.Float(1.0)
        else:
            sums = isinstance(partial, Sums)
            t_or_a = partial.A if sums else partial.T            # Σα, or the transmittance
            if len(t_or_a) != n:
                raise ValueError(f"sort-last: the partial image has {len(t_or_a)} samples, the frame {n}")
            L = mi.Spectrum(*[mi.Float(np.ascontiguousarray(partial.L[:, i])) for i in range(3)])
            T = mi.Float(np.ascontiguousarray(t_or_a))
            if sums:
                # raymarch's additive image: the colour sum, the background behind 1 - min(Σα, 1)
                T = 1.0 - dr.minimum(T, 1.0)
        active = mi.Bool(True)
        L_bg, _ = integrator.background(scene, sampler, ray, None, active)
        L = L + T * L_bg
        with dr.suspend_grad():
            block = film.create_block()
            block.set_coalesce(block.coalesce() and frame.spp >= 4)
            ADIntegrator._splat_to_block(block, film, pos, value=L * weight, weight=1.0,
                                         alpha=dr.select(active, mi.Float(1), mi.Float(0)), aovs=[],
                                         wavelengths=ray.wavelengths)
            film.put_block(block)
            image = film.develop()
        return np.array(image, np.float32)


def _projected(partial: Projection, frame: Frame, window, L_bg, n: int):
    """A projection's radiance: ``raymarch.sample_mode``'s colouring of the whole ray's
    value (the window, then the transfer function's colour)."""
    import drjit as dr
    import mitsuba as mi
    from ..integrators.modes import window_value
    from ..integrators.segments import colour_to_spectrum
    value, entered = mi.Float(np.ascontiguousarray(partial.V)), mi.Bool(np.ascontiguousarray(partial.entered))
    if dr.width(value) != n:
        raise ValueError(f"sort-last: the partial image has {dr.width(value)} samples, the frame {n}")
    w = window_value(value, mi.Float(window[0]), mi.Float(window[1]))
    colour = colour_to_spectrum(mi.load_dict(frame.transfer_function).eval_colour(w, entered))
    return dr.select(entered, colour, L_bg)


def _ensure_variant():
    import mitsuba as mi
    if mi.variant() is None:
        import mitvol
        mi.set_variant(mitvol.DEFAULT_VARIANT)


# ----------------------------------------------------------------- the order and the tree


def visibility_order(frame: Frame, to_world, layout: Layout) -> list:
    """The bricks of ``layout`` front to back for ``frame``'s camera: by Manhattan distance,
    in bricks, from the camera's cell (float64; cells beyond the grid count on)."""
    m = np.linalg.inv(np.asarray(to_world, np.float64))
    c = m @ np.append(np.asarray(frame.origin, np.float64), 1.0)
    g = (c[:3] + 1.0) * 0.5 * np.array(layout.shape[::-1], np.float64)      # x, y, z voxels
    cell = np.floor(g / np.array(layout.brick[::-1], np.float64))[::-1]     # z, y, x
    return sorted(layout.indices(), key=lambda i: (float(np.sum(np.abs(np.array(i) - cell))), i))


def reduction_tree(client, partials: list):
    """Composite ``partials`` (futures, front to back) by a tree of ``combine`` tasks (``over``,
    or a projection's reduction) on the workers: neighbours in pairs, level by level. Returns
    the root's future and the number of levels."""
    level, depth = list(partials), 0
    while len(level) > 1:
        nxt = [client.submit(combine, level[i], level[i + 1], pure=False) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level, depth = nxt, depth + 1
    return level[0], depth


@dataclasses.dataclass
class FrameStats:
    """What one sort-last frame cost: ``seconds`` (wall, on the client), ``compute`` (the
    bricks' and the tree's own time, summed over workers), ``composite`` (the tree's part
    of it), ``bytes_partial`` (the partial images sent
    into the tree), ``levels`` of the tree, ``bricks`` rendered and ``empty`` left out,
    ``new_kernels``: JIT kernels the bricks' marches launched that their workers had not
    launched before (after a first frame: 0, also for a brick whose grid was converted
    again), ``brick_median``: the median of the marched bricks' own times (seconds)."""

    seconds: float
    compute: float
    composite: float
    bytes_partial: int
    levels: int
    bricks: int
    empty: int
    new_kernels: int = 0
    brick_median: float = 0.0


class SortLastRenderer:
    """Bricks of one volume, resident on ``client``'s workers, rendered frame after frame.

    ``brick``: voxels per brick ``(bz, by, bx)`` (or one int); default the Zarr store's
    chunks (a brick is then exactly the chunks it decodes), else 64. ``to_world``: the
    volume's box, as a Mitsuba ``cube``'s ``to_world`` (4×4; default identity). Bricks are
    placed round-robin over the workers when first loaded; a lost worker's are read again
    elsewhere."""

    def __init__(self, client, source: VolumeSource, to_world=None, brick=None):
        self.client = client
        self.source = source
        self.to_world = np.eye(4) if to_world is None else np.asarray(to_world, np.float64)
        if self.to_world.shape != (4, 4):
            raise ValueError(f"sort-last: to_world has shape {self.to_world.shape}: expected 4×4")
        shape, dtype, chunks, _ = source.open()
        if brick is None:
            brick = chunks if chunks is not None else (64, 64, 64)
        brick = (brick,) * 3 if np.isscalar(brick) else tuple(brick)
        if len(brick) != 3 or not all(isinstance(v, (int, np.integer)) and v >= 1 for v in brick):
            raise ValueError(f"sort-last: brick = {brick!r} is invalid: expected three integers >= 1 (bz, by, bx)")
        self.layout = Layout(tuple(int(v) for v in shape), tuple(int(v) for v in brick))
        from .batch import MitvolWorker, PLUGIN_NAME, _host
        workers = sorted(client.scheduler_info()["workers"])
        if not workers:                 # starting, or restarted by its nanny: Dask's own wait
            try:
                client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
            except TimeoutError:
                raise ValueError(f"sort-last: the cluster has no worker after {WAIT_FOR_WORKERS_S:g} s: "
                                 "expected at least one") from None
            workers = sorted(client.scheduler_info()["workers"])
        hosts = {}
        for address in workers:
            hosts[_host(address)] = hosts.get(_host(address), 0) + 1
        client.register_plugin(MitvolWorker("llvm_ad_rgb" if mi.variant() is None else mi.variant(), None, hosts),
                               name=PLUGIN_NAME)
        self.bricks = {}             # brick index -> the future of its voxels, once read
        self.last = None
        self.fill = None             # the volume's non-finite fill, once the bricks are read
        self.ranges = None           # brick index -> its value range, filled (from its first read)
        self._place = {index: workers[k % len(workers)] for k, index in enumerate(self.layout.indices())}
        # With the store's per-chunk statistics no brick is read before a frame needs it
        # (and one the transfer function empties never is); without, every brick is read
        # now, for its range and the volume's fill
        self._stats = source.chunk_stats()
        if self._stats is None:
            for index in self.layout.indices():
                self._brick(index)

    @property
    def from_stats(self) -> bool:
        """Whether the bricks' ranges and the volume's fill come from the store's per-chunk
        statistics (no brick read for them)."""
        return self._stats is not None

    def _brick(self, index):
        """The future of brick ``index``'s voxels, read by its worker when first asked for."""
        if index not in self.bricks:
            self.bricks[index] = self.client.submit(
                load_brick, self.source, self.layout, index, pure=False, workers=[self._place[index]],
                allow_other_workers=True, key=f"mitvol-brick-{'-'.join(map(str, index))}-{id(self):x}")
        return self.bricks[index]

    def _summarise(self):
        """The volume's fill and every brick's value range, from the bricks' summaries
        (a few numbers each, computed by the workers that read them; no voxel moves): a
        reduction over the bricks, once per volume."""
        if self.ranges is not None:
            return
        if self._stats is not None:
            # From the store's statistics: the merged counts of all chunks are the volume's,
            # the haloed counts of the chunks a brick's core touches bound its region's
            # range (its own range for a brick of whole chunks, else a superset: a brick
            # found empty is empty; over all bricks the bounds are the volume's, as the
            # default window needs)
            from ..io import chunk_stats
            counts, chunks = self._stats
            self.fill = counts_fill(chunk_stats.volume_counts(counts), f"sort-last: {self.source.path}",
                                    stacklevel=3)
            self.ranges = {index: brick_range(chunk_stats.region_counts(counts, chunks, *self.layout.core(index)),
                                              self.fill)
                           for index in self.layout.indices()}
            return
        summaries = self.client.gather([self.client.submit(brick_summary, self.bricks[i], pure=False)
                                        for i in self.layout.indices()])
        self.fill = volume_fill(summaries, f"sort-last: {self.source.path}")
        self.ranges = {index: brick_range(region, self.fill) for index, _, region in summaries}

    def render(self, frame: Frame) -> np.ndarray:
        """The image of ``frame``, ``(H, W, 3)`` float32 (see the module's docstring)."""
        if not (frame.value_range[1] > frame.value_range[0]):
            raise ValueError(f"sort-last: value_range = {frame.value_range!r} is invalid: expected (min, max) "
                             "with min < max, the same for every brick")
        check_mode(frame.mode)
        t0 = time.perf_counter()
        step = frame.step_size if frame.step_size is not None else default_step(self.to_world, self.layout.shape)
        self._summarise()
        order = visibility_order(frame, self.to_world, self.layout)
        # Once per frame, on the client: no task, no conversion (no read, with the
        # store's statistics) for a brick the transfer function empties, or a projection
        # leaves unchanged (projection_skips)
        empty, window = left_out([self.ranges[i] for i in order], frame)
        needed = [self._brick(i) for rank, i in enumerate(order) if not empty[rank]]
        where = self.client.who_has(needed) if needed else {}
        partials = []
        for rank, index in enumerate(order):
            if empty[rank]:
                continue
            held = list(where.get(self.bricks[index].key, ()))
            place = dict(workers=held, allow_other_workers=True) if held else {}
            partials.append(self.client.submit(render_brick, self.bricks[index], frame, self.to_world,
                                               step, rank, self.fill, pure=False, **place))
        root, levels = reduction_tree(self.client, partials) if partials else (None, 0)
        image_future = self.client.submit(finish, root, frame, window, pure=False)
        sizes = self.client.gather([self.client.submit(_describe, p, pure=False) for p in partials])
        top = _describe(None) if root is None else self.client.submit(_describe, root, pure=False).result()
        image = image_future.result()
        self.last = FrameStats(time.perf_counter() - t0, top[1], top[3], sum(s[0] for s in sizes), levels,
                               len(partials), int(np.count_nonzero(empty)), sum(s[4] for s in sizes),
                               float(np.median([s[1] for s in sizes] or [0.0])))
        return image

    def close(self):
        self.client.cancel(list(self.bricks.values()))
        self.bricks = {}


def worker_loads() -> dict:
    """How many bricks (and bytes) this worker process read (``client.run(worker_loads)``)."""
    return dict(LOADS)


def _describe(p: Partial | None):
    return (0, 0.0, False, 0.0, 0) if p is None else (p.nbytes, p.seconds, True, p.composite, p.new_kernels)


def render_sort_last(client, source: VolumeSource, frame: Frame, to_world=None, brick=None) -> np.ndarray:
    """One frame of :class:`SortLastRenderer` (bricks loaded, rendered, released)."""
    renderer = SortLastRenderer(client, source, to_world, brick)
    try:
        return renderer.render(frame)
    finally:
        renderer.close()
