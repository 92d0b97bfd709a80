"""The viewer's progressive refinement, without timing: the refinement controller
fed recorded frame times (its clock injected), the levels' frames, and the framing
of a view around the saved image."""

from __future__ import annotations

import math
import os

import pytest
from viewer_tools import copy_scenes

from mitvol.viewer.refine import LEVELS, MIN_SIDE, RefinementController, fitted_fov, level_plan


class FakeClock:
    """Seconds that move only when the test says so."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now

    def advance(self, seconds):
        self.now += seconds


VIEW = (600, 400)
SPP = 4
STEP = 0.004


def plans(view=VIEW, spp=SPP, frame=VIEW):
    return [level_plan(k, view, spp, STEP, 1.0, 35.0, frame) for k in range(len(LEVELS))]


def key(view=VIEW, spp=SPP):
    return (view, spp)


# ---------------------------------------------------------------------- the levels

def test_level_zero_is_the_view_at_the_states_samples_and_step():
    p = plans()[0]
    assert (p.width, p.height, p.spp, p.step_size, p.fov, p.preview) == (600, 400, SPP, STEP, 35.0, False)


def test_levels_reduce_pixels_then_samples_then_lengthen_the_step():
    ps = plans()
    assert [(p.width, p.height) for p in ps] == [(600, 400), (600, 400), (300, 200), (200, 133), (150, 100),
                                                 (100, 67), (75, 50)]
    assert [p.spp for p in ps] == [SPP] + [1] * 6
    assert [p.step_factor for p in ps] == [1.0, 1.0, 1.0, 1.0, 1.5, 2.0, 2.0]
    assert [p.step_size for p in ps] == pytest.approx([STEP * p.step_factor for p in ps])
    work = [p.work for p in ps]
    assert work == sorted(work, reverse=True) and all(p.preview for p in ps[1:])


def test_a_small_view_keeps_its_smallest_side_at_eight_pixels():
    ps = plans(view=(40, 20))
    assert min(min(p.width, p.height) for p in ps) == MIN_SIDE
    assert (ps[-1].width, ps[-1].height) == (16, 8)          # the aspect kept


def test_a_longer_step_stays_within_the_largest_allowed():
    p = level_plan(6, VIEW, 1, 0.8, 1.0, 35.0, VIEW)
    assert p.step_size == 1.0 and p.step_factor == 1.25


# ---------------------------------------------------------------------- the framing

def test_a_view_of_the_saved_frames_aspect_has_its_field_of_view_exactly():
    for frame, view in (((64, 64), (300, 300)), ((640, 480), (320, 240)), ((48, 64), (48, 64))):
        assert fitted_fov(35.0, frame, view) == 35.0                  # exactly: no tan/atan round trip


def test_a_narrower_view_keeps_the_horizontal_field_a_wider_one_widens_it():
    assert fitted_fov(40.0, (64, 64), (300, 600)) == 40.0             # more above and below
    wide = fitted_fov(40.0, (64, 64), (600, 300))                     # twice as wide: the frame's height fills
    assert math.tan(math.radians(wide) / 2) == pytest.approx(2 * math.tan(math.radians(20.0)), rel=1e-12)
    assert fitted_fov(170.0, (8, 64), (2048, 8)) == 175.0             # kept a camera


# ---------------------------------------------------------------------- the controller

def test_timing_reads_the_injected_clock():
    clock = FakeClock()
    c = RefinementController(clock=clock)
    with c.timing() as t:
        clock.advance(0.0425)
    assert t.ms == pytest.approx(42.5)


def test_a_fast_machine_drags_at_the_finest_level():
    c = RefinementController(budget_ms=50)
    ps = plans()
    c.record(key(), ps[0], 30.0)                 # a refined frame: 30 ms at 4 spp
    assert c.choose(key(), ps) == 1              # one sample per pixel, all pixels


def test_a_slow_machine_drags_at_the_level_predicted_within_the_budget():
    c = RefinementController(budget_ms=50)
    ps = plans()
    c.record(key(), ps[0], 1600.0)               # 1.6 s at 600×400×4
    # Predicted from the cost per sample: level 1: 400 ms, 2: 100, 3: 44, ...
    assert c.predicted_ms(key(), ps, 2) == pytest.approx(100.0)
    assert c.choose(key(), ps) == 3


def test_the_level_follows_the_measured_frame_time_with_hysteresis():
    c = RefinementController(budget_ms=50, smoothing=1.0)    # no smoothing: each frame decides
    ps = plans()
    c.record(key(), ps[0], 1600.0)
    assert c.choose(key(), ps) == 3
    c.record(key(), ps[3], 80.0)                 # slower than predicted (the machine is busy)
    assert c.choose(key(), ps) == 4
    c.record(key(), ps[4], 30.0)
    assert c.choose(key(), ps) == 4              # level 3 was measured at 80 ms: over the budget
    c.record(key(), ps[3], 40.0)                 # level 3 again (say, another drag): 40 ms
    assert c.choose(key(), ps) == 4              # within the budget but not by the margin (0.7 × 50)
    c.record(key(), ps[3], 30.0)
    assert c.choose(key(), ps) == 3              # now it is
    c.record(key(), ps[3], 60.0)
    assert c.choose(key(), ps) == 4              # over the budget: coarser at once


def test_the_coarsest_level_when_nothing_holds_the_budget():
    c = RefinementController(budget_ms=5)
    ps = plans()
    c.record(key(), ps[0], 100000.0)
    assert c.choose(key(), ps) == len(LEVELS) - 1


def test_frames_that_compiled_a_kernel_are_not_measured():
    c = RefinementController(budget_ms=50)
    ps = plans()
    c.record(key(), ps[0], 2000.0, compiled=1)   # the compiler's time, not the renderer's
    assert c.predicted_ms(key(), ps, 1) is None
    assert c.choose(key(), ps) == 3              # nothing measured: the middle level
    c.record(key(), ps[3], 10.0)
    assert c.choose(key(), ps) == 2              # predicted 22.5 ms, within 0.7 × the budget


def test_views_are_measured_apart_and_share_the_cost_per_sample():
    c = RefinementController(budget_ms=50)
    big, small = ((1200, 800), 1), ((300, 200), 1)
    pb, psmall = plans(big[0], 1, big[0]), plans(small[0], 1, small[0])
    c.record(big, pb[0], 400.0)                  # 1200×800 at 1 spp: 400 ms
    assert c.choose(big, pb) == 3
    assert c.choose(small, psmall) == 1          # predicted 25 ms: the whole small view


@pytest.mark.parametrize("kwargs,message", [
    ({"budget_ms": 0}, "budget_ms = 0 is invalid: expected a positive number of milliseconds"),
    ({"budget_ms": float("nan")}, "budget_ms = nan is invalid"),
    ({"idle_ms": -1}, "idle_ms = -1 is invalid: expected a number of milliseconds, 0 or more"),
])
def test_bad_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message}"):
        RefinementController(**kwargs)


def test_the_render_service_times_frames_with_the_controllers_clock(tmp_path):
    from mitvol.viewer.render import RenderService

    class TickingClock(FakeClock):
        def __call__(self):           # every reading 35 ms later: a frame reads it twice
            self.now += 0.035
            return self.now

    scenes = copy_scenes(tmp_path)
    service = RenderService(os.path.join(scenes, "heterogeneous_box.xml"), {"res": "16"},
                            refinement=RefinementController(clock=TickingClock()))
    try:
        frame = service.render(service.state, view=(24, 16), level=2)
        assert frame.render_ms == pytest.approx(35.0)
        assert (frame.width, frame.height, frame.level, frame.plan.spp) == (12, 8, 2, 1)
    finally:
        service.stop()
