"""Property-based differential test of ``raymarch`` (issue 11, "What must be shown").

Hypothesis draws scenes the way users bring them, and each example renders a 16×16
image (1 spp at the pixel centres, jitter off, a fixed film so that few kernels
compile) with ``skip_empty`` on and off and asserts:

1. **Skipping changes nothing:** the two images are bit-identical
   (``np.array_equal``, not a tolerance).
2. **No non-finite pixel,** also with NaN, +inf and -inf voxels in the grid.
3. **The image is the emission–absorption integral:** every pixel agrees with
   :mod:`mitvol.reference` (the exact float64 integral through the trilinear field,
   on the data after the non-finite policy of docs/volumes.md, redone here in numpy:
   NaN and -inf read as the smallest finite value, +inf as the largest) at the fine
   step ``h`` = 1/8 of the smallest voxel extent (at most 3000 steps along the box's
   diagonal), within

       tol = |L_mid − L_ref| + B.

   ``L_mid`` is the march of docs/raymarch.md done in float64 by
   :func:`fuzztools.midpoint_march`: steps of ``h`` from ``max(t_enter, 0)``, the last
   one its true length, each sampled at its midpoint, ``α = 1 − e^{−σΔ}``, front to
   back, early termination as documented. So ``|L_mid − L_ref|`` is the midpoint
   rule's own error on that very ray: second order in ``h`` where the field is smooth
   (``h²/24·|σ''|`` per unit length, and at each kink, i.e. the lattice planes and
   where the intensity crosses a transfer-function point, ``h²/8`` times the jump of
   ``σ'``), first order only across a transfer-function step or a spike narrower than
   a step; at 1/8 voxel it is below 1e-6 in most examples and up to a few 1e-2 on
   steps and spikes. Docs/raymarch.md documents no fixed tolerance for grids (it
   states the midpoint rule, second order, and the float32 limits), so the test
   computes the rule's error instead of assuming one.

   ``B`` bounds what float32 can change in the same scheme (first order, doubled):
   each lookup's position is off by a few ulps of the coordinates and by the error
   of the ray's start (the float32 slab test in the box's frame, against a box fitted
   to float32 mesh vertices, with its sensitivity per ray: grazing rays, rays in a
   face plane and rays from an edge or corner are ill-conditioned),
   which through the grid's largest voxel-to-voxel step bounds how far each sample's
   σ and colour can move; their effect on ``L`` is bounded by ``|∂L/∂σ_k| ≤ Δ_k·T_k·M``
   and ``|∂L/∂c_k| = T_k·α_k`` (``M``: the largest colour or background), plus
   ``σ_max·M`` per unit of chord error, a few ulps of ``M`` per compositing step, and
   ``(1 − threshold)·M`` where early termination may stop one step apart.
4. **The marcher is that scheme:** ``|L − L_mid| ≤ B`` as well. (4) implies (3); it
   also catches a sample moved within a step, which (3)'s tolerance could hide.

Random inputs: grid sizes 1–70 per axis (half of them from 1, odd sizes, primes and
multiples of 8 ± 1); data from dense noise to single voxels, one-voxel sheets and
shells; the box's ``to_world`` built in numpy and passed as a matrix (rotations about
non-unit axes, normalised here since Mitsuba's rotate() does not, shears,
stretches, sizes 1e-3, ~1 and 1e3, translations up to 1e3); Mitsuba's
``heterogeneous`` medium and mitvol's ``classified`` one (``piecewise`` transfer
functions of 1–12 opacity points: ramps, narrow spikes, steps, flat, zero bands; 1–12
colour points; intensity offsets and spans, default and explicit ranges); cameras
outside, inside and exactly on a face plane (looking in, out and along it); up to
four NaN/±inf voxels; early termination on and off. The issue's own failures (57³
and 61³ shells, NaN and ±inf voxels) run first as explicit examples.

Budget: ``MITVOL_FUZZ_EXAMPLES`` examples in all, half per medium (default 200: about
half a minute here with the JIT compiles); ``make fuzz`` runs a long budget and
prints how many examples were tried (``-s``, Hypothesis's statistics). Settings:
Hypothesis pinned in pyproject.toml, ``derandomize=True`` (the same examples every
run), no database, no deadline (a first JIT compile exceeds any); Hypothesis's
targeting pushes towards the largest ``|L − L_mid|/B``.
"""

from __future__ import annotations

import os
import warnings

import mitsuba as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings, target
from hypothesis import strategies as st

import fuzztools as F

EXAMPLES = int(os.environ.get("MITVOL_FUZZ_EXAMPLES", "200"))

#: Grid sizes users bring: 1, odd, primes, multiples of 8 and their neighbours.
SIZES = [1, 2, 3, 5, 7, 8, 9, 11, 13, 15, 16, 17, 19, 23, 24, 25, 29, 31, 32, 33, 37, 39, 40,
         41, 43, 47, 48, 49, 53, 55, 56, 57, 59, 61, 63, 64, 65, 67, 69, 70]

DATA_KINDS = ["noise", "sparse noise", "voxels", "blobs", "sheet", "shell", "constant", "ramp"]

COUNTER = {"examples": 0}


def unit_floats(lo=-1.0, hi=1.0):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vec3(lo=-1.0, hi=1.0):
    return st.tuples(unit_floats(lo, hi), unit_floats(lo, hi), unit_floats(lo, hi))


@st.composite
def boxes(draw):
    rotated = draw(st.booleans())
    axis = draw(vec3(-3.0, 3.0)) if rotated else (0.0, 0.0, 1.0)
    angle = draw(st.one_of(st.sampled_from([90.0, 180.0, 30.0]), unit_floats(-180.0, 180.0))) \
        if rotated else 0.0
    sheared = draw(st.booleans())
    shear = draw(vec3(-0.6, 0.6)) if sheared else (0.0, 0.0, 0.0)
    stretch = draw(st.one_of(st.just((1.0, 1.0, 1.0)),
                             st.tuples(*[st.sampled_from([0.25, 0.5, 1.0, 2.0, 3.0]) for _ in range(3)]),
                             vec3(0.3, 3.0)))
    size = draw(st.sampled_from([1.0, 1e-3, 1e3, 0.7]))
    far = size >= 0.5 and draw(st.integers(0, 3)) == 0
    # translations: none, about the box's size, or (boxes of size ~1 and 1e3) 1e3 absolute
    return F.Box(axis=axis, angle=angle, shear=shear, stretch=stretch, size=size,
                 offset=draw(vec3()), distance=draw(st.sampled_from([0.0, 0.5, 3.0])) if not far else 0.0,
                 far=far)


@st.composite
def cameras(draw):
    kind = draw(st.sampled_from(["outside", "outside", "inside", "face"]))
    position = draw(vec3(-0.95, 0.95)) if kind == "inside" else \
        draw(st.tuples(*[st.one_of(unit_floats(), st.sampled_from([-1.0, 0.0, 1.0, 0.5]))
                         for _ in range(3)])) if kind == "face" else draw(vec3())
    return F.Camera(kind=kind, position=position, direction=draw(vec3()),
                    axis=draw(st.integers(0, 2)), sign=draw(st.sampled_from([1.0, -1.0])),
                    look=draw(st.sampled_from(["in", "out", "along", "any"])),
                    distance=draw(st.floats(1.3, 6.0)),
                    fov=draw(st.floats(15.0, 100.0)), up=draw(vec3()))


@st.composite
def transfers(draw):
    kind = draw(st.sampled_from(["ramp", "many", "spike", "flat", "step", "zero band"]))
    value = st.floats(0.0, 1.0)
    position = st.floats(0.0, 1.0)
    if kind == "ramp":
        xs = sorted(draw(st.lists(position, min_size=2, max_size=4)))
        ys = draw(st.lists(value, min_size=len(xs), max_size=len(xs)))
    elif kind == "many":
        xs = sorted(draw(st.lists(position, min_size=9, max_size=12)))
        ys = draw(st.lists(value, min_size=len(xs), max_size=len(xs)))
    elif kind == "spike":                       # narrow triangles, zero elsewhere
        xs, ys = [], []
        for c in sorted(draw(st.lists(st.floats(0.05, 0.95), min_size=1, max_size=3))):
            w = draw(st.sampled_from([1e-3, 3e-3, 1e-2, 3e-2]))
            if xs and c - w <= xs[-1]:
                continue
            xs += [c - w, c, c + w]
            ys += [0.0, draw(st.floats(0.3, 1.0)), 0.0]
    elif kind == "flat":
        n = draw(st.integers(1, 2))
        xs = sorted(draw(st.lists(position, min_size=n, max_size=n)))
        ys = [draw(value)] * n
    elif kind == "step":                        # two points at one position
        x = draw(st.floats(0.05, 0.95))
        up = draw(st.floats(0.2, 1.0))
        xs, ys = [x, x], [0.0, up]
        if draw(st.booleans()):
            x2 = draw(st.floats(x, 1.0))
            if x2 > x:
                xs += [x2, x2]
                ys += [up, 0.0]
    else:                                       # zero below a threshold: empty bricks
        x = draw(st.floats(0.0, 0.9))
        xs, ys = [0.0, x, 1.0], [0.0, 0.0, draw(st.floats(0.2, 1.0))]
    if max(ys) <= 0.0:
        ys[-1] = 0.5
    xs, ys = at_most_two_per_position(xs, ys)
    n_c = draw(st.sampled_from([1, 2, 4, 12]))
    cx = sorted(draw(st.lists(position, min_size=n_c, max_size=n_c)))
    cx, cy = at_most_two_per_position(cx, [draw(vec3(0.05, 1.5)) for _ in range(n_c)])
    return F.Transfer(tuple(xs), tuple(ys), tuple(cx), tuple(cy), kind)


def at_most_two_per_position(xs, ys):
    """Control points as the transfer functions take them: a third point at one
    position is dropped (two make a step)."""
    out_x, out_y = [], []
    for x, y in zip((float(np.float32(x)) for x in xs), ys):     # positions as float32 holds them
        if len(out_x) < 2 or out_x[-2] != x:
            out_x.append(x)
            out_y.append(y)
    return out_x, out_y


@st.composite
def cases(draw, medium):
    size = st.one_of(st.sampled_from(SIZES), st.integers(1, 70))
    shape = (draw(size), draw(size), draw(size))
    voxels = shape[0] * shape[1] * shape[2]
    bad = draw(st.one_of(st.just(()), st.just(()),
                         st.lists(st.sampled_from(["nan", "inf", "-inf"]), min_size=1, max_size=4)
                         .map(tuple)))
    bad = bad[:voxels - 1]                        # at least one finite voxel
    classified = medium == "classified"
    return F.Case(
        medium=medium, shape=shape, data=draw(st.sampled_from(DATA_KINDS)),
        seed=draw(st.integers(0, 2 ** 16)), nonfinite=bad, box=draw(boxes()), camera=draw(cameras()),
        tf=draw(transfers()) if classified else None,
        value_map=draw(st.sampled_from([(0.0, 1.0), (-1024.0, 4095.0), (0.0, 1e-3), (100.0, 50.0)]))
        if classified else (0.0, 1.0),
        value_range=draw(st.one_of(st.none(), st.tuples(st.floats(-0.2, 0.3),
                                                        st.floats(0.7, 1.2))))
        if classified else None,
        optical_depth=draw(st.sampled_from([0.05, 0.5, 2.0, 8.0, 50.0])),
        # absorbing media are seen against the background: never black for them
        background=draw(st.one_of(st.just((0.0, 0.0, 0.0)), vec3(0.05, 1.5)) if classified
                        else vec3(0.05, 1.5)),
        threshold=draw(st.sampled_from([1.0, 1.0, 0.99, 0.9])))


# The issue's own failures as explicit examples, run first in every budget: shells at
# 57³ and 61³ (brick misplacement, up to 0.8 off), a NaN voxel in a heterogeneous
# grid, NaN and ±inf in a classified one (before the fixes of a74691f and 7d0c023).
_BOX = F.Box(axis=(0.26, 0.93, 0.26), angle=25.0, shear=(0.0, 0.0, 0.0), stretch=(0.9, 0.6, 0.8),
             size=1.0, offset=(1.0, 0.0, 0.0), distance=0.0, far=False)
_CAM = F.Camera(kind="outside", position=(0.6, 0.45, 0.5), direction=(0.0, 0.0, 0.0), axis=0, sign=1.0,
                look="any", distance=2.0, fov=40.0, up=(0.0, 0.0, 1.0))
_TF = F.Transfer((0.0, 0.5, 1.0), (0.0, 0.0, 1.0), (0.0, 1.0), ((0.2, 0.4, 1.0), (1.0, 0.8, 0.3)), "zero band")
ISSUE_CASES = [
    F.Case("heterogeneous", (57, 57, 57), "shell", 0, (), _BOX, _CAM, None, (0.0, 1.0), None, 8.0,
           (1.0, 0.8, 0.6), 1.0),
    F.Case("classified", (61, 61, 61), "shell", 0, (), _BOX, _CAM, _TF, (0.0, 1.0), None, 8.0,
           (0.1, 0.1, 0.1), 1.0),
    F.Case("heterogeneous", (16, 16, 16), "noise", 1, ("nan",), _BOX, _CAM, None, (0.0, 1.0), None, 2.0,
           (1.0, 0.8, 0.6), 1.0),
    F.Case("classified", (9, 7, 5), "noise", 2, ("inf", "-inf", "nan"), _BOX, _CAM, _TF, (0.0, 1.0), None,
           2.0, (0.1, 0.2, 0.3), 1.0),
]


def check(case: F.Case):
    COUNTER["examples"] += 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # the non-finite policy warns, as documented
        built = F.build(case)
        images = {skip: np.array(mi.render(scene, spp=1, seed=0), np.float64)
                  for skip, scene in built.scenes.items()}
    off, on = images[False], images[True]
    event("non-finite voxels" if case.nonfinite else "finite voxels")
    event(f"skipping {F.skipping(built.scenes[True])}")

    # (2) every pixel finite, with and without skipping
    assert np.all(np.isfinite(off)), f"non-finite pixels without skipping: {np.argwhere(~np.isfinite(off))[:5]}"
    assert np.all(np.isfinite(on)), f"non-finite pixels with skipping: {np.argwhere(~np.isfinite(on))[:5]}"

    # (1) bit-identical with and without skipping
    if not np.array_equal(on, off):
        diff = np.abs(on - off)
        raise AssertionError(f"skip_empty changes the image: max |Δ| = {diff.max():.3g} in "
                             f"{int((diff.max(axis=2) > 0).sum())} of {FILM2} pixels, e.g. at "
                             f"{np.unravel_index(diff.argmax(), diff.shape)[:2]}")

    # (3) against the float64 reference, within the midpoint rule's error and float32's bound
    o, d = F.sensor_rays(built.scenes[False])
    event(f"camera {case.camera.kind}" + (" (exactly on the face plane)" if F.on_face(built, o) else ""))
    ref = F.reference(built, o, d)
    mid = F.midpoint_march(built, o, d, case.threshold)
    L = off.reshape(-1, 3)
    err = np.abs(L - ref.L)
    midpoint_error = np.abs(mid.L - ref.L)
    tol = midpoint_error + mid.bound
    event(f"midpoint error {bucket(midpoint_error.max())}")
    hits = int(mid.hit.sum())
    event("rays in the box: " + ("none" if hits == 0 else "all" if hits == FILM2 else "some"))
    # (4) and the march is the documented one, to float32's bound
    slack = np.abs(L - mid.L)
    q = np.divide(slack, mid.bound, out=np.zeros_like(slack), where=mid.bound > 0)
    q[(mid.bound == 0) & (slack > 0)] = np.inf
    target(float(q.max()), label="|raymarch - float64 march| / float32 bound")

    def where(k):
        return (f"pixel (row, col) {divmod(k[0], F.FILM)} channel {k[1]}: raymarch {L[k]:.7g}, reference "
                f"{ref.L[k]:.7g}, float64 march {mid.L[k]:.7g} (its error {midpoint_error[k]:.3g}), "
                f"float32 bound {mid.bound[k]:.3g}; ray o = {o[k[0]].tolist()}, d = {d[k[0]].tolist()}, "
                f"{mid.steps[k[0]]} steps of {built.step:.4g}")

    out = err > tol
    if out.any():
        k = np.unravel_index(np.argmax(np.where(out, err - tol, -np.inf)), err.shape)
        raise AssertionError(f"raymarch is off the reference by {err[k]:.3g} > tolerance {tol[k]:.3g} in "
                             f"{int(out.any(axis=1).sum())} pixels; worst at " + where(k))
    out = slack > mid.bound
    if out.any():
        k = np.unravel_index(np.argmax(q), q.shape)
        raise AssertionError(f"raymarch is off the float64 march by {slack[k]:.3g} > float32 bound "
                             f"{mid.bound[k]:.3g} in {int(out.any(axis=1).sum())} pixels; worst at " + where(k))
    return float(q.max()), float(midpoint_error.max()), float(mid.bound.max()), float(err.max())


FILM2 = F.FILM * F.FILM


def bucket(x):
    for edge in (1e-6, 1e-5, 1e-4, 1e-3, 1e-2):
        if x < edge:
            return f"< {edge:g}"
    return ">= 0.01"


def _with_examples(chosen):
    def decorate(fn):
        for case in reversed(chosen):
            fn = example(case)(fn)
        return fn
    return decorate


FUZZ = settings(max_examples=max(EXAMPLES // 2, 1), derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.large_base_example, HealthCheck.filter_too_much],
                print_blob=False)


@FUZZ
@_with_examples([c for c in ISSUE_CASES if c.medium == "heterogeneous"])
@given(cases("heterogeneous"))
def test_heterogeneous_medium(case):
    """Mitsuba's ``heterogeneous`` medium (a ``gridvolume`` σ_t, absorbing) under raymarch."""
    check(case)


@FUZZ
@_with_examples([c for c in ISSUE_CASES if c.medium == "classified"])
@given(cases("classified"))
def test_classified_medium(case):
    """mitvol's ``classified`` medium with a ``piecewise`` transfer function."""
    check(case)


@pytest.fixture(scope="module", autouse=True)
def report_count():
    yield
    print(f"\ntest_fuzz: {COUNTER['examples']} examples tried (MITVOL_FUZZ_EXAMPLES={EXAMPLES}, "
          "each: two renders, the float64 reference and the float64 march)")


def test_midpoint_march_converges_to_the_reference():
    """The float64 march that sizes the tolerance is itself right: on a smooth classified
    field its error against the reference falls as h² (it shares no code with the
    renderer). And its float32 bound is not vacuous: on this well-conditioned scene it
    is below 1e-3, while the renderer stays within 1e-5 of the float64 march."""
    tf = F.Transfer((0.0, 1.0), (0.2, 1.0), (0.0, 1.0), ((1.0, 0.2, 0.1), (0.1, 0.5, 1.0)), "ramp")
    box = F.Box((1.0, 2.0, 0.5), 37.0, (0.3, -0.2, 0.1), (0.7, 0.5, 1.1), 1.0, (1, 0, 0), 0.5, False)
    cam = F.Camera("outside", (0.6, 0.45, 0.5), (0.1, 0.0, 0.0), 0, 1.0, "any", 2.5, 40.0, (0, 0, 1))
    case = F.Case("classified", (6, 7, 5), "ramp", 3, (), box, cam, tf, (0.0, 1.0), None, 3.0,
                  (0.3, 0.6, 0.1), 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        built = F.build(case)
        image = np.array(mi.render(built.scenes[False], spp=1, seed=0), np.float64).reshape(-1, 3)
    o, d = F.sensor_rays(built.scenes[False])
    ref = F.reference(built, o, d)
    assert ref.hit.sum() > 50
    mid = F.midpoint_march(built, o, d, 1.0)
    assert mid.bound.max() < 1e-3 and np.abs(image - mid.L).max() < 1e-5
    assert np.abs(mid.L - ref.L).max() < 1e-3                 # the fine step: h = 1/8 voxel
    errors = []
    for h in (0.08, 0.04, 0.02, 0.01):
        built.step = h
        errors.append(np.abs(F.midpoint_march(built, o, d, 1.0).L - ref.L).max())
    slope = np.polyfit(np.log([0.08, 0.04, 0.02, 0.01]), np.log(errors), 1)[0]
    assert 1.7 < slope < 2.5, errors
