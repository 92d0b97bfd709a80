"""mitvol in Jupyter notebooks: docs/viewer.ipynb executed in a real kernel
(nbclient), the view object's API (state, update, image, params, scene, save,
release), the widget's message handling against the web server's answers, and
show_image. The widget's front end in Chromium is tests/test_notebook_frontend.py."""

from __future__ import annotations

import gc
import os
import shutil
import time

import mitsuba as mi
import numpy as np
import pytest
from viewer_tools import copy_scenes, decode_png, srgb8

import mitvol
from mitvol.notebook import png_bytes
from mitvol.viewer.widget import View, handle_message, show

ROOT = os.path.join(os.path.dirname(__file__), "..")
RES = 40


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return copy_scenes(tmp_path_factory.mktemp("notebook"))


@pytest.fixture
def view(scenes):
    v = show(os.path.join(scenes, "marschner_lobb.xml"), defines={"res": str(RES)}, display=False)
    yield v
    v.close()


# ---------------------------------------------------------------------- the notebook in the docs

def test_the_docs_notebook_runs_in_a_kernel(tmp_path):
    import nbclient
    import nbformat
    shutil.copytree(os.path.join(ROOT, "scenes"), tmp_path / "scenes", ignore=shutil.ignore_patterns("*.view.json"))
    (tmp_path / "docs").mkdir()
    shutil.copy(os.path.join(ROOT, "docs", "viewer.ipynb"), tmp_path / "docs" / "viewer.ipynb")
    nb = nbformat.read(tmp_path / "docs" / "viewer.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path / "docs")}})
    client.execute()              # raises CellExecutionError on any error, its asserts included
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    shown = next(cell for cell in code if "mitvol.show(" in cell.source)
    widget = [o for o in shown.outputs if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(widget) == 1 and widget[0].data["application/vnd.jupyter.widget-view+json"]["model_id"]
    assert "text/plain" not in shown.outputs[0].data or len(shown.outputs) == 1    # shown once, not twice
    image_cell = next(cell for cell in code if "mitvol.show_image(" in cell.source)
    pngs = [o.data["image/png"] for o in image_cell.outputs if "image/png" in o.get("data", {})]
    assert len(pngs) == 1
    import base64
    shown_png = decode_png(base64.b64decode(pngs[0]))
    saved = np.array(mi.Bitmap(str(tmp_path / "docs" / "mri-view.png")))
    assert shown_png.shape == saved.shape == (128, 128, 3)
    np.testing.assert_array_equal(shown_png, saved)          # show_image of mi.render(view.scene): the saved image
    assert (tmp_path / "docs" / "mri-view.xml").exists()
    last = code[-1].outputs
    assert "closed" in last[-1].data["text/plain"]


# ---------------------------------------------------------------------- the view object

def test_update_image_and_save_agree_with_the_saved_scene(view, scenes, tmp_path):
    before = np.array(view.image())
    assert before.shape == (RES, RES, 3)
    state = view.update(transfer={"mid_position": 0.3, "low": "#ff2000"}, render={"jitter": False})
    assert state["transfer"]["mid_position"] == 0.3 and view.state == state
    after = view.image()
    assert not np.array_equal(np.array(after), before)
    xml = view.save(tmp_path / "viewed.xml")
    png = view.save(tmp_path / "viewed.png")
    np.testing.assert_array_equal(np.array(mi.Bitmap(png)), srgb8(after))
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(xml))), srgb8(after))
    with pytest.raises(FileExistsError, match="is refused: the file exists; expected another name, or overwrite=True"):
        view.save(tmp_path / "viewed.png")
    with pytest.raises(ValueError, match=r'^path = ".*viewed.jpg" is invalid: unknown extension'):
        view.save(tmp_path / "viewed.jpg")


def test_params_and_scene_hold_the_current_state(view):
    view.update(transfer={"scale": 12.5, "opacity": [[0.0, 0.0], [0.5, 3.0], [1.0, 0.0]]})
    params = view.params
    scale = next(k for k in params.keys() if k.endswith("interior_medium.scale"))
    values = next(k for k in params.keys() if k.endswith("transfer_function.opacity_values"))
    assert float(params[scale][0]) == 12.5
    assert np.array(params[values]).tolist() == [0.0, 3.0, 0.0]
    scene = view.scene
    assert list(scene.sensors()[0].film().size()) == [RES, RES]     # at the saved size
    np.testing.assert_array_equal(srgb8(mi.render(scene)), srgb8(view.image()))


def test_update_refuses_bad_values_by_name_and_changes_nothing(view):
    before = view.state
    with pytest.raises(ValueError, match=r"^transfer.mid_position = 2 is invalid: expected a number in \[0, 1\]$"):
        view.update(transfer={"mid_position": 2})
    with pytest.raises(ValueError, match=r"^lights = \{\} is invalid"):
        view.update(lights={})
    assert view.state == before


def test_close_and_garbage_collection_release_the_renderer(scenes):
    v = show(os.path.join(scenes, "marschner_lobb.xml"), defines={"res": "16"}, display=False)
    service = v._service
    v.close()
    assert v.closed and not service._worker.is_alive() and service.scene is None
    assert "closed" in repr(v)
    v.close()                                           # twice is harmless
    v = show(os.path.join(scenes, "marschner_lobb.xml"), defines={"res": "16"}, display=False)
    service = v._service
    del v
    gc.collect()
    assert not service._worker.is_alive() and service.scene is None


def test_a_loaded_scene_object_is_shown_without_a_file(scenes, tmp_path):
    scene = mi.load_file(os.path.join(scenes, "marschner_lobb.xml"), res="24")
    v = show(scene, display=False)
    try:
        assert v.scene is scene                          # the viewer drives the notebook's scene
        assert v.state["transfer"]["classification"] == "post"
        with pytest.raises(ValueError, match=r'transfer.classification = "pre" is invalid: expected "post"'):
            v.update(transfer={"classification": "pre"})
        with pytest.raises(ValueError, match="there is no scene file to save; expected .png or .exr"):
            v.save(tmp_path / "x.xml")
        assert os.path.exists(v.save(tmp_path / "x.png"))
    finally:
        v.close()


@pytest.mark.parametrize("args,kwargs,message", [
    ((42,), {}, "scene_or_file = int is invalid: expected a scene file's path or an mi.Scene"),
    (("no/such.xml",), {}, "scene_or_file = 'no/such.xml' is invalid: no such file"),
    ((None,), {"height": 5}, r"height = 5 is invalid: expected an integer in \[120, 4000\]"),
    ((None,), {"budget_ms": -5}, "budget_ms = -5 is invalid: expected a positive number of milliseconds"),
])
def test_show_refuses_bad_arguments_by_name(scenes, args, kwargs, message):
    args = tuple(os.path.join(scenes, "marschner_lobb.xml") if a is None else a for a in args)
    with pytest.raises((ValueError, FileNotFoundError), match=message):
        show(*args, display=False, **kwargs)


# ---------------------------------------------------------------------- the widget's messages

def exchange(view, content, timeout=60.0):
    """Send one front-end message, return the replies (message, buffers) to it."""
    got = []
    handle_message(view._service, lambda m, b: got.append((m, b)), content)
    deadline = time.monotonic() + timeout
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    return got


def test_the_widget_answers_as_the_web_server(view, scenes):
    from mitvol.viewer.api import state_info
    (info, _), = exchange(view, {"type": "state", "id": "t:1"})
    assert info["type"] == "reply" and info["id"] == "t:1" and info["status"] == 200
    assert info["info"] == state_info(view._service) and info["info"]["saves_xml"] is True
    (frame, buffers), = exchange(view, {"type": "render", "id": "t:2",
                                        "body": {"view": {"width": 60, "height": 40}, "level": 2}})
    assert frame["status"] == 200 and frame["meta"]["size"] == "30x20" and frame["meta"]["level"] == 2
    assert decode_png(buffers[0]).shape == (20, 30, 3)
    (refused, _), = exchange(view, {"type": "render", "id": "t:3", "body": {"state": {"render": {"spp": 0}}}})
    assert refused["status"] == 400
    assert refused["error"] == "render.spp = 0 is invalid: expected an integer in [1, 256]"
    (saved, _), = exchange(view, {"type": "save", "id": "t:4", "body": {"path": "widget.png"}})
    assert saved["status"] == 200 and saved["json"]["relative"] == "widget.png"
    (again, _), = exchange(view, {"type": "save", "id": "t:5", "body": {"path": "widget.png"}})
    assert again["status"] == 409 and again["json"]["exists"] is True
    (outside, _), = exchange(view, {"type": "save", "id": "t:6", "body": {"path": "../x.png"}})
    assert outside["status"] == 400 and "outside the scene's folder" in outside["json"]["error"]
    (unknown, _), = exchange(view, {"type": "delete", "id": "t:7"})
    assert unknown["status"] == 400 and unknown["error"].startswith('type = "delete" is invalid')


def test_a_waiting_render_is_superseded_by_a_newer_one(view):
    service = view._service
    got = []
    with service._cond:               # the worker waits: both requests queue
        handle_message(service, lambda m, b: got.append(m), {"type": "render", "id": "s:1", "body": {}})
        handle_message(service, lambda m, b: got.append(m), {"type": "render", "id": "s:2", "body": {}})
    deadline = time.monotonic() + 60
    while len(got) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    by_id = {m["id"]: m for m in got}
    assert by_id["s:1"]["status"] == 409 and by_id["s:1"]["superseded"] is True
    assert by_id["s:2"]["status"] == 200


def test_mitvol_show_is_the_notebook_entry(scenes):
    v = mitvol.show(os.path.join(scenes, "marschner_lobb.xml"), defines={"res": "16"}, display=False)
    try:
        assert isinstance(v, View)
    finally:
        v.close()


# ---------------------------------------------------------------------- show_image

def test_show_image_shows_what_mi_render_returns_as_the_png_would(scenes):
    scene = mi.load_file(os.path.join(scenes, "marschner_lobb.xml"), res="24")
    image = mi.render(scene)
    np.testing.assert_array_equal(decode_png(png_bytes(image)), srgb8(image))        # a tensor
    np.testing.assert_array_equal(decode_png(png_bytes(mi.Bitmap(image))), srgb8(image))
    np.testing.assert_array_equal(decode_png(png_bytes(np.array(image))), srgb8(image))
    eight = srgb8(image)
    np.testing.assert_array_equal(decode_png(png_bytes(eight)), eight)                 # sRGB already
    grey = decode_png(png_bytes(np.array(image)[..., 0]))
    assert grey.ndim == 2 or grey.shape[2] in (1, 3)


@pytest.mark.parametrize("image,message", [
    ("a picture", r"^image = str is invalid: expected what mi.render returns \(a tensor of shape"),
    (np.zeros((4, 4, 2), np.float32), r"image = ndarray of shape \(4, 4, 2\) is invalid"),
    (np.zeros((4,), np.float32), r"image = ndarray of shape \(4,\) is invalid"),
    (np.zeros((4, 4, 3), np.int64), r"image = ndarray of shape \(4, 4, 3\) is invalid"),
])
def test_show_image_refuses_what_is_not_an_image_by_name(image, message):
    with pytest.raises(ValueError, match=message):
        png_bytes(image)


def test_show_image_displays_inline(monkeypatch):
    import IPython.display
    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda obj: shown.append(obj))
    image = np.full((8, 8, 3), 0.5, np.float32)
    mitvol.show_image(image)
    assert len(shown) == 1 and shown[0].format == "png"
    np.testing.assert_array_equal(decode_png(shown[0].data), srgb8(image))      # sRGB of linear 0.5
