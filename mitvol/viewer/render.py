"""The render service: one worker thread that owns the Mitsuba scene and renders
the newest request.

Why one thread: Dr.Jit kernels for one scene are launched one at a time anyway,
and keeping every Mitsuba call in one thread keeps the scene's parameters
consistent between ``params.update()`` and ``mi.render``. HTTP handler threads
only validate, submit a :class:`Ticket` and wait for it.

Newest wins: at most one render waits behind the one in progress. A new request
replaces the waiting one, whose ticket is answered :class:`Superseded` at once
(stale renders are dropped, never queued). The render already in progress cannot
be interrupted (it is one kernel launch); it completes and is delivered, and the
page shows an image only if it is newer than the one it shows. Saves are jobs that
are never dropped: they run before the next render, in order.

Camera, step size, jitter and transfer function changes reach the kernels as
opaque Dr.Jit values (``dr.make_opaque``), so they re-use the compiled kernel; only
a new image size compiles (once per size: Dr.Jit caches kernels by content). What
is fixed when a scene loads (the classification order, shading, the mode, which
cuts exist, whether raymarch's ``tolerance`` chooses the step) is a structural
change: the scene is loaded anew from its edited document (:meth:`RenderService._reload`).

A request may name the size of the view it is shown in (the page's image area, in
device pixels): the frame is rendered at that size, framed so that it shows the
whole of the saved image (:func:`.refine.fitted_fov`). An interactive request
(``preview``) is rendered at the level the :class:`.refine.RefinementController`
chooses for the frame-time budget.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import re
import tempfile
import threading

import drjit as dr
import mitsuba as mi
import numpy as np

from ..io.images import write_image_atomic
from .camera import camera_from_sensor, look_at_transform
from .modes import ModeAdapter, add_cuts
from .refine import LEVELS, Plan, RefinementController, level_plan
from .scenexml import SceneDocument
from .state import Schema, StateError, StateFile, shortest_float32


#: The ``raymarch`` plugin's class, by module and name.
RAYMARCH = ("mitvol.integrators.raymarch", "RayMarchIntegrator")


class Superseded(Exception):
    """A newer request arrived before this one was rendered; it was dropped."""


class ServiceStopped(Exception):
    """The service stopped before the request was rendered."""


class Frame:
    """A rendered image (linear RGB, float32) with how it was made."""

    def __init__(self, seq: int, rgb: np.ndarray, plan: Plan, render_ms: float, compiled: int):
        self.seq = seq
        self.rgb = rgb
        self.plan = plan
        self.preview = plan.preview
        self.level = plan.level
        self.render_ms = render_ms
        self.compiled = compiled      # JIT kernels new to the process (compiled, or from the disk cache)

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    def srgb8(self) -> mi.Bitmap:
        """The image as the page shows it: sRGB, 8 bits (the same conversion ``mitvol render`` uses for PNG)."""
        return mi.Bitmap(self.rgb).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)

    def png(self) -> bytes:
        stream = mi.MemoryStream()
        # Fastest zlib level: the page re-fetches images while dragging.
        self.srgb8().write(stream, mi.Bitmap.FileFormat.PNG, quality=1)
        return stream.raw_buffer()[:stream.size()]


class Ticket:
    """One request to the worker; ``wait()`` returns its result or raises."""

    def __init__(self, seq: int, kind: str, state: dict, preview: bool = False, path: str | None = None,
                 overwrite: bool = False, view: tuple[int, int] | None = None, level: int | None = None):
        self.seq, self.kind, self.state, self.preview, self.path = seq, kind, state, preview, path
        self.overwrite = overwrite
        self.view, self.level = view, level
        self._done = threading.Event()
        self._result = None
        self._error = None
        self._callbacks = []
        self._lock = threading.Lock()

    def finish(self, result=None, error: BaseException | None = None) -> None:
        with self._lock:
            self._result, self._error = result, error
            self._done.set()
            callbacks, self._callbacks = self._callbacks, []
        for fn in callbacks:
            fn(self)

    def then(self, fn) -> None:
        """Call ``fn(ticket)`` once it is finished (at once if it is; else in the thread
        that finishes it): for transports that answer without a waiting thread."""
        with self._lock:
            if not self._done.is_set():
                self._callbacks.append(fn)
                return
        fn(self)

    def outcome(self):
        """(result, error) of a finished ticket."""
        return self._result, self._error

    def wait(self, timeout: float | None = None):
        if not self._done.wait(timeout):
            raise TimeoutError(f"request {self.seq} was not rendered within {timeout} s")
        if self._error is not None:
            raise self._error
        return self._result


def one_line(message: str) -> str:
    """A (Mitsuba) error message on one line: its lines joined, Python traceback
    frames that some plugin errors carry dropped."""
    lines = [line.strip() for line in message.splitlines()]
    kept = [line for line in lines if line and not line.startswith(("Traceback (most recent", "File \"", "^"))]
    return " ".join(kept) or message.strip()


def plugin_reason(message: str) -> str:
    """A plugin's refusal on one line, without the loader's frame around it (where in
    the viewer's temporary copy of the scene, and the traceback's first line)."""
    line = one_line(message)
    inner = re.search(r"Traceback \(most recent call last\):\s*(?:[\w.]+\.)?\w*(?:Error|Exception): (.*)", line)
    return inner.group(1) if inner else line


def _volume_bbox(scene) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box of the scene's volumes (shapes with an interior medium), or of
    the whole scene if it has none."""
    boxes = [s.bbox() for s in scene.shapes() if s.interior_medium() is not None] or [scene.bbox()]
    lo = np.min([np.array(b.min, np.float64).ravel() for b in boxes], axis=0)
    hi = np.max([np.array(b.max, np.float64).ravel() for b in boxes], axis=0)
    return lo, hi


class RenderService:
    """The scene, its current state and the worker that renders it.

    ``transfer``: an optional adapter for the scene's transfer function (see
    :mod:`mitvol.viewer.transfer`), which adds a ``transfer`` section to the state.
    ``refinement``: the controller of interactive frames (default: a 50 ms budget,
    timed with ``time.perf_counter``).
    """

    def __init__(self, scene_path: str | None, defines: dict[str, str] | None = None,
                 state_path: str | None = None, transfer_factory=None,
                 refinement: RefinementController | None = None, scene=None, folder: str | None = None):
        """``scene_path``: the scene file; or None and ``scene``, a loaded ``mi.Scene``
        (a notebook's: the viewer then drives that scene, saves images into ``folder``,
        default the working folder, and has no scene file to save or to load anew)."""
        self.refinement = refinement if refinement is not None else RefinementController()
        if scene is not None:
            self.scene_path, self.document = None, None
            self.folder = os.path.abspath(folder or os.getcwd())
            self.scene_name = self._given_path = "the scene object"
            self._adopt(scene)
        else:
            self.scene_path = os.path.abspath(scene_path)
            self.folder = os.path.dirname(self.scene_path)
            self.scene_name = os.path.basename(self.scene_path)
            self.document = SceneDocument(scene_path, defines)      # messages name the path as given
            self._given_path = scene_path
            try:
                self._load_first(defines)
            except RuntimeError as e:
                # Mitsuba's loader speaks in RuntimeErrors, some over several lines.
                given = "".join(f" -D {k}={v}" for k, v in (defines or {}).items())
                raise ValueError(f"scene_path = {scene_path!r}{' with' + given if given else ''} does not load: "
                                 f"{one_line(str(e))}") from None
        lo, hi = _volume_bbox(self.scene)
        self.extent = float(np.linalg.norm(hi - lo)) or 1.0
        self.center = 0.5 * (lo + hi)
        self._transfer_factory = transfer_factory
        self.transfer = transfer_factory(self) if transfer_factory is not None else None
        self.modes = ModeAdapter(self) if self.raymarches else None
        # Whether the state may switch raymarch's tolerance on and off (render.tolerance
        # null: off): a structural change, so only where the scene can be loaded anew.
        self.switches_tolerance = self.document is not None and self.raymarches
        # Through self: a structural change replaces the adapters (see _reload).
        sections = {"transfer": lambda patch, base: self.transfer.validate(patch, base)} \
            if self.transfer is not None else {}
        if self.modes is not None:
            sections["mode"] = lambda patch, base: self.modes.validate_mode(patch, base)
            sections["clip"] = lambda patch, base: self.modes.validate_clip(patch, base)
        self.schema = Schema(self.extent, sections, tolerance=self.tolerates or self.switches_tolerance,
                             switchable=self.switches_tolerance)
        self.default_state = self._scene_state(self.center)
        self.state_file = StateFile(state_path)
        self.state = self.state_file.load(self.schema, self.default_state)
        self._good_state = self.state

        self.last_values = None
        self.stats = {"renders": 0, "dropped": 0, "compiled": 0, "saves": 0}
        self._seq = 0
        self._pending: Ticket | None = None
        self._jobs: collections.deque[Ticket] = collections.deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._worker = threading.Thread(target=self._run, name="mitvol-view-render", daemon=True)
        self._worker.start()

    def _load_first(self, defines: dict[str, str] | None) -> None:
        """The scene, loaded once: the viewer's own copy where it adds raymarch's crop
        box and plane 0 (see :mod:`.modes`), else the user's file. Where the copy does
        not load, the user's file is loaded, and names its own errors (or loads
        without the plane: a posed volume takes none)."""
        root = self.document.copy_root()
        if add_cuts(root):
            with tempfile.TemporaryDirectory(prefix="mitvol-view-") as tmp:
                path = os.path.join(tmp, os.path.basename(self.scene_path))
                self.document.write_root(path, root)
                try:
                    self._load(path, None)
                    return
                except (RuntimeError, ValueError):
                    pass
        self._load(self.scene_path, defines)

    def _load(self, path: str, defines: dict[str, str] | None) -> None:
        """Load the scene file at ``path`` and find what the viewer edits in it."""
        self._adopt(mi.load_file(path, **(defines or {})))

    def _adopt(self, scene) -> None:
        """Find what the viewer edits in ``scene``. Nothing of it is kept unless all of
        it passes: a scene loaded anew that its integrator refuses (a combination it
        does not take) leaves the one before in place."""
        if not isinstance(scene, mi.Scene) or not scene.sensors():
            raise ValueError(f"scene = {type(scene).__name__} is invalid: expected an mi.Scene with a sensor")
        sensor = scene.sensors()[0]
        sensor_params = mi.traverse(sensor)
        if "to_world" not in sensor_params:
            raise ValueError(f"scene {self._given_path!r}: its sensor has no to_world: the viewer cannot move it")
        integrator = scene.integrator()
        if hasattr(integrator, "prepare_scene"):
            # Resolves raymarch's default step size (in place) now, not at the first
            # render: the viewer shows it and writes it into its state before rendering.
            integrator.prepare_scene(scene)
        self.scene, self.sensor, self.sensor_params = scene, sensor, sensor_params
        self.integrator_params = mi.traverse(integrator)
        # A step the viewer may set: raymarch's, unless its tolerance chooses it (then
        # refined frames take the tolerance's step and previews only fewer pixels)
        self.marches = "step_size" in self.integrator_params and "tolerance" not in self.integrator_params
        # A tolerance the viewer may set instead (raymarch chooses the step from it)
        self.tolerates = "tolerance" in self.integrator_params
        # raymarch's modes and cuts (other integrators have neither). By name: mitvol
        # reloads its plugin modules when the variant changes (new classes each time),
        # and the module needs a variant to be imported at all.
        self.raymarches = (type(integrator).__module__, type(integrator).__name__) == RAYMARCH

    def _reload(self, state: dict) -> None:
        """Load the scene anew as ``state`` describes it: for what is fixed when a
        scene loads (the classification order, shading, the mode, which cuts exist).
        Compiles new kernels (once per combination: Dr.Jit's cache keeps them)."""
        with tempfile.TemporaryDirectory(prefix="mitvol-view-") as tmp:
            path = os.path.join(tmp, os.path.basename(self.scene_path))
            self.document.write_scene(path, state["camera"], state["render"], self._xml_edit(state, viewer=True))
            try:
                self._load(path, None)
            except (ValueError, RuntimeError) as e:
                # A combination the scene's plugins refuse (a lit preset on a posed
                # volume): the request is at fault, and the scene before stays.
                name, value = self._structural_change(state)
                what = "a tolerance" if name == "render.tolerance" and value is not None else "a combination"
                raise StateError(name, value, f"{what} this scene takes: {plugin_reason(str(e))}") from None
        if self.transfer is not None:
            self.transfer = self._transfer_factory(self, previous=self.transfer,
                                                   shading=state["transfer"].get("shading"),
                                                   preset=state["transfer"].get("preset"))
        if self.modes is not None:
            self.modes = ModeAdapter(self, previous=self.modes)

    def _xml_edit(self, state: dict, viewer: bool):
        """The edit of the scene document for ``state``: the transfer function, the mode
        and the cuts (``viewer``: the viewer's own copy, see :mod:`.modes`)."""
        def edit(root):
            if self.transfer is not None:
                self.transfer.edit_xml(root, state["transfer"])
            if self.modes is not None:
                self.modes.edit_xml(root, state, viewer)
        return edit

    def _structural_change(self, state: dict) -> tuple[str, object]:
        """The first of ``state``'s structural fields that differs from the loaded
        scene's, as (name, value): what a refused reload is reported as."""
        names = [("transfer.classification", "transfer.shading", "transfer.preset"), ("mode.name", "clip", "clip"),
                 ("render.tolerance",)]
        changed = [(name, a) for part, (wanted, loaded) in enumerate(zip(self._structure(state), self._structure()))
                   for name, a, b in zip(names[part], wanted or (), loaded or ()) if a != b]
        # A tolerance switched on (or off) is judged against the rest of the scene; a
        # preset brings its shading: the preset is what was asked for
        changed.sort(key=lambda c: {"render.tolerance": 0, "transfer.preset": 1}.get(c[0], 2))
        if not changed:
            return "state", None
        name, value = changed[0]
        # The clip section and the tolerance as asked for, not what of them is structural
        asked = {"clip": state.get("clip"), "render.tolerance": state["render"].get("tolerance")}
        return name, asked.get(name, value)

    def _structure(self, state: dict | None = None) -> tuple:
        """What of ``state`` (default: the loaded scene) is fixed when the scene loads."""
        if not self.switches_tolerance:
            tolerance = None
        elif state is None:
            tolerance = (self.tolerates,)
        else:
            tolerance = (state["render"].get("tolerance") is not None,)
        return (None if self.transfer is None else self.transfer.structure(state and state["transfer"]),
                None if self.modes is None else self.modes.structure(state), tolerance)

    # ------------------------------------------------------------------ the scene's own state

    def _scene_state(self, center) -> dict:
        size = [int(x) for x in self.sensor.film().size()]
        spp = int(self.sensor.sampler().sample_count())
        if min(size) < 1 or spp < 1:
            raise ValueError(f"scene_path = {self._given_path!r} is invalid: its film is {size[0]}×{size[1]} "
                             f"pixels at {spp} samples per pixel (check its -D values); expected at least "
                             "one pixel a side and one sample")
        # The viewer shows at most MAX_SIDE pixels a side and MAX_SPP samples: a
        # larger scene is shown smaller (same aspect), not refused.
        shrink = max(1.0, max(size) / Schema.MAX_SIDE, math.sqrt(size[0] * size[1] / Schema.MAX_PIXELS))
        size = [min(Schema.MAX_SIDE, max(8, round(x / shrink))) for x in size]
        spp = min(spp, Schema.MAX_SPP)
        if self.marches or self.tolerates:
            # raymarch's step and jitter; with a tolerance, the step it chose (prepare_scene
            # ran) and jitter off, as a tolerance has it: the hand ones should it be switched off
            step = float(dr.slice(self.integrator_params["step_size"]))
            jitter = bool(dr.slice(self.integrator_params["jitter"]))
        else:
            step, jitter = self.schema.step_range[1], False
        step = min(max(step, self.schema.step_range[0]), self.schema.step_range[1])
        state = {
            "camera": camera_from_sensor(self.sensor, center),
            "render": {"width": size[0], "height": size[1], "spp": spp,
                       "step_size": step, "jitter": jitter},
        }
        if self.tolerates:
            state["render"]["tolerance"] = shortest_float32(dr.slice(self.integrator_params["tolerance"]))
        elif self.switches_tolerance:
            state["render"]["tolerance"] = None         # off: the state's step and jitter apply
        if self.transfer is not None:
            state["transfer"] = self.transfer.default_state()
        if self.modes is not None:
            state.update(self.modes.default_state())
        return self.schema.validate({}, state)

    # ------------------------------------------------------------------ requests (any thread)

    def submit_render(self, state: dict, preview: bool = False, view: tuple[int, int] | None = None,
                      level: int | None = None) -> Ticket:
        """Queue a render of ``state`` (already validated), replacing a waiting one:
        at ``view`` (width, height; default: the state's size), interactive
        (``preview``: the controller picks the level) or at a given ``level``."""
        with self._cond:
            self._check_running()
            self._seq += 1
            ticket = Ticket(self._seq, "render", state, preview, view=view, level=level)
            if self._pending is not None:
                self._pending.finish(error=Superseded(
                    f"request {self._pending.seq} was superseded by request {ticket.seq}"))
                self.stats["dropped"] += 1
            self._pending = ticket
            self.state = state
            self._cond.notify()
        return ticket

    def set_state(self, state: dict) -> None:
        """Make ``state`` (validated) the current one without rendering it (a
        notebook's code changed it; the front end renders it at its own size)."""
        with self._cond:
            self._check_running()
            self.state = state

    def submit_call(self, state: dict, fn) -> Ticket:
        """Queue ``fn(self, state)`` to run in the worker, where every Mitsuba call of
        the scene runs; never dropped. For code that reads the scene (a notebook's
        ``view.scene``, ``view.params``, ``view.image()``)."""
        with self._cond:
            self._check_running()
            self._seq += 1
            ticket = Ticket(self._seq, "call", state, path=None)
            ticket.fn = fn
            self._jobs.append(ticket)
            self._cond.notify()
        return ticket

    def submit_save(self, state: dict, kind: str, path: str, overwrite: bool = False) -> Ticket:
        """Queue a save (``kind``: "image" or "scene") of ``state`` to ``path``; never
        dropped. Unless ``overwrite``, an existing ``path`` fails it with FileExistsError."""
        with self._cond:
            self._check_running()
            self._seq += 1
            ticket = Ticket(self._seq, kind, state, path=path, overwrite=overwrite)
            self._jobs.append(ticket)
            self.state = state
            self._cond.notify()
        return ticket

    def _check_running(self):
        if self._stopping:
            raise ServiceStopped("the viewer is stopping")

    def stop(self, timeout: float = 60.0) -> None:
        """Finish the render in progress, refuse the rest, save the state, end the worker."""
        with self._cond:
            self._stopping = True
            waiting = ([self._pending] if self._pending else []) + list(self._jobs)
            self._pending = None
            self._jobs.clear()
            self._cond.notify()
        for t in waiting:
            t.finish(error=ServiceStopped("the viewer stopped before this request was rendered"))
        self._worker.join(timeout)
        self.state_file.save(self.state)      # never raises: a failure was reported once
        if not self._worker.is_alive():
            # The renderer is released: the scene, its parameters and the medium's
            # arrays go with the last references to them (a notebook keeps the
            # stopped service as long as its view object lives).
            self.scene = self.sensor = self.sensor_params = self.integrator_params = None
            self.modes = None
            if self.transfer is not None:
                self.transfer.release()

    # ------------------------------------------------------------------ the worker

    def _run(self) -> None:
        while True:
            with self._cond:
                while not (self._stopping or self._pending or self._jobs):
                    self._cond.wait()
                if self._stopping:
                    return
                ticket = self._jobs.popleft() if self._jobs else self._pending
                if ticket is self._pending:
                    self._pending = None
            try:
                if ticket.kind == "render":
                    result = self.render(ticket.state, ticket.preview, ticket.seq, ticket.view, ticket.level)
                    if not result.preview:
                        self.state_file.save(ticket.state)
                elif ticket.kind == "call":
                    result = ticket.fn(self, ticket.state)
                else:
                    result = self._save(ticket)
                self._good_state = ticket.state
                ticket.finish(result)
            except Exception as e:       # reported to the request; the worker goes on
                self._recover(ticket)
                ticket.finish(error=e)

    def _recover(self, failed: Ticket) -> None:
        """After a failed render: the current state goes back to the last one that
        rendered (unless a newer request replaced it), and the transfer function is
        written in full next time (the failure may have left it half updated)."""
        with self._cond:
            if self.state is failed.state:
                self.state = self._good_state
        if self.transfer is not None:
            self.transfer.invalidate()
        if self.modes is not None:
            self.modes.invalidate()

    def render(self, state: dict, preview: bool = False, seq: int = 0, view: tuple[int, int] | None = None,
               level: int | None = None) -> Frame:
        """Render ``state`` now, in the calling thread (the worker, or a script with no
        server); see :meth:`submit_render` for ``preview``, ``view`` and ``level``."""
        plan, key = self.plan(state, preview, view, level)
        dr.kernel_history()     # clear what others left
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            # The frame time counts writing the state into the plugins too: a transfer
            # function's parameters_changed does work of its own (majorant, voxels).
            with self.refinement.timing() as timed:
                reloaded = self.apply(state, plan)
                image = mi.render(self.scene, sensor=self.sensor, spp=plan.spp, seed=0)
                dr.eval(image)
                dr.sync_thread()
            history = dr.kernel_history()
        # Kernels new to the process: compiled, or loaded from Dr.Jit's disk cache (a
        # kernel an edit should not need, whichever process compiled it first).
        compiled = sum(1 for k in history if k["type"] == dr.KernelType.JIT
                       and (not k["cache_hit"] or k["cache_disk"]))
        if not reloaded:        # a frame that loaded the scene anew says nothing about the next one
            self.refinement.record(key, plan, timed.ms, compiled)
        self.stats["renders"] += 1
        self.stats["compiled"] += compiled
        self.last_values = self.scene_values()
        if self.tolerates:      # the frame's step: the one the tolerance chose
            plan = dataclasses.replace(plan, step_size=self.last_values["integrator"]["step_size"], step_factor=1.0)
        return Frame(seq, np.array(image)[..., :3], plan, timed.ms, compiled)

    def plan(self, state: dict, preview: bool = False, view: tuple[int, int] | None = None,
             level: int | None = None) -> tuple[Plan, tuple]:
        """The frame to render for a request, and the key its time is recorded under.

        The refined frame (level 0) is the view's size (default: the state's), the
        state's samples and step; an interactive one is the controller's choice."""
        r = state["render"]
        frame = (r["width"], r["height"])
        size = tuple(view) if view is not None else frame
        plans = [level_plan(k, size, r["spp"], r["step_size"], self.schema.step_range[1],
                            state["camera"]["fov"], frame) for k in range(len(LEVELS))]
        key = (size, r["spp"])
        if level is None:
            level = self.refinement.choose(key, plans) if preview else 0
        plan = plans[level]
        refined = plans[0]
        if (plan.width, plan.height, plan.spp, plan.step_size) == \
                (refined.width, refined.height, refined.spp, refined.step_size):
            plan = refined          # nothing reduced (one sample per pixel already): it is the refined frame
        return plan, key

    def apply(self, state: dict, plan: Plan) -> bool:
        """Write ``state`` into the scene's parameters, as opaque values, for the frame
        ``plan``; True if the scene was loaded anew for it (a structural change)."""
        reloaded = self.document is not None and self._structure(state) != self._structure()
        if reloaded:
            self._reload(state)
        cam = state["camera"]
        p = self.sensor_params
        p["to_world"] = look_at_transform(cam["origin"], cam["target"], cam["up"])
        p["x_fov"] = plan.fov
        size = (plan.width, plan.height)
        if tuple(p["film.size"]) != size:
            p["film.size"] = mi.ScalarVector2u(*size)
        p.update()
        # params.update() leaves literals: opaque values keep the kernel when they change.
        dr.make_opaque(p["to_world"], p["x_fov"])
        if self.marches:
            q = self.integrator_params
            q["step_size"] = plan.step_size
            q["jitter"] = state["render"]["jitter"]
            q.update()
        if self.tolerates:
            self._apply_tolerance(state["render"]["tolerance"])
        if self.transfer is not None:
            self.transfer.apply(state["transfer"])
        if self.modes is not None:
            self.modes.apply(state)
        return reloaded

    def _apply_tolerance(self, tolerance: float) -> None:
        """Write ``tolerance`` into raymarch and let it choose the step now: what it
        refuses (below its float32 floor, or this scene's) is refused by name, as the
        state's ``render.tolerance``. The step and the threshold it chooses are opaque:
        a new tolerance compiles nothing."""
        q = self.integrator_params
        try:
            if float(dr.slice(q["tolerance"])) != float(np.float32(tolerance)):
                q["tolerance"] = tolerance
                q.update()
            self.scene.integrator().prepare_scene(self.scene)
        except ValueError as e:
            raise StateError("render.tolerance", tolerance, f"a tolerance this scene takes: {one_line(str(e))}") \
                from None

    def _save(self, ticket: Ticket) -> dict:
        state, path = ticket.state, ticket.path
        # Checked again here, where saves run one at a time: two requests for one new
        # name both passed the HTTP thread's check, and only the first may write.
        if not ticket.overwrite and os.path.lexists(path):
            raise FileExistsError(f"{path} exists")
        if ticket.kind == "image":
            frame = self.render(state, False, ticket.seq)     # the state's size: the saved frame
            write_image_atomic(self.sensor.film().bitmap(), path)
            result = {"path": path, "width": frame.width, "height": frame.height}
        else:
            self.document.write_scene(path, state["camera"], state["render"], self._xml_edit(state, viewer=False))
            result = {"path": path}
        self.stats["saves"] += 1
        self.state_file.save(state)
        return result

    # ------------------------------------------------------------------ what the scene holds now

    def scene_values(self) -> dict:
        """The values the scene's plugins hold now (read back from ``mi.traverse``, not
        from the state). Called by the worker after each render (``last_values``): what
        that render used."""
        m = np.array(self.sensor.world_transform().matrix, np.float64).reshape(4, 4)
        out = {"sensor": {"to_world": m.tolist(), "origin": m[:3, 3].tolist(),
                          "x_fov": float(dr.slice(self.sensor_params["x_fov"])),
                          "film_size": [int(x) for x in self.sensor.film().size()]}}
        if self.marches:
            out["integrator"] = {"step_size": float(dr.slice(self.integrator_params["step_size"])),
                                 "jitter": bool(dr.slice(self.integrator_params["jitter"]))}
        if self.tolerates:
            q = self.integrator_params
            out["integrator"] = {"tolerance": float(dr.slice(q["tolerance"])),
                                 "step_size": float(dr.slice(q["step_size"])),
                                 "opacity_threshold": float(dr.slice(q["opacity_threshold"]))}
        if self.transfer is not None:
            out["transfer"] = self.transfer.values()
        if self.modes is not None:
            out["modes"] = self.modes.values()
        return out
