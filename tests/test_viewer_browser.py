"""The viewer end to end in headless Chromium (Debian's, driven by Playwright):
the page loads from the printed address (with the session's token) and shows the
image filling its area at the window's size and device-pixel ratio, previews while
dragging and the refined image after, which equals a render of the saved scene; the
mouse orbits, pans and zooms, inputs reach the server's scene, bad input is
explained, reloads keep the state, and replacing a file asks first."""

from __future__ import annotations

import math
import os
import time

import mitsuba as mi
import numpy as np
import pytest
from viewer_tools import api, copy_scenes, decode_png, serve, shown_image, srgb8

from mitvol.viewer.refine import LEVELS

RES = 64
#: The window of most tests: small, so that refined frames stay cheap on a shared machine.
WINDOW = {"width": 640, "height": 420}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return copy_scenes(tmp_path_factory.mktemp("browser"))


@pytest.fixture(scope="module")
def viewer(scenes):
    with serve(scenes, "heterogeneous_box.xml", RES) as v:
        yield v




@pytest.fixture(scope="module")
def browser(chromium):
    context = chromium.new_context(viewport=WINDOW)
    yield context
    context.close()


@pytest.fixture
def page(browser, viewer):
    pg = browser.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(viewer.url)
    wait_idle(pg, 0)
    yield pg
    pg.close()
    assert errors == []


def wait_idle(pg, after: int) -> int:
    """Wait for a full-resolution image newer than request ``after`` and nothing more to
    send; returns the request number shown."""
    pg.wait_for_function(
        """(n) => { const i = document.getElementById('view');
                    return Number(i.dataset.request) > n && i.dataset.preview === '0' && !window.viewerBusy(); }""",
        arg=after, timeout=60000)
    return shown_request(pg)


def shown_request(pg) -> int:
    return int(pg.get_attribute("#view", "data-request"))


def view_size(pg) -> tuple[int, int]:
    """The size the page renders at (its image area in device pixels)."""
    w, h = pg.get_attribute("#frame", "data-view-size").split("x")
    return int(w), int(h)


def use_view_size(pg):
    """Save at the view's size (the button): the saved image is then the whole view."""
    n = shown_request(pg)
    pg.click("#size-view")
    wait_idle(pg, n)
    assert page_state(pg)["render"]["width"] == view_size(pg)[0]


def page_state(pg) -> dict:
    return pg.evaluate("window.viewerState()")


def server_values(viewer) -> dict:
    return api(viewer, "api/values").json()["values"]


def drag(pg, dx, dy, shift=False, steps=8):
    box = pg.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    pg.mouse.move(x, y)
    if shift:
        pg.keyboard.down("Shift")
    pg.mouse.down()
    for i in range(1, steps + 1):
        pg.mouse.move(x + dx * i / steps, y + dy * i / steps)
        time.sleep(0.03)        # let previews go out while the button is down
    pg.mouse.up()
    if shift:
        pg.keyboard.up("Shift")


def distance(a, b):
    return math.dist(a, b)


# ---------------------------------------------------------------------- the page

def test_page_shows_the_image_frame_time_and_size(page):
    status = page.inner_text("#status")
    w, h = view_size(page)
    assert f"{w}×{h}" in status and "render" in status and " ms" in status
    img = shown_image(page)
    assert img.shape == (h, w, 3) and img.std() > 1.0
    assert page.inner_text("#scene") == "heterogeneous_box.xml"
    assert page.inner_text("#mark") == "refined"


def renders_seen(pg):
    """(preview, level, size) of each image response from here on."""
    seen = []
    pg.on("response", lambda r: r.url.endswith("/api/render") and r.status == 200
          and seen.append((r.headers["x-preview"], int(r.headers["x-level"]), r.headers["x-image-size"])))
    return seen


def test_drag_orbits_the_camera_with_previews_while_dragging(page, viewer):
    before_img = shown_image(page)
    cam0 = page.evaluate("window.viewerState().camera")
    seen = renders_seen(page)
    marks = []
    page.expose_function("markSeen", lambda text: marks.append(text))
    page.evaluate("""() => new MutationObserver(() => window.markSeen(document.getElementById('mark').textContent))
                     .observe(document.getElementById('mark'), {childList: true, characterData: true, subtree: true})""")
    n = shown_request(page)
    drag(page, 60, 20)
    wait_idle(page, n)
    values = server_values(viewer)
    origin = values["sensor"]["origin"]
    assert distance(origin, cam0["origin"]) > 0.3                 # the camera moved ...
    assert distance(origin, cam0["target"]) == pytest.approx(distance(cam0["origin"], cam0["target"]), rel=1e-4)
    w, h = view_size(page)
    assert values["sensor"]["film_size"] == [w, h]                # ... and ends refined, at the view's size
    previews = [s for s in seen if s[0] == "1"]
    assert previews and all(level >= 1 for _, level, _ in previews)          # previews while dragging
    assert all(int(size.split("x")[0]) <= w for _, _, size in previews)
    assert seen[-1] == ("0", 0, f"{w}x{h}")
    assert "preview" in marks and marks[-1] == "refined"           # the mark says which
    after = shown_image(page)
    assert after.shape == before_img.shape and not np.array_equal(after, before_img)   # the image follows


def test_orbit_directions_are_as_on_a_turntable(page):
    cam0 = page.evaluate("window.viewerState().camera")
    n = shown_request(page)
    drag(page, 30, 0)                     # right: the camera goes left round the object
    wait_idle(page, n)
    cam = page.evaluate("window.viewerState().camera")
    assert cam["origin"][2] == pytest.approx(cam0["origin"][2], abs=1e-6)   # level: about the up axis
    f = np.subtract(cam0["target"], cam0["origin"])
    right = np.cross(f, cam0["up"])
    assert np.dot(np.subtract(cam["origin"], cam0["origin"]), right) < 0
    n = shown_request(page)
    drag(page, 0, 30)                     # down: seen more from above
    wait_idle(page, n)
    assert page.evaluate("window.viewerState().camera")["origin"][2] > cam["origin"][2]


def test_shift_drag_pans_wheel_zooms_reset_restores(page, viewer):
    cam0 = page.evaluate("window.viewerState().camera")
    n = shown_request(page)
    drag(page, 30, 0, shift=True)
    n = wait_idle(page, n)
    cam = page.evaluate("window.viewerState().camera")
    moved = np.subtract(cam["target"], cam0["target"])
    assert np.linalg.norm(moved) > 0.05
    np.testing.assert_allclose(np.subtract(cam["origin"], cam0["origin"]), moved, atol=1e-9)  # a translation
    page.mouse.move(*center(page))
    page.mouse.wheel(0, -300)             # towards the target
    n = wait_idle(page, n)
    cam2 = page.evaluate("window.viewerState().camera")
    assert distance(cam2["origin"], cam2["target"]) < 0.9 * distance(cam["origin"], cam["target"])
    page.click("#reset-camera")
    wait_idle(page, n)
    default = api(viewer, "api/state").json()["default"]["camera"]
    assert server_values(viewer)["sensor"]["origin"] == pytest.approx(default["origin"], abs=1e-6)


def center(pg):
    box = pg.locator("#frame").bounding_box()
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def test_rendering_inputs_reach_the_scene(page, viewer, scenes):
    n = shown_request(page)
    page.uncheck("#jitter")
    n = wait_idle(page, n)
    assert server_values(viewer)["integrator"]["jitter"] is False
    page.fill("#step", "0.03")
    page.press("#step", "Enter")
    n = wait_idle(page, n)
    assert server_values(viewer)["integrator"]["step_size"] == pytest.approx(0.03)
    # The saved image's size: the view stays its own size and shows that frame dashed.
    page.fill("#width", "48")
    page.press("#width", "Enter")
    n = wait_idle(page, n)
    w, h = view_size(page)
    assert shown_image(page).shape == (h, w, 3)
    assert page.is_visible("#save-frame")
    frame = page.locator("#save-frame").bounding_box()
    area = page.locator("#frame").bounding_box()
    assert frame["width"] / frame["height"] == pytest.approx(48 / RES, rel=0.02)
    assert frame["width"] <= area["width"] + 0.5 and frame["height"] <= area["height"] + 0.5
    page.fill("#save-name", "small")
    page.click("[data-save='.png']")
    page.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
    assert "saved small.png (beside the scene) at 48×64" == page.inner_text("#save-result")
    assert list(mi.Bitmap(os.path.join(scenes, "small.png")).size()) == [48, RES]
    page.click("#size-scene")
    wait_idle(page, n)
    assert page_state(page)["render"]["width"] == RES and page.is_hidden("#save-frame") is (w * RES == h * RES)


def test_bad_input_is_explained_and_reverted(page, viewer):
    before = api(viewer, "api/state").json()["state"]
    page.fill("#width", "99999")
    page.press("#width", "Enter")
    page.wait_for_selector("#error:not([hidden])")
    assert "render.width = 99999 is invalid: expected an integer in [8, 2048]" in page.inner_text("#error")
    assert page.input_value("#width") == str(before["render"]["width"])
    assert api(viewer, "api/state").json()["state"] == before
    n = shown_request(page)
    page.fill("#width", str(before["render"]["width"] + 8))
    page.press("#width", "Enter")
    n = wait_idle(page, n)
    assert page.is_hidden("#error")
    page.click("#size-scene")
    wait_idle(page, n)


def test_a_reload_keeps_what_was_set(page, viewer):
    n = shown_request(page)
    drag(page, -25, 10)
    wait_idle(page, n)
    cam = page.evaluate("window.viewerState().camera")
    page.reload()
    wait_idle(page, 0)
    assert page.evaluate("window.viewerState().camera") == cam


def test_saved_scene_renders_the_displayed_image(page, viewer, scenes):
    use_view_size(page)
    n = shown_request(page)
    drag(page, 20, -10)
    wait_idle(page, n)
    shown = shown_image(page)
    page.fill("#save-name", "from-browser")
    page.click("[data-save='.xml']")
    page.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
    assert "from-browser.xml" in page.inner_text("#save-result")
    scene = mi.load_file(os.path.join(scenes, "from-browser.xml"))
    np.testing.assert_array_equal(srgb8(mi.render(scene)), shown)
    page.click("[data-save='.png']")
    page.wait_for_function("document.getElementById('save-result').textContent.includes('from-browser.png')")
    np.testing.assert_array_equal(np.array(mi.Bitmap(os.path.join(scenes, "from-browser.png"))), shown)


def save_result(pg, button, answer):
    """Click a save button, answer the page's question (if it asks), return the
    question and the line the page shows after."""
    asked = []

    def on_dialog(dialog):
        asked.append(dialog.message)
        dialog.accept() if answer else dialog.dismiss()

    pg.on("dialog", on_dialog)
    pg.evaluate("document.getElementById('save-result').textContent = ''")
    pg.click(button)
    pg.wait_for_function("""() => { const t = document.getElementById('save-result').textContent;
                                    return t.startsWith('saved') || t.startsWith('not saved'); }""")
    pg.remove_listener("dialog", on_dialog)
    return asked, pg.inner_text("#save-result")


def test_replacing_a_file_asks_first(page, scenes):
    use_view_size(page)
    other = os.path.join(scenes, "marschner_lobb.xml")        # another scene beside this one
    before = open(other, "rb").read()
    page.fill("#save-name", "marschner_lobb")
    asked, result = save_result(page, "[data-save='.xml']", answer=False)
    assert asked == ["marschner_lobb.xml exists beside the scene. Replace it?"]
    assert result == "not saved: marschner_lobb.xml exists"
    assert open(other, "rb").read() == before
    page.fill("#save-name", "asked-first")
    asked, result = save_result(page, "[data-save='.png']", answer=False)
    assert asked == [] and result.startswith("saved asked-first.png")      # a new name: no question
    path = os.path.join(scenes, "asked-first.png")
    os.utime(path, (0, 0))
    asked, result = save_result(page, "[data-save='.png']", answer=True)
    assert asked == ["asked-first.png exists beside the scene. Replace it?"]
    assert result.startswith("saved asked-first.png")
    assert os.stat(path).st_mtime > 0                                       # replaced
    np.testing.assert_array_equal(np.array(mi.Bitmap(path)), shown_image(page))


def test_the_page_without_the_token_explains_and_drives_nothing(browser, viewer):
    pg = browser.new_page()
    try:
        renders = viewer.service.stats["renders"]
        pg.goto(viewer.base_url)                         # the address without ?token=
        pg.wait_for_selector("#error:not([hidden])")
        assert pg.inner_text("#error").startswith("token is missing: expected the token of this session")
        pg.goto(viewer.base_url + "?token=wrong")
        pg.wait_for_selector("#error:not([hidden])")
        assert pg.inner_text("#error").startswith("token is wrong")
        assert viewer.service.stats["renders"] == renders
        assert pg.get_attribute("#view", "src") is None
    finally:
        pg.close()



# ---------------------------------------------------------------------- the transfer function

@pytest.fixture(scope="module")
def classified(scenes):
    with serve(scenes, "marschner_lobb.xml", RES, state_path=False) as v:
        yield v


@pytest.fixture
def cpage(browser, classified):
    pg = browser.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(classified.url)
    wait_idle(pg, 0)
    yield pg
    pg.close()
    assert errors == []


def compiled_kernels(pg):
    """Kernels the server compiled per render response, collected from here on."""
    counts = []
    pg.on("response", lambda r: r.url.endswith("/api/render") and r.status == 200
          and counts.append(int(r.headers["x-kernels-compiled"])))
    return counts


def drag_slider(pg, selector, fraction):
    """Drag a range input's thumb with the mouse to ``fraction`` of its track."""
    box = pg.locator(selector).bounding_box()
    value = float(pg.input_value(selector))
    lo, hi = float(pg.get_attribute(selector, "min")), float(pg.get_attribute(selector, "max"))
    y = box["y"] + box["height"] / 2
    thumb = 8                                  # Chromium's thumb: the track is inset by half its width
    x0 = box["x"] + thumb + (box["width"] - 2 * thumb) * (value - lo) / (hi - lo)
    x1 = box["x"] + thumb + (box["width"] - 2 * thumb) * fraction
    pg.mouse.move(x0, y)
    pg.mouse.down()
    for i in range(1, 7):
        pg.mouse.move(x0 + (x1 - x0) * i / 6, y)
        time.sleep(0.03)
    pg.mouse.up()


def warm_levels(viewer, pg):
    """Every refinement level rendered once at the page's view size: each compiles its
    kernels once, and which an interactive frame gets depends on the measured speed."""
    w, h = view_size(pg)
    for level in range(len(LEVELS)):
        assert api(viewer, "api/render", "POST", {"view": {"width": w, "height": h}, "level": level}).status == 200


def test_mid_slider_and_colour_change_the_image_and_the_server_transfer(cpage, classified):
    warm_levels(classified, cpage)
    compiled = compiled_kernels(cpage)
    before = shown_image(cpage)
    assert cpage.is_visible("#transfer") and cpage.is_visible("#tf-bar")
    n = shown_request(cpage)
    # The scene's opacity lies about u = 0.5: with the mid colour above it, the low colour shows.
    drag_slider(cpage, "#tf-mid-position", 0.8)
    n = wait_idle(cpage, n)
    mid = cpage.evaluate("window.viewerState().transfer.mid_position")
    assert 0.7 < mid < 0.9
    assert cpage.inner_text("#tf-mid-position-value") == f"{mid:.3f}"
    tf = server_values(classified)["transfer"]
    assert tf["mid_position"] == pytest.approx(mid, abs=1e-6)
    after_mid = shown_image(cpage)
    assert not np.array_equal(after_mid, before)

    cpage.fill("#tf-low", "#336699")          # a colour picker's value: sRGB
    wait_idle(cpage, n)
    tf = server_values(classified)["transfer"]
    srgb = np.array([0x33, 0x66, 0x99]) / 255
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    assert tf["low"] == pytest.approx(linear.tolist(), abs=1e-6)
    assert not np.array_equal(shown_image(cpage), after_mid)
    assert compiled and all(c == 0 for c in compiled), compiled   # no kernel for a transfer change
    # The colour bar shows the new low colour at its left end.
    left = cpage.evaluate("Array.from(document.getElementById('tf-bar').getContext('2d').getImageData(13, 10, 1, 1).data)")
    assert left[:3] == pytest.approx([0x33, 0x66, 0x99], abs=2)


def test_dragging_an_opacity_point_and_the_scale(cpage, classified):
    before = shown_image(cpage)
    pts = cpage.evaluate("window.viewerState().transfer.opacity")
    peak = max(range(len(pts)), key=lambda i: pts[i][1])
    c = cpage.locator("#tf-plot")
    box = c.bounding_box()
    size = cpage.evaluate("[document.getElementById('tf-plot').width, document.getElementById('tf-plot').height]")
    y_max = 1.25 * pts[peak][1]
    pad = 12
    cx = box["x"] + (pad + pts[peak][0] * (size[0] - 2 * pad)) * box["width"] / size[0]
    cy = box["y"] + (size[1] - pad - pts[peak][1] / y_max * (size[1] - 2 * pad)) * box["height"] / size[1]
    n = shown_request(cpage)
    cpage.mouse.move(cx, cy)
    cpage.mouse.down()
    for i in range(1, 6):
        cpage.mouse.move(cx, cy + 8 * i)       # down: less opaque
        time.sleep(0.03)
    cpage.mouse.up()
    n = wait_idle(cpage, n)
    new = cpage.evaluate("window.viewerState().transfer.opacity")
    assert len(new) == len(pts) and new[peak][1] < 0.9 * pts[peak][1]
    assert new[peak][0] == pytest.approx(pts[peak][0], abs=0.02)
    tf = server_values(classified)["transfer"]
    assert tf["opacity_values"][peak] == pytest.approx(new[peak][1], rel=1e-5)
    assert not np.array_equal(shown_image(cpage), before)
    cpage.fill("#tf-scale-number", "12.5")
    cpage.press("#tf-scale-number", "Enter")
    wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["scale"] == 12.5


def test_transfer_function_is_saved_with_the_scene(cpage, classified, scenes):
    use_view_size(cpage)
    n = shown_request(cpage)
    cpage.fill("#tf-high", "#10e040")
    n = wait_idle(cpage, n)
    drag_slider(cpage, "#tf-mid-position", 0.3)
    wait_idle(cpage, n)
    shown = shown_image(cpage)
    cpage.fill("#save-name", "ml-browser")
    cpage.click("[data-save='.xml']")
    cpage.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
    scene = mi.load_file(os.path.join(scenes, "ml-browser.xml"))
    np.testing.assert_array_equal(srgb8(mi.render(scene)), shown)


def test_classification_order_switch(cpage, classified):
    before = shown_image(cpage)
    n = shown_request(cpage)
    cpage.select_option("#tf-classification", "pre")
    n = wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["classification"] == "pre"
    assert not np.array_equal(shown_image(cpage), before)
    cpage.reload()                                       # the switch is part of the state
    wait_idle(cpage, 0)
    assert cpage.input_value("#tf-classification") == "pre"
    n = shown_request(cpage)
    cpage.select_option("#tf-classification", "post")
    wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["classification"] == "post"
    np.testing.assert_array_equal(shown_image(cpage), before)


def test_shading_checkbox(cpage, classified):
    before = shown_image(cpage)
    n = shown_request(cpage)
    cpage.check("#tf-shading")
    n = wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["shading"] is True
    assert not np.array_equal(shown_image(cpage), before)
    cpage.uncheck("#tf-shading")
    wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["shading"] is False
    np.testing.assert_array_equal(shown_image(cpage), before)


def test_mode_crop_and_plane_controls_change_the_image_and_the_state(cpage, classified, scenes):
    before = shown_image(cpage)
    n = shown_request(cpage)
    assert cpage.is_hidden("#mode-window")                     # composite: no window
    cpage.select_option("#mode", "mip")
    n = wait_idle(cpage, n)
    assert cpage.evaluate("window.viewerState().mode.name") == "mip"
    assert server_values(classified)["modes"]["mode"] == "mip"
    assert cpage.is_visible("#mode-window") and cpage.is_hidden("#mode-iso")
    mip = shown_image(cpage)
    assert not np.array_equal(mip, before)
    cpage.fill("#crop-max-x", "0.5")                           # typed: the refined frame follows
    cpage.press("#crop-max-x", "Enter")
    n = wait_idle(cpage, n)
    assert cpage.evaluate("window.viewerState().clip.crop_max") == [0.5, 1, 1]
    assert server_values(classified)["modes"]["crop_max"] == [0.5, 1.0, 1.0]
    cropped = shown_image(cpage)
    assert not np.array_equal(cropped, mip)
    # min >= max is refused by name, and the page goes back to what the server accepted
    cpage.fill("#crop-min-x", "0.7")
    cpage.press("#crop-min-x", "Enter")
    cpage.wait_for_selector("#error:not([hidden])")
    assert "clip.crop_min = [0.7, 0.0, 0.0] is invalid: expected clip.crop_min < clip.crop_max" \
        in cpage.text_content("#error")
    assert cpage.input_value("#crop-min-x") == "0"
    assert cpage.evaluate("window.viewerState().clip.crop_min") == [0, 0, 0]
    cpage.check("#plane")
    n = wait_idle(cpage, n)
    assert server_values(classified)["modes"]["plane_normal"] == [1.0, 0.0, 0.0]
    assert not np.array_equal(shown_image(cpage), cropped)
    cpage.click("#plane-flip")
    n = wait_idle(cpage, n)
    assert server_values(classified)["modes"]["plane_normal"] == [-1.0, 0.0, 0.0]
    cpage.click("#size-view")                                   # the view is the saved image
    n = wait_idle(cpage, n)
    shown = shown_image(cpage)
    cpage.fill("#save-name", "ml-cut")
    cpage.click("[data-save='.xml']")
    cpage.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
    saved = mi.render(mi.load_file(os.path.join(scenes, "ml-cut.xml")))
    np.testing.assert_array_equal(srgb8(saved), shown)
    cpage.uncheck("#plane")                                     # back as it was, for the other tests
    cpage.click("#crop-reset")
    cpage.select_option("#mode", "composite")
    cpage.click("#size-scene")
    wait_idle(cpage, n)
    np.testing.assert_array_equal(shown_image(cpage), before)


def test_presets_menu_sets_the_function_and_goes_back(cpage, classified):
    before = shown_image(cpage)
    n = shown_request(cpage)
    options = cpage.eval_on_selector_all("#preset option", "os => os.map(o => o.value)")
    assert options == ["", "ct-window", "mr-default", "mr-t1-brain"]      # 0-255 data: no CT preset in HU
    cpage.select_option("#preset", "mr-default")
    n = wait_idle(cpage, n)
    t = cpage.evaluate("window.viewerState().transfer")
    assert t["preset"] == "mr-default" and t["kind"] == "piecewise" and t["shading"] is True
    server = server_values(classified)["transfer"]
    assert server["kind"] == "piecewise" and server["shading"] is True
    assert server["opacity_positions"] == [p[0] for p in t["opacity"]]
    assert not np.array_equal(shown_image(cpage), before)
    assert cpage.is_hidden("#tf-mid-position")                  # the editor is a piecewise function's
    preset = shown_image(cpage)
    cpage.select_option("#preset", "")                         # the scene's own function, as the file has it
    wait_idle(cpage, n)
    state = cpage.evaluate("window.viewerState()")
    assert state["transfer"] == api(classified, "api/state").json()["default"]["transfer"]
    assert cpage.is_visible("#tf-mid-position")
    shown = shown_image(cpage)
    assert not np.array_equal(shown, preset)
    w, h = view_size(cpage)
    again = api(classified, "api/render", "POST", {"state": state, "view": {"width": w, "height": h}})
    np.testing.assert_array_equal(shown, decode_png(again.body))


# ---------------------------------------------------------------------- the view fills the window

@pytest.mark.parametrize("window,ratio", [((760, 460), 1), ((560, 400), 2)], ids=["760x460", "560x400@2x"])
def test_the_refined_image_fills_the_view_and_is_the_saved_scene(chromium, classified, scenes, window, ratio):
    context = chromium.new_context(viewport={"width": window[0], "height": window[1]}, device_scale_factor=ratio)
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        pg.goto(classified.url)
        n = wait_idle(pg, 0)
        # The image takes its whole area, and is rendered at that area's size in device pixels.
        area, img = pg.locator("#frame").bounding_box(), pg.locator("#view").bounding_box()
        assert img == area
        panel = pg.locator("#panel").bounding_box()
        assert area["width"] >= window[0] - panel["width"] - 60 and area["height"] >= window[1] - 80
        w, h = view_size(pg)
        assert abs(w - area["width"] * ratio) <= 1 and abs(h - area["height"] * ratio) <= 1
        assert shown_image(pg).shape == (h, w, 3)
        # Save at the view's size, with jitter off and 2 or 3 samples per pixel.
        if pg.is_checked("#jitter"):
            pg.uncheck("#jitter")
            n = wait_idle(pg, n)
        spp = 3 if page_state(pg)["render"]["spp"] == 2 else 2      # a change, whatever the test before left
        pg.fill("#spp", str(spp))
        pg.press("#spp", "Enter")
        n = wait_idle(pg, n)
        use_view_size(pg)
        # The wheel has no end: the refined frame comes once the view has been idle.
        seen = renders_seen(pg)
        n = shown_request(pg)
        x, y = area["x"] + area["width"] / 2, area["y"] + area["height"] / 2
        pg.mouse.move(x, y)
        for _ in range(3):
            pg.mouse.wheel(0, -120)
            time.sleep(0.03)
        wait_idle(pg, n)
        assert seen[0][0] == "1" and seen[-1] == ("0", 0, f"{w}x{h}")
        assert pg.inner_text("#mark") == "refined"
        shown = shown_image(pg)
        assert shown.shape == (h, w, 3)
        name = f"fill-{window[0]}x{ratio}"
        pg.fill("#save-name", name)
        pg.click("[data-save='.xml']")
        pg.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
        scene = mi.load_file(os.path.join(scenes, name + ".xml"))
        assert scene.sensors()[0].sampler().sample_count() == spp
        np.testing.assert_array_equal(srgb8(mi.render(scene)), shown)
    finally:
        context.close()
    assert errors == []


# ---------------------------------------------------------------------- the editor: histogram, points, keys

PAD = 12            # transfer.js: the plot's and the bar's inset, canvas pixels
BAR_H = 24          # transfer.js: the colour bar's height; the colour points' markers are under it


def on_canvas(pg, selector, cx, cy):
    """The page position of canvas pixel (cx, cy) of ``selector`` (scrolled into the panel's view)."""
    pg.locator(selector).scroll_into_view_if_needed()
    box = pg.locator(selector).bounding_box()
    w, h = pg.evaluate(f"[document.querySelector('{selector}').width, document.querySelector('{selector}').height]")
    return box["x"] + cx * box["width"] / w, box["y"] + cy * box["height"] / h


def canvas_x(pg, selector, u):
    w = pg.evaluate(f"document.querySelector('{selector}').width")
    return PAD + u * (w - 2 * PAD)


def pixel(pg, selector, x, y):
    return pg.evaluate(f"Array.from(document.querySelector('{selector}').getContext('2d')"
                       f".getImageData({x}, {y}, 1, 1).data.slice(0, 3))")


def bar_top(pg, x):
    """The top row of the histogram's bar in canvas column ``x`` (its colour #3d4150)."""
    return pg.evaluate("""(x) => { const c = document.getElementById('tf-plot');
        const d = c.getContext('2d').getImageData(x, 0, 1, c.height).data;
        for (let y = 0; y < c.height; y++) { const i = 4 * y;
            if (d[i] === 0x3d && d[i + 1] === 0x41 && d[i + 2] === 0x50) return y; }
        return -1; }""", x)


def test_histogram_is_log_by_default_switchable_and_marks_the_percentiles(cpage, classified):
    info = api(classified, "api/state").json()["transfer"]
    counts = info["histogram"]
    assert cpage.is_checked("#tf-log")
    assert cpage.get_attribute("#tf-plot", "data-scale") == "log"
    h = cpage.evaluate("document.getElementById('tf-plot').height")
    span = h - 2 * PAD
    # A bin away from the opacity ramp (its points lie about u = 0.5), and smaller than the largest.
    k = min(range(10, 40), key=lambda i: counts[i])
    x = int(PAD + (k + 0.5) * (cpage.evaluate("document.getElementById('tf-plot').width") - 2 * PAD) / len(counts))
    log_top = h - PAD - math.log1p(counts[k]) / max(math.log1p(n) for n in counts) * span
    assert abs(bar_top(cpage, x) - log_top) <= 1.5
    cpage.uncheck("#tf-log")
    assert cpage.get_attribute("#tf-plot", "data-scale") == "linear"
    linear_top = h - PAD - counts[k] / max(counts) * span
    assert abs(bar_top(cpage, x) - linear_top) <= 1.5 and linear_top > log_top + 5     # lower on a linear scale
    cpage.check("#tf-log")
    # Each percentile: a dashed line at its intensity, from the top of the plot.
    for q, u in info["percentiles"].items():
        px = round(canvas_x(cpage, "#tf-plot", u))
        assert pixel(cpage, "#tf-plot", px, PAD + 2) == pytest.approx([0xc9, 0xa2, 0x27], abs=40), q
    assert "percentiles 1, 5, 50, 95, 99" in cpage.inner_text("#tf-axis")


def test_three_colour_points_are_shown_selected_moved_and_recoloured(cpage, classified):
    tf = cpage.evaluate("window.viewerState().transfer")
    marker_y = BAR_H + 9
    for u, name in ((0.0, "low"), (tf["mid_position"], "mid"), (1.0, "high")):   # a marker under each colour
        got = pixel(cpage, "#tf-bar", round(canvas_x(cpage, "#tf-bar", u)), marker_y)
        want = cpage.evaluate(f"document.getElementById('tf-{name}').value")
        assert got == pytest.approx([int(want[i:i + 2], 16) for i in (1, 3, 5)], abs=3), name
    n = shown_request(cpage)
    x, y = on_canvas(cpage, "#tf-bar", canvas_x(cpage, "#tf-bar", tf["mid_position"]), marker_y)
    cpage.mouse.move(x, y)
    cpage.mouse.down()
    x1, _ = on_canvas(cpage, "#tf-bar", canvas_x(cpage, "#tf-bar", 0.3), marker_y)
    for i in range(1, 6):
        cpage.mouse.move(x + (x1 - x) * i / 5, y)
        time.sleep(0.03)
    cpage.mouse.up()
    n = wait_idle(cpage, n)
    assert cpage.get_attribute("#mitvol", "data-selected") == "colour:1"
    mid = server_values(classified)["transfer"]["mid_position"]
    assert mid == pytest.approx(0.3, abs=0.01)
    assert float(cpage.input_value("#tf-mid-position")) == pytest.approx(mid, abs=1e-3)
    # Select the low colour's marker and recolour it with the point's picker.
    cpage.mouse.click(*on_canvas(cpage, "#tf-bar", canvas_x(cpage, "#tf-bar", 0.0), marker_y))
    assert cpage.get_attribute("#mitvol", "data-selected") == "colour:0"
    assert cpage.is_visible("#tf-point-colour")
    assert cpage.input_value("#tf-point-colour") == cpage.input_value("#tf-low")
    cpage.fill("#tf-point-colour", "#22aa44")
    wait_idle(cpage, n)
    srgb = np.array([0x22, 0xaa, 0x44]) / 255
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    assert server_values(classified)["transfer"]["low"] == pytest.approx(linear.tolist(), abs=1e-6)
    assert cpage.input_value("#tf-low") == "#22aa44"


def test_opacity_points_are_added_and_deleted_by_double_click_and_keys(cpage, classified):
    pts = cpage.evaluate("window.viewerState().transfer.opacity")
    n = shown_request(cpage)
    h = cpage.evaluate("document.getElementById('tf-plot').height")
    cpage.mouse.dblclick(*on_canvas(cpage, "#tf-plot", canvas_x(cpage, "#tf-plot", 0.2), h / 2))   # an empty spot
    n = wait_idle(cpage, n)
    added = server_values(classified)["transfer"]["opacity_positions"]
    assert len(added) == len(pts) + 1 and any(abs(u - 0.2) < 0.01 for u in added)
    k = next(i for i, u in enumerate(added) if abs(u - 0.2) < 0.01)
    assert cpage.get_attribute("#mitvol", "data-selected") == f"opacity:{k}"
    cpage.keyboard.press("Delete")                          # the selected point
    n = wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["opacity_positions"] == pytest.approx([p[0] for p in pts])
    # Select the peak and add one beside it with "+", then remove it by double-click.
    peak = max(range(len(pts)), key=lambda i: pts[i][1])
    y_max = 1.25 * pts[peak][1]
    cpage.mouse.click(*on_canvas(cpage, "#tf-plot", canvas_x(cpage, "#tf-plot", pts[peak][0]),
                                 h - PAD - pts[peak][1] / y_max * (h - 2 * PAD)))
    assert cpage.get_attribute("#mitvol", "data-selected") == f"opacity:{peak}"
    cpage.keyboard.press("+")
    n = wait_idle(cpage, n)
    now = server_values(classified)["transfer"]["opacity_positions"]
    middle = (pts[peak][0] + pts[peak + 1][0]) / 2
    assert len(now) == len(pts) + 1 and now[peak + 1] == pytest.approx(middle, abs=1e-6)
    value = cpage.evaluate("window.viewerState().transfer.opacity")[peak + 1][1]
    cpage.mouse.dblclick(*on_canvas(cpage, "#tf-plot", canvas_x(cpage, "#tf-plot", middle),
                                    h - PAD - value / y_max * (h - 2 * PAD)))
    wait_idle(cpage, n)
    assert server_values(classified)["transfer"]["opacity_positions"] == pytest.approx([p[0] for p in pts])


@pytest.fixture(scope="module")
def pw_viewer(scenes):
    with serve(scenes, "tf_piecewise.xml", RES, state_path=False) as v:
        yield v


def test_piecewise_colour_points_are_added_deleted_and_saved(browser, pw_viewer, scenes):
    pg = browser.new_page()
    try:
        pg.goto(pw_viewer.url)
        n = wait_idle(pg, 0)
        colour = pg.evaluate("window.viewerState().transfer.colour")
        marker_y = BAR_H + 9
        # A double-click under the bar between two points adds one there, coloured as the bar is.
        u_new = 0.62
        bar_colour = pixel(pg, "#tf-bar", round(canvas_x(pg, "#tf-bar", u_new)), 10)
        pg.mouse.dblclick(*on_canvas(pg, "#tf-bar", canvas_x(pg, "#tf-bar", u_new), marker_y))
        n = wait_idle(pg, n)
        now = server_values(pw_viewer)["transfer"]["colour"]
        assert len(now) == len(colour) + 1
        k = next(i for i, p in enumerate(now) if abs(p[0] - u_new) < 0.01)
        assert pg.get_attribute("#mitvol", "data-selected") == f"colour:{k}"
        picked = pg.input_value("#tf-point-colour")
        assert [int(picked[i:i + 2], 16) for i in (1, 3, 5)] == pytest.approx(bar_colour, abs=2)
        pg.fill("#tf-point-colour", "#2040ff")
        n = wait_idle(pg, n)
        assert server_values(pw_viewer)["transfer"]["colour"][k][1:] == pytest.approx(
            [((c / 255 + 0.055) / 1.055) ** 2.4 if c / 255 > 0.04045 else c / 255 / 12.92 for c in (0x20, 0x40, 0xff)],
            abs=1e-6)
        use_view_size(pg)
        shown = shown_image(pg)
        pg.fill("#save-name", "pw-browser")
        pg.click("[data-save='.xml']")
        pg.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
        np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "pw-browser.xml")))), shown)
        # Backspace removes the selected point; a double-click on a marker removes that one.
        n = shown_request(pg)
        pg.mouse.click(*on_canvas(pg, "#tf-bar", canvas_x(pg, "#tf-bar", now[k][0]), marker_y))
        pg.keyboard.press("Backspace")
        n = wait_idle(pg, n)
        assert [p[0] for p in server_values(pw_viewer)["transfer"]["colour"]] == pytest.approx([p[0] for p in colour])
        pg.mouse.dblclick(*on_canvas(pg, "#tf-bar", canvas_x(pg, "#tf-bar", colour[1][0]), marker_y))
        wait_idle(pg, n)
        assert len(server_values(pw_viewer)["transfer"]["colour"]) == len(colour) - 1
    finally:
        pg.close()


def test_keyboard_shortcuts_reset_the_view_and_save(page, viewer, scenes):
    n = shown_request(page)
    drag(page, 40, 15)
    n = wait_idle(page, n)
    default = api(viewer, "api/state").json()["default"]["camera"]
    assert server_values(viewer)["sensor"]["origin"] != pytest.approx(default["origin"], abs=1e-3)
    page.keyboard.press("r")                 # the drag gave the viewer the focus
    n = wait_idle(page, n)
    assert server_values(viewer)["sensor"]["origin"] == pytest.approx(default["origin"], abs=1e-6)
    page.fill("#save-name", "by-key")
    page.click("#frame")                     # back to the viewer: in the text field "s" is a letter
    page.keyboard.press("s")
    page.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
    assert page.inner_text("#save-result").startswith("saved by-key.png")
    assert os.path.exists(os.path.join(scenes, "by-key.png"))
    page.focus("#save-name")
    page.keyboard.press("r")                 # typing: not a shortcut
    assert page.input_value("#save-name") == "by-keyr"


def test_the_tolerance_field_reaches_the_scene(browser, scenes, page):
    """A scene whose raymarch has a tolerance shows a tolerance field instead of the
    step and jitter; what is typed reaches the scene, a tolerance the scene cannot meet
    is explained and reverted. The switch turns it off (the step and jitter back) and
    on again; a scene without one shows the switch, off."""
    assert page.is_hidden("#tolerance") and page.is_visible("#step")
    assert page.is_visible("#tolerance-on") and not page.is_checked("#tolerance-on")
    text = open(os.path.join(scenes, "ct_like.xml")).read()
    with open(os.path.join(scenes, "tolerance_page.xml"), "w") as f:
        f.write(text.replace('<boolean name="jitter" value="false"/>', '<float name="tolerance" value="0.01"/>'))
    with serve(scenes, "tolerance_page.xml", 32, state_path=False) as v:
        pg = browser.new_page()
        errors = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        try:
            pg.goto(v.url)
            n = wait_idle(pg, 0)
            assert pg.is_visible("#tolerance") and pg.is_hidden("#step") and pg.is_hidden("#jitter")
            assert float(pg.input_value("#tolerance")) == pytest.approx(0.01)
            pg.fill("#tolerance", "0.03")
            pg.press("#tolerance", "Enter")
            n = wait_idle(pg, n)
            assert server_values(v)["integrator"]["tolerance"] == pytest.approx(0.03)
            pg.fill("#tolerance", "0.0001")
            pg.press("#tolerance", "Enter")
            pg.wait_for_selector("#error:not([hidden])")
            assert "render.tolerance = 0.0001 is invalid" in pg.inner_text("#error")
            assert "below its float32 floor" in pg.inner_text("#error")
            assert float(pg.input_value("#tolerance")) == pytest.approx(0.03)
            assert pg.is_checked("#tolerance-on")
            pg.uncheck("#tolerance-on")                 # off: loaded anew with the hand step
            n = wait_idle(pg, n)
            assert pg.is_hidden("#tolerance") and pg.is_visible("#step") and pg.is_visible("#jitter")
            assert "tolerance" not in server_values(v)["integrator"]
            assert api(v, "api/state").json()["state"]["render"]["tolerance"] is None
            pg.check("#tolerance-on")                   # on again, at the tolerance last shown
            n = wait_idle(pg, n)
            assert pg.is_visible("#tolerance") and pg.is_hidden("#step")
            assert server_values(v)["integrator"]["tolerance"] == pytest.approx(0.03)
        finally:
            pg.close()
        assert errors == []
