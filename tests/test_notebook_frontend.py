"""The notebook widget's front end in headless Chromium: the anywidget module
mitvol.show sends (mitvol.viewer.assets.widget_esm, the viewer's own modules),
loaded in a page with a model that carries its messages to the kernel side's
handler (mitvol.viewer.widget.handle_message) and the render service, as Jupyter's
comm channel would. The view fills its area, drags preview and refine, edits in the
view reach the notebook's state and edits from code reach the view, the refined
frame at the saved size is view.image(), and the Save button writes.

JupyterLab 4 and Notebook 7 themselves: tests/test_notebook_jupyter.py."""

from __future__ import annotations

import base64
import json
import os
import queue
import time

import mitsuba as mi
import numpy as np
import pytest
from viewer_tools import copy_scenes, shown_image, srgb8

from mitvol.viewer.assets import widget_css, widget_esm
from mitvol.viewer.widget import View, ViewerWidget, handle_message, show

RES = 48
#: The page: a notebook's output area, 720 CSS pixels wide, and a fake anywidget model.
HARNESS = """<!doctype html><html><head><meta charset="utf-8"><style>__CSS__</style></head>
<body style="margin: 0; background: #fff"><div id="out" style="width: 720px"></div>
<script>window.ESM = __ESM__;</script>
<script type="module">
const listeners = {};
const model = {
  get: (key) => ({ height: 420 })[key],
  on: (event, fn) => { (listeners[event] ||= []).push(fn); },
  off: (event, fn) => { listeners[event] = (listeners[event] || []).filter((f) => f !== fn); },
  send: (content) => window.toKernel(JSON.stringify(content)),
};
window.fromKernel = (content, buffers) => {
  const bufs = buffers.map((s) => Uint8Array.from(atob(s), (c) => c.charCodeAt(0)).buffer);
  for (const fn of listeners["msg:custom"] || []) fn(content, bufs);
};
const url = URL.createObjectURL(new Blob([window.ESM], { type: "text/javascript" }));
const widget = (await import(url)).default;
window.cleanup = widget.render({ model, el: document.getElementById("out") });
window.widgetReady = true;
</script></body></html>"""


class Kernel:
    """The kernel's side: messages from the page go to handle_message; what it sends
    (from any thread) waits in a queue until the test's thread delivers it to the
    page (Playwright is driven from one thread)."""

    def __init__(self, service):
        self.service = service
        self.outbox = queue.Queue()

    def send(self, content, buffers=None):
        self.outbox.put((content, [base64.b64encode(bytes(b)).decode() for b in buffers or []]))

    def close(self):
        pass

    def receive(self, text):
        handle_message(self.service, self.send, json.loads(text))

    def pump(self, pg, until: str, timeout: float = 60.0):
        """Deliver messages until the page's ``until`` expression is true."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                content, buffers = self.outbox.get(timeout=0.01)
                pg.evaluate("([c, b]) => window.fromKernel(c, b)", [content, buffers])
                continue
            except queue.Empty:
                pass
            if pg.evaluate(until):
                return
            pg.wait_for_timeout(10)
        raise TimeoutError(f"the widget did not get to {until!r} within {timeout} s")


REFINED = """(() => { const r = document.querySelector('.mitvol-widget');
                      const i = r && r.querySelector('#view');
                      return !!i && i.dataset.preview === '0' && !r.mitvolViewer.busy(); })()"""


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return copy_scenes(tmp_path_factory.mktemp("frontend"))




@pytest.fixture
def widget_page(chromium, scenes):
    # show() builds the service and the real widget; the page plays the front end of
    # that widget, with the kernel's messages carried by Kernel instead of a comm.
    real = show(os.path.join(scenes, "marschner_lobb.xml"), defines={"res": str(RES)}, display=False)
    service = real._service
    kernel = Kernel(service)
    view = View(service, kernel)              # update() sends to the page, as to the widget
    context = chromium.new_context(viewport={"width": 760, "height": 600})
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.expose_function("toKernel", kernel.receive)
    esm = json.dumps(widget_esm()).replace("</", "<\\/")
    pg.set_content(HARNESS.replace("__CSS__", widget_css()).replace("__ESM__", esm))
    pg.wait_for_function("window.widgetReady === true")
    kernel.pump(pg, REFINED)
    yield pg, kernel, view
    context.close()
    real.close()
    assert errors == []


def state(pg):
    return pg.evaluate("document.querySelector('.mitvol-widget').mitvolViewer.state()")


def test_the_widget_module_is_the_viewers_own_modules():
    esm = widget_esm()
    for name in ("camera.js", "modes.js", "transfer.js", "viewer.js", "widget.js"):
        assert f"// ---- {name}" in esm
    assert not [line for line in esm.splitlines() if line.startswith("import ")]     # one module, nothing to fetch
    assert ViewerWidget._esm == esm and ViewerWidget._css == widget_css()


def test_the_widget_fills_its_area_previews_and_refines(widget_page):
    pg, kernel, view = widget_page
    area = pg.locator(".mitvol-widget #frame").bounding_box()
    img = pg.locator(".mitvol-widget #view").bounding_box()
    assert img == area and area["width"] > 300 and area["height"] > 300       # the output's width, 420 high
    w, h = map(int, pg.get_attribute(".mitvol-widget #frame", "data-view-size").split("x"))
    assert (w, h) == (round(area["width"]), round(area["height"]))
    assert shown_image(pg, ".mitvol-widget #view").shape == (h, w, 3)
    cam0 = state(pg)["camera"]
    seen = []
    pg.expose_function("markSeen", lambda text: seen.append(text))
    pg.evaluate("""() => new MutationObserver(() => window.markSeen(document.querySelector('.mitvol-widget #mark').textContent))
                     .observe(document.querySelector('.mitvol-widget #mark'), {childList: true, subtree: true})""")
    x, y = area["x"] + area["width"] / 2, area["y"] + area["height"] / 2
    pg.mouse.move(x, y)
    pg.mouse.down()
    for i in range(1, 9):
        pg.mouse.move(x + 8 * i, y + 2 * i)
        kernel.pump(pg, "true", 1)
        pg.wait_for_timeout(30)
    pg.mouse.up()
    kernel.pump(pg, REFINED)
    assert "preview" in seen and seen[-1] == "refined"
    assert view.state["camera"]["origin"] != cam0["origin"]                    # the notebook sees the drag
    assert view.state["camera"] == state(pg)["camera"]


def test_edits_in_the_view_reach_the_notebook_and_edits_from_code_reach_the_view(widget_page):
    pg, kernel, view = widget_page
    pg.fill(".mitvol-widget #tf-low", "#ff8800")
    kernel.pump(pg, REFINED)
    srgb = np.array([0xff, 0x88, 0x00]) / 255
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    assert view.state["transfer"]["low"] == pytest.approx(linear.tolist(), abs=1e-9)
    before = shown_image(pg, ".mitvol-widget #view")
    view.update(transfer={"mid_position": 0.2, "scale": 25.0})
    kernel.pump(pg, "document.querySelector('.mitvol-widget').mitvolViewer.state().transfer.mid_position === 0.2")
    kernel.pump(pg, REFINED)
    assert pg.input_value(".mitvol-widget #tf-mid-position") == "0.2"
    assert pg.input_value(".mitvol-widget #tf-scale-number") == "25"
    assert view._service.last_values["transfer"]["mid_position"] == pytest.approx(0.2)    # rendered for the view
    assert not np.array_equal(shown_image(pg, ".mitvol-widget #view"), before)


def test_the_refined_frame_at_the_saved_size_is_view_image_and_save_writes(widget_page, scenes):
    pg, kernel, view = widget_page
    pg.click(".mitvol-widget #size-view")
    kernel.pump(pg, REFINED)
    w, h = map(int, pg.get_attribute(".mitvol-widget #frame", "data-view-size").split("x"))
    assert (view.state["render"]["width"], view.state["render"]["height"]) == (w, h)
    shown = shown_image(pg, ".mitvol-widget #view")
    np.testing.assert_array_equal(shown, srgb8(view.image()))
    pg.fill(".mitvol-widget #save-name", "from-widget")
    pg.click(".mitvol-widget [data-save='.png']")
    kernel.pump(pg, "document.querySelector('.mitvol-widget #save-result').textContent.startsWith('saved')")
    assert pg.inner_text(".mitvol-widget #save-result") == f"saved from-widget.png (beside the scene) at {w}×{h}"
    np.testing.assert_array_equal(np.array(mi.Bitmap(os.path.join(scenes, "from-widget.png"))), shown)


def test_mode_preset_and_crop_controls_work_in_the_widget(widget_page):
    pg, kernel, view = widget_page
    before = shown_image(pg, ".mitvol-widget #view")
    pg.select_option(".mitvol-widget #mode", "mip")
    kernel.pump(pg, REFINED)
    assert view.state["mode"]["name"] == "mip" and view._service.last_values["modes"]["mode"] == "mip"
    pg.select_option(".mitvol-widget #preset", "mr-default")
    kernel.pump(pg, REFINED)
    assert view.state["transfer"]["preset"] == "mr-default"
    assert view.state["mode"]["name"] == "composite"               # the mode the preset is meant for
    view.update(clip={"crop_max": [0.6, 1.0, 1.0]})                # from code: the view follows
    kernel.pump(pg, "document.querySelector('.mitvol-widget').mitvolViewer.state().clip.crop_max[0] === 0.6")
    kernel.pump(pg, REFINED)
    assert pg.input_value(".mitvol-widget #crop-max-x") == "0.6"
    assert view._service.last_values["modes"]["crop_max"] == [0.6, 1.0, 1.0]
    assert not np.array_equal(shown_image(pg, ".mitvol-widget #view"), before)
