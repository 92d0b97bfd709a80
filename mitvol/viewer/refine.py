"""Progressive refinement: what to render while the user drags, and how the view's
size and the saved image's size frame one camera.

While the user drags or edits, the page asks for *interactive* frames; the
:class:`RefinementController` picks a :data:`LEVELS` entry for each (fewer pixels,
one sample per pixel and, at the coarsest levels, a longer step) so that the frame
time stays within a budget (50 ms by default), from the frame times it measured.
When the user stops, the page asks for the *refined* frame (level 0): the view's
full size, the state's samples per pixel and the state's (the scene's) step.

The levels are a short fixed list, not a continuous scale: Dr.Jit compiles a kernel
per image size (and per sample count), so a preview at an arbitrary size would
compile on nearly every frame. With a few levels each compiles once per view size.

The controller measures with an injected clock (``clock()``: seconds, monotonic)
and decides from what it recorded, so it is tested without timing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time

#: The frame time an interactive frame should stay within, by default (milliseconds).
DEFAULT_BUDGET_MS = 50.0
#: How long the page waits after the last change before it asks for the refined frame
#: (milliseconds). Releasing the mouse asks at once.
DEFAULT_IDLE_MS = 200.0


@dataclasses.dataclass(frozen=True)
class Level:
    """A way to render a frame: each side divided by ``divisor``, one sample per pixel
    when ``one_spp``, the step multiplied by ``step_factor``."""

    divisor: int
    step_factor: float
    one_spp: bool


#: Level 0 is the refined frame. The step grows only where the pixels are at least
#: four times coarser than the view's: a pixel then spans several of the view's
#: pixels across the ray, and a step of one voxel instead of half a voxel still
#: samples finer along the ray than the pixel does across it, while the frame
#: costs a third to a half less.
LEVELS = (
    Level(1, 1.0, False),       # 0: refined: the view's size, the state's spp and step
    Level(1, 1.0, True),        # 1: one sample per pixel
    Level(2, 1.0, True),
    Level(3, 1.0, True),
    Level(4, 1.5, True),
    Level(6, 2.0, True),
    Level(8, 2.0, True),
)

#: A preview's smallest side, in pixels (the schema's smallest image).
MIN_SIDE = 8


@dataclasses.dataclass(frozen=True)
class Plan:
    """What one frame renders: its size, samples, step and horizontal field of view;
    ``step_factor``: how much longer its step is than the state's."""

    width: int
    height: int
    spp: int
    step_size: float
    fov: float
    level: int
    step_factor: float = 1.0

    @property
    def preview(self) -> bool:
        return self.level != 0

    @property
    def work(self) -> float:
        """Relative cost: the samples taken along all rays (pixels × spp / step factor)."""
        return self.width * self.height * self.spp / self.step_factor


def fitted_fov(fov: float, frame: tuple[int, int], image: tuple[int, int]) -> float:
    """The horizontal field of view of an image of size ``image`` that shows the
    whole of a frame of size ``frame`` seen with horizontal field of view ``fov``
    (degrees), centred, and more around it where the aspects differ.

    The saved image is that frame (the state's width and height), so the view always
    shows what would be saved. An image of the frame's aspect gets ``fov`` itself
    (exactly, so that the view and the saved scene match pixel for pixel); a wider
    one a wider field; a narrower one the same horizontal field (more above and below).
    """
    fw, fh = frame
    w, h = image
    if w * fh <= h * fw:                  # as wide as the frame or narrower
        return fov
    half = math.tan(math.radians(fov) / 2.0) * (w * fh) / (h * fw)
    return min(math.degrees(2.0 * math.atan(half)), 175.0)


def level_plan(level: int, size: tuple[int, int], spp: int, step: float, step_max: float,
               fov: float, frame: tuple[int, int]) -> Plan:
    """The frame that ``level`` renders of a view ``size`` pixels large."""
    lv = LEVELS[level]
    w, h = size
    if lv.divisor > 1:
        # Both sides divided alike, the smaller kept at MIN_SIDE at least.
        d = min(lv.divisor, max(1.0, min(w, h) / MIN_SIDE))
        w, h = max(MIN_SIDE, round(w / d)), max(MIN_SIDE, round(h / d))
    s = 1 if lv.one_spp else spp
    st = min(step * lv.step_factor, step_max)
    return Plan(w, h, s, st, fitted_fov(fov, frame, (w, h)), level, st / step)


class RefinementController:
    """Chooses the level of each interactive frame to hold ``budget_ms``.

    It keeps, per level and view (size and spp), the smoothed frame time it measured
    (frames that compiled a kernel are left out: they time the compiler). A level
    not measured yet is predicted from the measured cost per unit of work
    (:attr:`Plan.work`) of the frames it has seen. The chosen level becomes finer
    only when the finer one is predicted to take at most ``hysteresis`` × the
    budget, so that it does not alternate between two levels on noisy timings; it
    becomes coarser as soon as the current one is over the budget.
    """

    def __init__(self, budget_ms: float = DEFAULT_BUDGET_MS, idle_ms: float = DEFAULT_IDLE_MS,
                 clock=time.perf_counter, smoothing: float = 0.5, hysteresis: float = 0.7):
        if not (isinstance(budget_ms, (int, float)) and math.isfinite(budget_ms) and budget_ms > 0):
            raise ValueError(f"budget_ms = {budget_ms!r} is invalid: expected a positive number of milliseconds")
        if not (isinstance(idle_ms, (int, float)) and math.isfinite(idle_ms) and idle_ms >= 0):
            raise ValueError(f"idle_ms = {idle_ms!r} is invalid: expected a number of milliseconds, 0 or more")
        self.budget_ms = float(budget_ms)
        self.idle_ms = float(idle_ms)
        self.clock = clock
        self.smoothing = smoothing
        self.hysteresis = hysteresis
        self._measured: dict[tuple, float] = {}        # (view, level) -> smoothed ms
        self._ms_per_work: float | None = None          # smoothed, over all levels
        self._level: dict[tuple, int] = {}              # view -> the level chosen last

    # ------------------------------------------------------------------ measuring

    @contextlib.contextmanager
    def timing(self):
        """Times the body with the clock: ``with c.timing() as t: ...`` then ``t.ms``."""
        t = _Timing()
        start = self.clock()
        try:
            yield t
        finally:
            t.ms = 1000.0 * (self.clock() - start)

    def record(self, view: tuple, plan: Plan, ms: float, compiled: int = 0) -> None:
        """A frame of ``plan`` for ``view`` (size and spp) took ``ms``; ``compiled``
        kernels were compiled for it (then its time says nothing about the next one)."""
        if compiled or not math.isfinite(ms) or ms < 0:
            return
        key = (view, plan.level)
        old = self._measured.get(key)
        self._measured[key] = ms if old is None else old + self.smoothing * (ms - old)
        per = ms / max(plan.work, 1.0)
        self._ms_per_work = per if self._ms_per_work is None else \
            self._ms_per_work + self.smoothing * (per - self._ms_per_work)

    # ------------------------------------------------------------------ choosing

    def predicted_ms(self, view: tuple, plans: list[Plan], level: int) -> float | None:
        """The frame time expected of ``level`` (None: nothing measured yet)."""
        if (view, level) in self._measured:
            return self._measured[(view, level)]
        if self._ms_per_work is None:
            return None
        return self._ms_per_work * plans[level].work

    def choose(self, view: tuple, plans: list[Plan]) -> int:
        """The level (1 … len(plans) - 1) of the next interactive frame of ``view``,
        whose candidate frames are ``plans`` (index = level)."""
        last = len(plans) - 1
        current = self._level.get(view)
        if current is None:
            # Nothing seen of this view yet: the finest level predicted within the
            # budget, or the middle of the list if nothing was measured at all.
            current = next((lv for lv in range(1, last + 1)
                            if (p := self.predicted_ms(view, plans, lv)) is not None and p <= self.budget_ms),
                           last if self._ms_per_work is not None else min(3, last))
        else:
            while current < last and (p := self.predicted_ms(view, plans, current)) is not None \
                    and p > self.budget_ms:
                current += 1
            while current > 1 and (p := self.predicted_ms(view, plans, current - 1)) is not None \
                    and p <= self.hysteresis * self.budget_ms:
                current -= 1
        self._level[view] = current
        return current

    def info(self) -> dict:
        """What the page needs: the budget, its idle delay, and the levels."""
        return {"budget_ms": self.budget_ms, "idle_ms": self.idle_ms,
                "levels": [dataclasses.asdict(lv) for lv in LEVELS]}


class _Timing:
    ms: float = math.nan
