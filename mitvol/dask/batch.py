"""Batch rendering on Dask: many frames of one or more scenes, each worker loading a
scene once and rendering its jobs with no new kernel after the first.

::

    from distributed import Client, LocalCluster
    from mitvol.dask import render_many
    from mitvol.dask.spec import load_spec

    batch = load_spec("turntable.toml")
    with Client(LocalCluster(n_workers=2, threads_per_worker=1)) as client:
        report = render_many(batch.jobs, client, out_dir="frames", videos=batch.videos)

How it runs, all of it Dask's own machinery:

* **Workers.** A :class:`MitvolWorker` plugin (``client.register_plugin``) sets up
  every worker, those that join later too: Dr.Jit's thread count (the worker's share
  of its host's cores, ``dr.set_thread_count``), the Mitsuba variant, mitvol's plugins.
* **One scene per worker, loaded once.** :func:`render_job` keeps, per worker process,
  the scenes it loaded (keyed by scene file and defines). A job's ``params`` are
  written through ``mi.traverse`` + ``update()`` and made opaque, its camera through
  the sensor's ``to_world``; what an earlier job on that scene overrode and this one
  does not is put back to the scene's own value. Every value is evaluated into memory
  before it is assigned (a literal would be traced into kernels, and a variable made
  from a numpy array keeps that array's alignment, which a kernel bakes in too). So
  after a scene's first job ``mi.render`` traces no new kernel (after its first job of
  each sampling, that is: one sample per pixel writes the film directly, several splat
  it, two kernels; :mod:`mitvol.integrators.pixels`); a plugin's update may
  launch a small kernel of its own the first time a kind of parameter is edited (a
  medium's ``scale``), and never again for new values. Every job reports the JIT
  kernels it launched that the worker had not launched for that scene before
  (``new_kernels``, ``new_render_kernels``; Dr.Jit's kernel history).
* **Streaming.** Jobs are submitted with ``client.map`` and gathered with
  ``distributed.as_completed``: each frame is written (atomically:
  :func:`mitvol.io.images.write_image_atomic`) on the client as soon as it arrives, and
  its result released on the cluster.
* **Resumable.** A job whose output exists is not submitted: files are only ever
  complete (atomic writes), so a rerun after an interruption renders what is missing.
* **Faults.** A worker that dies is Dask's to handle: the scheduler reschedules the
  tasks it held on the remaining (or restarted) workers, up to
  ``distributed.scheduler.allowed-failures`` times per task. The client receives one
  result per job and writes each frame once.
* **Errors.** A job that fails (a parameter the scene does not have, a value of the
  wrong type, a scene that does not load) raises a one-line ``ValueError`` naming the
  job; the jobs not yet finished are cancelled, the frames already written stay.

Importing this module imports ``distributed`` (the worker plugin's base class).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import threading
import time

import numpy as np
from distributed import WorkerPlugin

from ..io.files import atomic_write, check_writable
from ..io.images import check_image_path, write_image_atomic
from .spec import Job, Video

#: The plugin's name on the workers.
PLUGIN_NAME = "mitvol-batch"

#: Scenes a worker keeps loaded (least recently used dropped first).
MAX_SCENES = 4


@dataclasses.dataclass
class FrameResult:
    """What a worker sends back for a job: the film's channels (``pixels``, float32
    ``(H, W, C)``, with their pixel format and channel names), where it ran and what it
    compiled."""

    name: str
    pixels: np.ndarray
    pixel_format: str
    channels: tuple
    worker: str
    pid: int
    first: bool              # the scene was loaded for this job
    first_sampling: bool     # the scene's first job whose film is written so: directly, or splatted
    new_kernels: int         # JIT kernels launched that this worker had not launched for this scene
    new_render_kernels: int  # of those, launched by mi.render (not by the parameters' update)
    compiled: int            # JIT kernels not found in Dr.Jit's caches (memory or disk)
    seconds: float


@dataclasses.dataclass
class BatchReport:
    """What :func:`render_many` did: outputs ``written`` (in the order they arrived) and
    ``skipped`` (already there), the ``results`` per written frame (without pixels), and
    the ``videos`` written."""

    written: list
    skipped: list
    results: dict
    videos: list


# ----------------------------------------------------------------- on the workers


class MitvolWorker(WorkerPlugin):
    """A Dask worker plugin: Dr.Jit's threads, the variant, mitvol's plugins.

    ``threads``: Dr.Jit's thread count on each worker, or None for the worker's share
    of its host's cores (``os.cpu_count() // workers on that host``, at least 1;
    ``hosts`` maps a host to its number of workers when the batch started)."""

    name = PLUGIN_NAME

    def __init__(self, variant: str = "llvm_ad_rgb", threads: int | None = None, hosts: dict | None = None):
        self.variant = variant
        self.threads = threads
        self.hosts = dict(hosts or {})

    def setup(self, worker=None):
        host = _host(worker.address) if worker is not None else ""
        threads = self.threads or max(1, (os.cpu_count() or 1) // max(1, self.hosts.get(host, 1)))
        set_up_worker(self.variant, threads)

    def teardown(self, worker=None):
        pass


def _host(address: str) -> str:
    rest = address.split("://", 1)[-1]
    return rest.rsplit(":", 1)[0]


_LOCK = threading.Lock()             # one render at a time per process: Dr.Jit's state is global
_SCENES: dict = {}                   # scene key -> _LoadedScene (this process)
_SETUP = {}


def set_up_worker(variant: str, threads: int) -> None:
    """Make ``variant`` active with mitvol's plugins and give Dr.Jit ``threads`` threads."""
    import drjit as dr
    import mitsuba as mi

    import mitvol
    with _LOCK:
        if mi.variant() != variant:
            mi.set_variant(variant)
            mitvol.register()
        if dr.thread_count() != threads:
            dr.set_thread_count(threads)
        _SETUP.update(variant=variant, threads=threads)


def worker_state() -> dict:
    """This worker process's variant, Dr.Jit thread count and loaded scenes (for tests
    and diagnostics: ``client.run(worker_state)``)."""
    import drjit as dr
    import mitsuba as mi
    return {"variant": mi.variant(), "threads": dr.thread_count(), "pid": os.getpid(),
            "scenes": [list(k) for k in _SCENES]}


class _LoadedScene:
    """One scene as a worker keeps it: the scene, its parameters, the sensor's, the
    values a job overrode (to put back), and the kernels its jobs launched."""

    def __init__(self, job: Job):
        import mitsuba as mi

        try:
            self.scene = mi.load_file(job.scene, **dict(job.defines))
        except Exception as e:
            raise ValueError(f"{job.scene}: {' '.join(str(e).split())}") from None
        sensors = self.scene.sensors()
        if not sensors:
            raise ValueError(f"{job.scene}: the scene has no sensor: expected a <sensor> to render")
        self.sensor = sensors[0]
        self.params = mi.traverse(self.scene)
        self.sensor_params = mi.traverse(self.sensor)
        self.original_to_world = (np.array(self.sensor_params["to_world"].matrix, np.float64).reshape(4, 4)
                                  if "to_world" in self.sensor_params else None)
        self.original_fov = (float(self.sensor_params["x_fov"][0])
                             if "x_fov" in self.sensor_params else None)
        self.originals: dict = {}         # key -> (type, numpy snapshot) of the scene's own value
        self.overridden: set = set()      # keys the last job set
        self.kernels: set = set()         # hashes of the JIT kernels launched for this scene
        self.samplings: set = set()       # film written directly (True) or splatted (False): each its kernel

    def apply(self, job: Job) -> None:
        import drjit as dr
        import mitsuba as mi

        wanted = dict(job.params)
        unknown = [k for k in wanted if k not in self.params]
        if unknown:
            import difflib
            near = difflib.get_close_matches(unknown[0], list(self.params.keys()), n=3, cutoff=0.8)
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            raise ValueError(f"parameter {unknown[0]!r} is not in the scene's mi.traverse{hint}: "
                             "expected a key of mi.traverse(scene)")
        changed = []
        for key in self.overridden - set(wanted):       # back to the scene's own value
            kind, snapshot = self.originals[key]
            self.params[key] = _rebuild(kind, snapshot)
            changed.append(key)
        for key, value in wanted.items():
            current = self.params[key]
            if key not in self.originals:
                self.originals[key] = _snapshot(current)
            self.params[key] = _convert(key, current, value)
            changed.append(key)
        if changed:
            try:
                self.params.update()
            except Exception as e:
                raise ValueError(f"parameters {', '.join(sorted(set(changed)))}: {' '.join(str(e).split())}") \
                    from None
            for key in changed:                     # update() leaves literals: opaque keeps the kernel
                _opaque(self.params[key])
        self.overridden = set(wanted)

        if self.original_to_world is None:
            if job.camera is not None:
                raise ValueError("the scene's sensor has no to_world: expected no camera in the job")
            return
        p = self.sensor_params
        matrix = (self.original_to_world if job.camera is None
                  else job.camera.matrix(self.original_to_world))
        to_world = mi.Transform4f(np.asarray(matrix, np.float64).tolist())
        dr.make_opaque(to_world)
        p["to_world"] = to_world
        fov = job.camera.fov if job.camera is not None and job.camera.fov is not None else self.original_fov
        if fov is not None and "x_fov" in p:
            x_fov = type(p["x_fov"])(fov)
            _opaque(x_fov)
            p["x_fov"] = x_fov
        p.update()
        dr.make_opaque(p["to_world"])
        if "x_fov" in p:
            dr.make_opaque(p["x_fov"])


def _is_transform(value) -> bool:
    return "Transform" in type(value).__name__


def _snapshot(value):
    """The scene's own value of a parameter, to put back later: as Python lists, so
    that the value rebuilt from it owns Dr.Jit memory (a variable made from a numpy
    array may keep the array's alignment, which the kernel then bakes in)."""
    if _is_transform(value):
        return type(value), np.array(value.matrix, np.float64).reshape(4, 4).tolist()
    return type(value), np.array(value).tolist()


def _rebuild(kind, snapshot):
    out = kind(snapshot)
    _opaque(out)         # evaluated now, as memory: a literal would be traced into the update's kernels
    return out


def _convert(key: str, current, value):
    """A spec value (number, boolean, list) as the type ``mi.traverse`` holds for ``key``."""
    import drjit as dr
    import mitsuba as mi
    kind = type(current)
    name = kind.__name__
    if isinstance(current, mi.TensorXf) or "Tensor" in name:
        raise ValueError(f"parameter {key!r} is a data array ({name}): expected a scalar, vector or "
                         "transform parameter (swap data files through the scene's defines)")
    try:
        if _is_transform(current):
            out = kind(np.array(value, np.float64).reshape(4, 4).tolist())
        elif isinstance(value, (list, tuple)):
            out = kind(np.array(value, np.float64).tolist())
        else:
            out = kind(value)
    except Exception as e:
        raise ValueError(f"parameter {key!r} = {value!r} is invalid for a {name}: "
                         f"{' '.join(str(e).split())}") from None
    if dr.depth_v(kind) > 0 and dr.width(out) != dr.width(current) and dr.width(current) == 1:
        raise ValueError(f"parameter {key!r} = {value!r} is invalid: it holds one {name}, "
                         f"got {dr.width(out)}")
    _opaque(out)         # evaluated now, as memory: a literal would be traced into the update's kernels
    return out


def _opaque(value):
    import drjit as dr
    try:
        dr.make_opaque(value)
    except Exception:        # non-JIT types (a Python scalar) have nothing to make opaque
        pass


def _scene_for(job: Job) -> tuple:
    entry = _SCENES.pop(job.scene_key, None)
    first = entry is None
    if first:
        entry = _LoadedScene(job)
    _SCENES[job.scene_key] = entry                  # most recently used last
    while len(_SCENES) > MAX_SCENES:
        _SCENES.pop(next(iter(_SCENES)))
    return entry, first


def render_job(job: Job) -> FrameResult:
    """Render ``job`` on this worker (a Dask task): the scene loaded once per worker, the
    job's overrides applied, the film's channels returned."""
    import drjit as dr
    import mitsuba as mi

    if not _SETUP:                                      # outside a plugin-set-up worker
        set_up_worker(os.environ.get("MITVOL_VARIANT", "llvm_ad_rgb"), dr.thread_count())
    address = ""
    try:
        from distributed import get_worker
        address = get_worker().address
    except (ImportError, ValueError):
        pass
    with _LOCK:
        t0 = time.perf_counter()
        try:
            entry, first = _scene_for(job)
            dr.kernel_history()                         # clear what came before
            with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
                entry.apply(job)
                applied = dr.kernel_history()
                image = mi.render(entry.scene, sensor=entry.sensor, spp=job.spp or 0, seed=job.seed)
                dr.eval(image)
                dr.sync_thread()
                rendered = dr.kernel_history()
        except ValueError as e:
            raise ValueError(f"job {job.name!r}: {e}") from None
        except Exception as e:
            raise ValueError(f"job {job.name!r}: rendering {job.scene} failed: {' '.join(str(e).split())}") \
                from None
        jit = [k for k in applied + rendered if k["type"] == dr.KernelType.JIT]
        render_hashes = {k["hash"] for k in rendered if k["type"] == dr.KernelType.JIT}
        hashes = {k["hash"] for k in jit}
        new = len(hashes - entry.kernels)
        new_render = len(render_hashes - entry.kernels)
        entry.kernels |= hashes
        compiled = sum(1 for k in jit if not k.get("cache_hit", False))
        from mitvol.integrators.pixels import writes_directly      # after the variant is set
        direct = writes_directly(entry.sensor.film(), job.spp or entry.sensor.sampler().sample_count())
        first_sampling = direct not in entry.samplings
        entry.samplings.add(direct)
        bitmap = entry.sensor.film().bitmap()
        pixels = np.array(bitmap, np.float32, copy=True)
        if pixels.ndim == 2:
            pixels = pixels[..., None]
        channels = tuple(f.name for f in bitmap.struct_())
        return FrameResult(job.name, pixels, bitmap.pixel_format().name, channels, address, os.getpid(),
                           first, first_sampling, new, new_render, compiled, time.perf_counter() - t0)


# ----------------------------------------------------------------- on the client


def frame_bitmap(result: FrameResult):
    """The film of ``result`` as an ``mi.Bitmap`` again (what the worker's film held)."""
    import mitsuba as mi
    fmt = getattr(mi.Bitmap.PixelFormat, result.pixel_format)
    if fmt == mi.Bitmap.PixelFormat.MultiChannel:
        return mi.Bitmap(result.pixels, fmt, list(result.channels))
    return mi.Bitmap(result.pixels, fmt)


def _ensure_variant():
    import mitsuba as mi
    if mi.variant() is None:
        import mitvol
        mi.set_variant(mitvol.DEFAULT_VARIANT)


def check_jobs(jobs, out_dir) -> list:
    """The jobs as a list, refused when an output repeats or cannot be written."""
    jobs = list(jobs)
    if not jobs:
        raise ValueError("render_many: jobs is empty: expected at least one Job")
    seen = set()
    for j in jobs:
        if not isinstance(j, Job):
            raise ValueError(f"render_many: job {j!r} is invalid: expected a mitvol.dask.spec.Job")
        if j.output in seen:
            raise ValueError(f"render_many: two jobs write {j.output!r}: expected unique names")
        seen.add(j.output)
        check_image_path(j.output)
    if not os.path.isdir(out_dir):
        raise ValueError(f"render_many: out_dir {out_dir!r} is not a folder: expected an existing folder")
    check_writable(os.path.join(out_dir, jobs[0].output))
    return jobs


def _progress(total: int, enabled):
    from tqdm import tqdm
    disable = (not sys.stderr.isatty()) if enabled is None else not enabled
    return tqdm(total=total, unit="frame", desc="render-many", file=sys.stderr, disable=disable)


def render_many(jobs, client=None, out_dir: str = ".", videos=(), progress=None, on_frame=None,
                variant: str = "llvm_ad_rgb", threads: int | None = None) -> BatchReport:
    """Render ``jobs`` (:class:`mitvol.dask.spec.Job`) on ``client``'s cluster into
    ``out_dir`` (see the module's docstring), then the ``videos``
    (:class:`mitvol.dask.spec.Video`) whose frames exist.

    ``client``: a ``distributed.Client``; None takes the current one
    (``distributed.get_client()``), else starts a ``LocalCluster`` for the batch (one
    worker process per core, one thread each). ``progress``: a tqdm bar over the whole
    batch (None: on a terminal). ``on_frame(job, result, path)`` is called after each
    frame is written. ``threads``: Dr.Jit's threads per worker (None: its share of the
    host's cores).
    """
    from distributed import as_completed

    out_dir = os.fspath(out_dir)
    jobs = check_jobs(jobs, out_dir)
    skipped = [j.output for j in jobs if os.path.isfile(os.path.join(out_dir, j.output))]
    todo = [j for j in jobs if j.output not in set(skipped)]

    own = None
    if client is None:
        client, own = _default_client()
    try:
        _ensure_variant()
        written, results = [], {}
        with _progress(len(jobs), progress) as bar:
            bar.update(len(skipped))
            if todo:
                workers = client.scheduler_info()["workers"]
                hosts = {}
                for address in workers:
                    hosts[_host(address)] = hosts.get(_host(address), 0) + 1
                client.register_plugin(MitvolWorker(variant, threads, hosts), name=PLUGIN_NAME)
                import dask.base
                keys = [f"mitvol-frame-{j.name}-{dask.base.tokenize(j)}" for j in todo]
                futures = client.map(render_job, todo, key=keys, pure=False)
                by_key = {f.key: j for f, j in zip(futures, todo)}
                try:
                    for future in as_completed(futures):
                        job = by_key[future.key]
                        if future.status == "error":
                            raise future.exception()
                        result = future.result()
                        future.release()
                        path = os.path.join(out_dir, job.output)
                        if job.output in results:            # never twice, whatever arrives
                            continue
                        write_image_atomic(frame_bitmap(result), path)
                        result.pixels = None
                        results[job.output] = result
                        written.append(job.output)
                        bar.update(1)
                        if on_frame is not None:
                            on_frame(job, result, path)
                except BaseException as e:
                    client.cancel(futures)
                    if isinstance(e, ValueError):
                        raise ValueError(" ".join(str(e).split())) from None
                    raise
        made = []
        for video in videos:
            if write_video(video, out_dir, rewrite=any(f in results for f in video.frames)):
                made.append(video.path)
        return BatchReport(written, skipped, results, made)
    finally:
        if own is not None:
            own.close()
            client.close()


def _default_client():
    from distributed import Client, LocalCluster, get_client
    try:
        return get_client(), None
    except ValueError:
        cluster = LocalCluster(n_workers=max(1, os.cpu_count() or 1), threads_per_worker=1, processes=True)
        return Client(cluster), cluster


# ----------------------------------------------------------------- videos


def write_video(video: Video, out_dir: str, rewrite: bool = True) -> bool:
    """Write ``video`` from its frames in ``out_dir`` (imageio-ffmpeg), atomically; not
    when a frame is missing, nor when the video exists and ``rewrite`` is false.
    Returns whether it was written."""
    path = os.path.join(out_dir, video.path)
    frames = [os.path.join(out_dir, f) for f in video.frames]
    if not all(os.path.isfile(f) for f in frames) or (os.path.isfile(path) and not rewrite):
        return False
    try:
        import imageio_ffmpeg
    except ImportError:
        raise ValueError(f"{video.path}: writing videos needs imageio-ffmpeg: pip install 'mitvol[dask]'") \
            from None
    _ensure_variant()
    gif = path.lower().endswith(".gif")
    first = _rgb8(frames[0])
    h, w = first.shape[:2]
    with atomic_write(path) as tmp:
        options = (dict(codec="gif", pix_fmt_out="rgb8", macro_block_size=1) if gif
                   else dict(codec="libx264", pix_fmt_out="yuv420p", macro_block_size=2, quality=8))
        writer = imageio_ffmpeg.write_frames(tmp, (w, h), fps=video.fps, ffmpeg_log_level="error",
                                             output_params=["-y"], **options)
        writer.send(None)
        for f in frames:
            image = first if f == frames[0] else _rgb8(f)
            if image.shape[:2] != (h, w):
                writer.close()
                raise ValueError(f"{video.path}: frame {os.path.basename(f)} is {image.shape[1]}×"
                                 f"{image.shape[0]}, the first {w}×{h}: expected frames of one size")
            writer.send(np.ascontiguousarray(image))
        writer.close()
    return True


def _rgb8(path: str) -> np.ndarray:
    """A frame as 8-bit sRGB ``(H, W, 3)``, whatever format it was written in."""
    import mitsuba as mi
    bitmap = mi.Bitmap(path)
    image = dict(bitmap.split()).get("<root>", bitmap)
    return np.array(image.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True))
