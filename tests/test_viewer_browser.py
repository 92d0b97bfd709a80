"""The viewer end to end in headless Chromium (Debian's, driven by Playwright):
the page loads from the printed address (with the session's token) and shows the
image, the mouse orbits, pans and zooms, inputs reach the server's scene, bad
input is explained, reloads keep the state, a saved scene renders the image
shown, and replacing a file asks first."""

from __future__ import annotations

import base64
import math
import os
import shutil
import tempfile
import time

import mitsuba as mi
import numpy as np
import pytest
from viewer_tools import api, copy_scenes, decode_png, srgb8

import mitvol.viewer

CHROMIUM = "/usr/bin/chromium"
# As the machine's notes require: no sandbox as root, no GPU, and no background
# networking (this machine's closed network refuses it, many connections at a time).
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
RES = 64


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return copy_scenes(tmp_path_factory.mktemp("browser"))


@pytest.fixture(scope="module")
def viewer(scenes):
    v = mitvol.viewer.serve(os.path.join(scenes, "heterogeneous_box.xml"), defines={"res": str(RES)},
                            block=False, quiet=True)
    yield v
    v.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright
    assert os.path.exists(CHROMIUM), "Debian's chromium is missing: `make setup` installs it"
    profile = tempfile.mkdtemp(prefix="mitvol-chromium-")
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 900, "height": 600})
        yield context
        context.close()
    shutil.rmtree(profile, ignore_errors=True)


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


def shown_image(pg) -> np.ndarray:
    """The image on screen, decoded from the bytes the page received."""
    data = pg.evaluate("""async () => {
        const r = await fetch(document.getElementById('view').src);
        const bytes = new Uint8Array(await r.arrayBuffer());
        let s = ''; for (const b of bytes) s += String.fromCharCode(b);
        return btoa(s); }""")
    return decode_png(base64.b64decode(data))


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
    assert f"{RES}×{RES}" in status and "render" in status and " ms" in status
    img = shown_image(page)
    assert img.shape == (RES, RES, 3) and img.std() > 1.0
    assert page.inner_text("#scene") == "heterogeneous_box.xml"


def set_size(pg, width, height):
    for id_, value in (("#width", width), ("#height", height)):
        n = shown_request(pg)
        pg.fill(id_, str(value))
        pg.press(id_, "Enter")
        wait_idle(pg, n)


def test_drag_orbits_the_camera_with_previews_while_dragging(page, viewer):
    set_size(page, 320, 240)              # large enough for a reduced preview (longest side 160)
    before_img = shown_image(page)
    cam0 = page.evaluate("window.viewerState().camera")
    sizes = []
    page.on("response", lambda r: r.url.endswith("/api/render") and r.status == 200
            and sizes.append((r.headers["x-preview"], r.headers["x-image-size"])))
    n = shown_request(page)
    drag(page, 60, 20)
    wait_idle(page, n)
    values = server_values(viewer)
    origin = values["sensor"]["origin"]
    assert distance(origin, cam0["origin"]) > 0.3                 # the camera moved ...
    assert distance(origin, cam0["target"]) == pytest.approx(distance(cam0["origin"], cam0["target"]), rel=1e-4)
    assert values["sensor"]["film_size"] == [320, 240]            # ... and ends at full resolution
    assert ("1", "160x120") in sizes                              # previews while dragging
    assert sizes[-1] == ("0", "320x240")
    after = shown_image(page)
    assert after.shape == before_img.shape and not np.array_equal(after, before_img)   # the image follows
    set_size(page, RES, RES)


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


def test_rendering_inputs_reach_the_scene(page, viewer):
    n = shown_request(page)
    page.uncheck("#jitter")
    n = wait_idle(page, n)
    assert server_values(viewer)["integrator"]["jitter"] is False
    page.fill("#step", "0.03")
    page.press("#step", "Enter")
    n = wait_idle(page, n)
    assert server_values(viewer)["integrator"]["step_size"] == pytest.approx(0.03)
    page.fill("#width", "48")
    page.press("#width", "Enter")
    wait_idle(page, n)
    assert shown_image(page).shape == (RES, 48, 3)
    assert f"48×{RES}" in page.inner_text("#status")


def test_bad_input_is_explained_and_reverted(page, viewer):
    before = api(viewer, "api/state").json()["state"]
    page.fill("#width", "99999")
    page.press("#width", "Enter")
    page.wait_for_selector("#error:not([hidden])")
    assert "render.width = 99999 is invalid: expected an integer in [8, 2048]" in page.inner_text("#error")
    assert page.input_value("#width") == str(before["render"]["width"])
    assert api(viewer, "api/state").json()["state"] == before
    n = shown_request(page)
    page.fill("#width", str(RES))
    page.press("#width", "Enter")
    wait_idle(page, n)
    assert page.is_hidden("#error")


def test_a_reload_keeps_what_was_set(page, viewer):
    n = shown_request(page)
    drag(page, -25, 10)
    wait_idle(page, n)
    cam = page.evaluate("window.viewerState().camera")
    page.reload()
    wait_idle(page, 0)
    assert page.evaluate("window.viewerState().camera") == cam


def test_saved_scene_renders_the_displayed_image(page, viewer, scenes):
    n = shown_request(page)
    drag(page, 20, -10)
    wait_idle(page, n)
    shown = shown_image(page)
    page.fill("#save-name", "from-browser")
    page.click("text=Scene XML")
    page.wait_for_function("document.getElementById('save-result').textContent.startsWith('saved')")
    assert "from-browser.xml" in page.inner_text("#save-result")
    scene = mi.load_file(os.path.join(scenes, "from-browser.xml"))
    np.testing.assert_array_equal(srgb8(mi.render(scene)), shown)
    page.click("text=PNG")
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
    other = os.path.join(scenes, "marschner_lobb.xml")        # another scene beside this one
    before = open(other, "rb").read()
    page.fill("#save-name", "marschner_lobb")
    asked, result = save_result(page, "text=Scene XML", answer=False)
    assert asked == ["marschner_lobb.xml exists beside the scene. Replace it?"]
    assert result == "not saved: marschner_lobb.xml exists"
    assert open(other, "rb").read() == before
    page.fill("#save-name", "asked-first")
    asked, result = save_result(page, "text=PNG", answer=False)
    assert asked == [] and result.startswith("saved asked-first.png")      # a new name: no question
    path = os.path.join(scenes, "asked-first.png")
    os.utime(path, (0, 0))
    asked, result = save_result(page, "text=PNG", answer=True)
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
    v = mitvol.viewer.serve(os.path.join(scenes, "marschner_lobb.xml"), defines={"res": str(RES)},
                            block=False, quiet=True, state_path=False)
    yield v
    v.stop()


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


def test_mid_slider_and_colour_change_the_image_and_the_server_transfer(cpage, classified):
    api(classified, "api/render", "POST", {"preview": True})      # both sizes compiled before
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
    n = shown_request(cpage)
    cpage.fill("#tf-high", "#10e040")
    n = wait_idle(cpage, n)
    drag_slider(cpage, "#tf-mid-position", 0.3)
    wait_idle(cpage, n)
    shown = shown_image(cpage)
    cpage.fill("#save-name", "ml-browser")
    cpage.click("text=Scene XML")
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
