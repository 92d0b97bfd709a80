"""Transfer functions evaluated directly, against float64 formulas written out here:
three-colour exactness and blends, piecewise-linear points, steps and clamping,
matplotlib colour maps, opacity units and correction, XML and Python construction,
editing through ``mi.traverse``, and bad input."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitvol.transfer as transfer
from mitvol.compositing import opacity_correction, step_opacity


def colour_at(tf, u):
    c = tf.eval_colour(mi.Float(np.asarray(u, np.float32)))
    return np.array(c, np.float64).reshape(3, -1).T         # Color3f arrays are (3, n)


def extinction_at(tf, u):
    return np.array(tf.eval_extinction(mi.Float(np.asarray(u, np.float32))), np.float64)


def raises(message):
    """Mitsuba's loader reports a plugin's ValueError as a RuntimeError with its text."""
    return pytest.raises((ValueError, RuntimeError), match=message)


def f32(x):
    return np.asarray(x, np.float32).astype(np.float64)


LOW, MID, HIGH = (0.1, 0.7, 0.35), (0.9, 0.2, 0.55), (0.05, 0.3, 1.7)


# ---------------------------------------------------------------------- three colours


@pytest.mark.parametrize("m", [0.3, 0.5, 0.77])
def test_three_colour_is_exact_at_zero_mid_and_one(m):
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=m)
    c = colour_at(tf, [0.0, m, 1.0])
    # Exactly the float32 colours: no rounding in the blend at its ends
    assert np.array_equal(c[0], f32(LOW))
    assert np.array_equal(c[1], f32(MID))
    assert np.array_equal(c[2], f32(HIGH))


@pytest.mark.parametrize("m", [0.3, 0.5, 0.77])
def test_three_colour_blends_linearly_on_each_side_of_mid(m):
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=m)
    u = np.array([0.25 * m, 0.5 * m, 0.9 * m, m + 0.1 * (1 - m), m + 0.5 * (1 - m), m + 0.8 * (1 - m)])
    lo, mi_, hi = (np.array(x) for x in (LOW, MID, HIGH))
    below = u < m
    w = np.where(below, u / m, (u - m) / (1 - m))[:, None]
    expected = np.where(below[:, None], lo + (mi_ - lo) * w, mi_ + (hi - mi_) * w)
    np.testing.assert_allclose(colour_at(tf, u), expected, rtol=0, atol=2e-7)


def test_three_colour_clamps_outside_unit_interval_and_maps_nan_to_low():
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=0.4)
    c = colour_at(tf, [-3.0, 7.0, np.nan])
    assert np.array_equal(c[0], f32(LOW)) and np.array_equal(c[1], f32(HIGH))
    assert np.array_equal(c[2], f32(LOW))


@pytest.mark.parametrize("m", [0.0, 1.0])
def test_three_colour_degenerate_mid_gives_no_nan_and_keeps_mid_at_mid(m):
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=m)
    u = np.concatenate([np.linspace(0, 1, 1001), [0.0, 1.0, -1.0, 2.0, np.nan]])
    c = colour_at(tf, u)
    assert np.all(np.isfinite(c))
    lo, mi_, hi = (np.array(x) for x in (LOW, MID, HIGH))
    # documented: the mid position has the mid colour, the empty side's colour is unused
    assert np.array_equal(colour_at(tf, [m])[0], f32(MID))
    half = colour_at(tf, [0.5])[0]
    np.testing.assert_allclose(half, (mi_ + hi) / 2 if m == 0.0 else (lo + mi_) / 2, atol=2e-7)


@pytest.mark.parametrize("m", [-0.01, 1.5, math.nan, math.inf])
def test_three_colour_rejects_mid_outside_unit_interval(m):
    with pytest.raises(ValueError, match=r"mid_position = .* expected a value in \[0, 1\]"):
        transfer.ThreeColour(mid_position=m)


@pytest.mark.parametrize("bad", [(-0.1, 0.5, 0.5), (0.2, math.nan, 0.1), (math.inf, 0, 0), (1, 2)])
def test_three_colour_rejects_negative_nan_and_malformed_colours(bad):
    with pytest.raises(ValueError, match=r"expected an RGB colour|expected an RGB colour of three"):
        transfer.ThreeColour(high=bad)


def test_three_colour_edits_through_traverse_and_checks_them():
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=0.5)
    params = mi.traverse(tf)
    assert {"low", "mid", "high", "mid_position", "opacity_positions", "opacity_values",
            "unit_distance"} <= set(params.keys())
    params["mid_position"] = 0.2
    params["mid"] = mi.Color3f(0.0, 1.0, 0.0)
    params.update()
    assert np.array_equal(colour_at(tf, [0.2])[0], [0.0, 1.0, 0.0])

    params["mid_position"] = 1.2
    with pytest.raises(ValueError, match="mid_position = 1.2"):
        params.update()
    params["mid_position"] = 0.5
    params["low"] = mi.Color3f(0.0, -1.0, 0.0)
    with pytest.raises(ValueError, match="low = .* expected an RGB colour"):
        params.update()


# ---------------------------------------------------------------------- piecewise linear


POINTS = [(0.1, (0.0, 0.0, 0.0)), (0.35, (1.0, 0.5, 0.25)), (0.6, (0.2, 0.9, 0.1)), (0.95, (0.0, 0.3, 1.0))]


def test_piecewise_matches_linear_interpolation_with_clamped_ends():
    tf = transfer.Piecewise(colour=POINTS)
    x = np.array([p for p, _ in POINTS])
    rgb = np.array([c for _, c in POINTS])
    u = np.concatenate([[-1.0, 0.0, 0.1], np.linspace(0.0, 1.0, 97), x, [1.0, 3.0]])
    expected = np.stack([np.interp(f32(u), f32(x), rgb[:, k]) for k in range(3)], -1)
    np.testing.assert_allclose(colour_at(tf, u), expected, rtol=0, atol=3e-7)
    assert np.array_equal(colour_at(tf, x), f32(rgb))          # exactly the points


def test_piecewise_shared_position_is_a_right_continuous_step():
    tf = transfer.Piecewise(colour=[(0.0, (0, 0, 0)), (0.5, (1, 0, 0)), (0.5, (0, 0, 1)), (1.0, (0, 1, 0))],
                            opacity=[(0.3, 0.0), (0.3, 2.0), (1.0, 4.0)])
    c = colour_at(tf, [0.25, 0.4999, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(c, [[0.5, 0, 0], [0.9998, 0, 0], [0, 0, 1], [0, 0.5, 0.5], [0, 1, 0]], atol=1e-6)
    # a step at the first point: 0 before it, the right-hand value from it on
    np.testing.assert_allclose(extinction_at(tf, [0.0, 0.2999, 0.3, 0.65, 2.0]), [0, 0, 2, 3, 4], atol=1e-6)


def test_piecewise_single_point_is_constant():
    tf = transfer.Piecewise(colour=[(0.4, (0.2, 0.3, 0.4))], opacity=2.5)
    assert np.array_equal(colour_at(tf, [0.0, 0.4, 1.0]), np.tile(f32([0.2, 0.3, 0.4]), (3, 1)))
    assert np.array_equal(extinction_at(tf, [0.0, 1.0]), [2.5, 2.5])


@pytest.mark.parametrize("colour, message", [
    ("0 0 0 0, 0.6 1 1 1, 0.5 1 0 0", r"not sorted: position 2 = 0.5 < position 1 = 0.6"),
    ("0.5 0 0 0, 0.5 1 1 1, 0.5 1 0 0", r"three points at position 0.5"),
    ("0 0 0 0, nan 1 1 1", r"position 1 = nan .* expected a finite number"),
    ("0 0 0 0, 1 1 1", r'point 1 = "1 1 1" is invalid: expected 4 numbers'),
    ("0 0 0 0, 1 1 x 1", r'point 1 = "1 1 x 1" is invalid'),
    ("0 0 0 0, 1 1 -1 1", r"colour value 1 = \[1.0, -1.0, 1.0\] is invalid"),
    ("0 0 0 0, 1 1 inf 1", r"value 1 = \[1.0, inf, 1.0\] is invalid: expected finite"),
])
def test_piecewise_rejects_bad_points_with_the_point_named(colour, message):
    with raises(message):
        mi.load_dict({"type": "piecewise", "colour": colour})


def test_piecewise_edits_through_traverse_and_checks_them():
    tf = transfer.Piecewise(colour=POINTS)
    params = mi.traverse(tf)
    values = np.array(params["colour_values"]).reshape(-1, 3)
    values[1] = [0.0, 0.0, 2.0]
    params["colour_values"] = mi.Float(values.ravel())
    params.update()
    np.testing.assert_allclose(colour_at(tf, [0.35])[0], [0, 0, 2])

    params["colour_positions"] = mi.Float([0.1, 0.7, 0.6, 0.95])
    with pytest.raises(ValueError, match="not sorted"):
        params.update()
    params["colour_positions"] = mi.Float([0.1, 0.5, 0.95])
    with pytest.raises(ValueError, match="colour_values has 12 entries for 3 colour_positions"):
        params.update()


# ---------------------------------------------------------------------- colour maps


def test_colour_map_reproduces_matplotlibs_entries_linearised():
    import matplotlib

    tf = transfer.ColourMap("viridis")
    lut = matplotlib.colormaps["viridis"](np.arange(256))[:, :3]
    linear = np.where(lut <= 0.04045, lut / 12.92, ((lut + 0.055) / 1.055) ** 2.4)
    u = np.arange(256) / 255.0
    np.testing.assert_allclose(colour_at(tf, u), linear, rtol=0, atol=3e-7)
    # between two entries: their average
    np.testing.assert_allclose(colour_at(tf, [(10.5) / 255.0])[0], (linear[10] + linear[11]) / 2, atol=3e-7)

    raw = transfer.ColourMap("magma_r", samples=5, raw=True)
    expected = matplotlib.colormaps["magma_r"](np.linspace(0, 1, 5))[:, :3]
    np.testing.assert_allclose(colour_at(raw, np.linspace(0, 1, 5)), expected, atol=3e-7)


def test_colour_map_unknown_name_suggests_close_names():
    with pytest.raises(ValueError, match=r'name = "virdis" is not a matplotlib colour map; did you mean .*viridis'):
        transfer.ColourMap("virdis")
    with pytest.raises(ValueError, match=r"samples = 1 is invalid"):
        transfer.ColourMap("gray", samples=1)


# ---------------------------------------------------------------------- opacity


def test_opacity_in_extinction_units_is_piecewise_linear():
    tf = transfer.ThreeColour(opacity=[(0.0, 0.5), (0.4, 3.0), (1.0, 1.0)])
    u = np.linspace(0, 1, 41)
    np.testing.assert_allclose(extinction_at(tf, u), np.interp(f32(u), [0, 0.4, 1], [0.5, 3, 1]), atol=1e-6)
    assert tf.max_extinction(0.0, 1.0) == pytest.approx(3.0)
    assert tf.max_extinction(0.5, 1.0) == pytest.approx(np.interp(0.5, [0, 0.4, 1], [0.5, 3, 1]))


def test_opacity_per_sample_alpha_becomes_extinction_by_opacity_correction():
    dt0 = 0.02
    alphas = [(0.0, 0.0), (0.5, 0.3), (1.0, 1.0)]
    tf = transfer.Piecewise(colour=[(0, (1, 1, 1))], opacity=alphas, opacity_unit="alpha", unit_distance=dt0)
    u = np.array([0.0, 0.25, 0.5, 0.8, 1.0])
    alpha = np.interp(u, [0, 0.5, 1], [0, 0.3, 1])
    σ = extinction_at(tf, u)
    # σ = -ln(1 - α)/Δt₀; α = 1 clamped to 1 - 1e-7 (float32: 1 - 2⁻²³), so finite
    np.testing.assert_allclose(σ[:-1], -np.log1p(-alpha[:-1]) / dt0, rtol=2e-6)
    assert np.isfinite(σ[-1]) and σ[-1] > 15.0 / dt0
    # at Δt = Δt₀ a sample has the given opacity; at another step the corrected one
    for dt in (dt0, 0.005, 0.07):
        a_step = np.array(step_opacity(mi.Float(σ[:-1] * dt)))
        expected = np.array(opacity_correction(mi.Float(alpha[:-1]), dt, dt0))
        np.testing.assert_allclose(a_step, expected, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(a_step, 1 - (1 - alpha[:-1]) ** (dt / dt0), rtol=1e-5, atol=1e-7)
    assert tf.max_extinction(0.0, 0.5) == pytest.approx(-math.log(0.7) / dt0)


@pytest.mark.parametrize("items, message", [
    ({"opacity": "0 0, 1 -2"}, r"opacity value 1 = -2.0 is invalid: expected an extinction >= 0"),
    ({"opacity": "0 0, 1 nan"}, r"opacity value 1 = \[nan\] is invalid: expected finite"),
    ({"opacity": "0 0, 1 1.5", "opacity_unit": "alpha", "unit_distance": 0.1},
     r"opacity value 1 = 1.5 is invalid: expected an opacity in \[0, 1\]"),
    ({"opacity_unit": "alpha"}, r'opacity_unit = "alpha" needs unit_distance'),
    ({"opacity_unit": "alpha", "unit_distance": 0.0}, r"unit_distance = 0.0 is invalid"),
    ({"opacity_unit": "percent"}, r'opacity_unit = "percent" is invalid'),
    ({"opacity": "1 1, 0 0"}, r"opacity positions are not sorted"),
])
def test_opacity_rejects_bad_input(items, message):
    with raises(message):
        mi.load_dict({"type": "threecolour", **items})


def test_opacity_edits_through_traverse():
    tf = transfer.ThreeColour(opacity=[(0, 0), (1, 1)])
    params = mi.traverse(tf)
    params["opacity_values"] = mi.Float([2.0, 6.0])
    params.update()
    np.testing.assert_allclose(extinction_at(tf, [0.0, 0.5, 1.0]), [2, 4, 6])
    assert tf.max_extinction() == pytest.approx(6.0)
    params["opacity_values"] = mi.Float([2.0, -6.0])
    with pytest.raises(ValueError, match="expected an extinction >= 0"):
        params.update()


# ---------------------------------------------------------------------- construction


def test_every_transfer_function_builds_from_xml():
    import matplotlib

    def load(body, kind):
        return mi.load_string(f'<texture version="3.0.0" type="{kind}">{body}</texture>')

    three = load('<rgb name="low" value="0.1, 0.7, 0.35"/><rgb name="mid" value="0.9, 0.2, 0.55"/>'
                 '<rgb name="high" value="0.05, 0.3, 1.7"/><float name="mid_position" value="0.3"/>'
                 '<string name="opacity" value="0 0, 1 4"/>', "threecolour")
    assert np.array_equal(colour_at(three, [0.3])[0], f32(MID))
    np.testing.assert_allclose(extinction_at(three, [0.5]), [2.0])

    piece = load('<string name="colour" value="0 0 0 0, 1 1 0.5 0.25"/>'
                 '<string name="opacity" value="0 0.1, 1 0.9"/><string name="opacity_unit" value="alpha"/>'
                 '<float name="unit_distance" value="0.5"/>', "piecewise")
    np.testing.assert_allclose(colour_at(piece, [0.5])[0], [0.5, 0.25, 0.125], atol=1e-7)
    np.testing.assert_allclose(extinction_at(piece, [0.5]), [-math.log(0.5) / 0.5], rtol=1e-6)

    cmap = load('<string name="name" value="gray"/><integer name="samples" value="3"/>'
                '<boolean name="raw" value="true"/><float name="opacity" value="3"/>', "colourmap")
    gray = matplotlib.colormaps["gray"]([0.0, 0.5])[:, :3]       # 0 and 128/255: sampled, then linear
    np.testing.assert_allclose(colour_at(cmap, [0.25])[0], gray.mean(0), atol=1e-6)
    np.testing.assert_allclose(extinction_at(cmap, [0.1, 0.9]), [3.0, 3.0])


def test_unknown_property_is_reported_by_mitsuba():
    with pytest.raises(RuntimeError, match="mid_positon"):
        mi.load_string('<texture version="3.0.0" type="threecolour"><float name="mid_positon" value="0.3"/></texture>')


def test_transfer_function_is_a_colour_bar_texture():
    tf = transfer.ThreeColour(low=LOW, mid=MID, high=HIGH, mid_position=0.5, opacity=[(0, 1), (1, 3)])
    si = dr.zeros(mi.SurfaceInteraction3f, 3)
    si.uv = mi.Point2f(mi.Float([0.0, 0.5, 1.0]), 0.3)
    assert np.array_equal(np.array(tf.eval(si)).T, f32([LOW, MID, HIGH]))
    np.testing.assert_allclose(np.array(tf.eval_1(si)), [1, 2, 3])


def test_srgb_curve_undone_matches_the_standard():
    # IEC 61966-2-1: linear segment below 0.04045, the 2.4 power above; the two agree at
    # the break (to 1e-7), and mid-grey 0.5 is 0.2140 linear
    from mitvol.transfer.srgb import srgb_to_linear
    np.testing.assert_allclose(srgb_to_linear([0.0, 0.5, 1.0, 128 / 255]), [0.0, 0.21404114, 1.0, 0.21586050],
                               rtol=1e-7)
    below, above = 0.04045 / 12.92, ((0.04045 + 0.055) / 1.055) ** 2.4
    assert abs(below - above) < 1e-7 and abs(float(srgb_to_linear(0.04045)) - below) < 1e-12
    assert np.all(np.diff(srgb_to_linear(np.linspace(0, 1, 1001))) > 0)     # monotone
