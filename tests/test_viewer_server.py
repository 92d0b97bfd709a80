"""The viewer's server without a browser: the token and the Origin check, state,
bad requests, newest-wins, saves (never over a file unless asked), persistence
(also when the state file cannot be written), kernel re-use and a clean stop."""

from __future__ import annotations

import json
import os
import signal
import socket
import http.client
import subprocess
import sys
import threading
import types
import urllib.parse
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from viewer_tools import api, copy_scenes, decode_png, request, serve, srgb8

import mitvol.viewer
from mitvol.viewer.refine import LEVELS, fitted_fov
from mitvol.viewer.render import RenderService, ServiceStopped, Superseded
from mitvol.viewer.server import MAX_BODY, TOKEN_HEADER
from mitvol.viewer.state import StateError

RES = 48      # small renders: the test machine is shared


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return copy_scenes(tmp_path_factory.mktemp("viewer"))


@pytest.fixture(scope="module")
def viewer(scenes):
    with serve(scenes, "heterogeneous_box.xml", RES, state_path=False) as v:
        yield v


def render(viewer, state=None, preview=False, **options):
    return api(viewer, "api/render", "POST", {"state": state or {}, "preview": preview, **options})


def warm_levels(viewer, view=None):
    """Render every refinement level once (at ``view``, default the state's size):
    each compiles its kernels once, and which one an interactive frame gets depends
    on this machine's measured speed."""
    for level in range(len(LEVELS)):
        options = {"level": level} | ({"view": {"width": view[0], "height": view[1]}} if view else {})
        assert render(viewer, **options).status == 200


def values(viewer):
    return api(viewer, "api/values").json()


# ---------------------------------------------------------------------- state and rendering

def test_state_comes_from_the_scene(viewer):
    info = api(viewer, "api/state").json()
    s = info["state"]
    assert s["camera"]["origin"] == [2.2, 1.8, 2.6]
    assert s["camera"]["target"] == [0.0, 0.0, 0.0]
    assert s["camera"]["up"] == [0.0, 0.0, 1.0]          # the scene's <lookat up="0, 0, 1">
    assert s["camera"]["fov"] == 35.0
    assert s["render"] == {"width": RES, "height": RES, "spp": 4,
                           "step_size": pytest.approx(s["render"]["step_size"]), "jitter": True,
                           "tolerance": None}       # raymarch's tolerance, off
    # raymarch's default step: half the smallest voxel extent of the 32³ grid.
    assert 0.005 < s["render"]["step_size"] < 0.05
    assert info["default"] == s
    assert info["marches"] is True and info["switches_tolerance"] is True


def test_render_returns_png_with_frame_time_and_size(viewer):
    r = render(viewer, {"render": {"width": 40, "height": 24}})
    assert r.status == 200 and r.headers["Content-Type"] == "image/png"
    assert r.headers["X-Image-Size"] == "40x24"
    assert float(r.headers["X-Render-Ms"]) > 0
    img = decode_png(r.body)
    assert img.shape == (24, 40, 3)
    assert img.std() > 1.0                              # the volume shows
    preview = render(viewer, {"render": {"width": 400, "height": 240}}, preview=True)
    assert preview.headers["X-Preview"] == "1" and int(preview.headers["X-Level"]) >= 1
    assert preview.headers["X-Spp"] == "1"
    assert render(viewer, {"render": {"width": RES, "height": RES}}).status == 200


@pytest.mark.parametrize("level,size,spp,step_factor", [(0, "60x40", "4", 1.0), (1, "60x40", "1", 1.0),
                                                        (2, "30x20", "1", 1.0), (4, "15x10", "1", 1.5),
                                                        (6, "12x8", "1", 2.0)])
def test_a_view_renders_at_its_size_and_each_level_at_its_own(viewer, level, size, spp, step_factor):
    step = api(viewer, "api/state").json()["state"]["render"]["step_size"]
    r = render(viewer, view={"width": 60, "height": 40}, level=level)
    assert r.status == 200
    assert (r.headers["X-Image-Size"], r.headers["X-Spp"], r.headers["X-Level"]) == (size, spp, str(level))
    assert r.headers["X-Preview"] == ("1" if level else "0")
    assert float(r.headers["X-Step-Size"]) == pytest.approx(step * step_factor)
    w, h = map(int, size.split("x"))
    assert decode_png(r.body).shape == (h, w, 3)
    v = values(viewer)["values"]
    assert v["integrator"]["step_size"] == pytest.approx(step * step_factor)
    # The view is wider than the saved frame (RES × RES): its field of view widens to hold it.
    assert v["sensor"]["x_fov"] == pytest.approx(fitted_fov(35.0, (RES, RES), (w, h)), rel=1e-6)
    assert v["sensor"]["x_fov"] > 35.0 + 10.0


def test_a_view_of_the_saved_frames_aspect_is_the_saved_image_larger(viewer, scenes):
    state = {"camera": {"origin": [1.9, -2.0, 1.5]}, "render": {"width": 32, "height": 24, "jitter": False}}
    shown = decode_png(render(viewer, state, view={"width": 64, "height": 48}).body)
    assert values(viewer)["values"]["sensor"]["x_fov"] == 35.0          # exactly the state's
    big = {**state, "render": {**state["render"], "width": 64, "height": 48}}
    assert api(viewer, "api/save", "POST", {"state": big, "path": "view-64.xml"}).status == 200
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "view-64.xml")))), shown)
    assert render(viewer, {"render": {"width": RES, "height": RES, "jitter": True}}).status == 200


@pytest.mark.parametrize("options,message", [
    ({"view": {"width": 4, "height": 40}}, "view.width = 4 is invalid: expected an integer in [8, 2048]"),
    ({"view": {"width": 2048, "height": 2049}}, "view.height = 2049 is invalid"),
    ({"view": [64, 64]}, 'view = [64, 64] is invalid: expected an object {"width": w, "height": h}'),
    ({"view": {"width": 64}}, "view = "),
    ({"level": 7}, "level = 7 is invalid: expected an integer in [0, 6]"),
    ({"level": "1"}, "level"),
])
def test_bad_view_or_level_is_refused_by_name(viewer, options, message):
    r = render(viewer, **options)
    assert r.status == 400 and message in r.json()["error"], r.body
    assert render(viewer).status == 200


def test_the_state_tells_the_page_the_budget_and_the_levels(viewer):
    refine = api(viewer, "api/state").json()["refine"]
    assert refine["budget_ms"] == 50.0 and refine["idle_ms"] > 0
    assert refine["levels"][0] == {"divisor": 1, "step_factor": 1.0, "one_spp": False}
    assert len(refine["levels"]) == len(LEVELS)


def test_the_scene_holds_what_was_rendered(viewer):
    r = render(viewer, {"camera": {"origin": [2.0, -1.5, 1.0]}, "render": {"step_size": 0.02, "jitter": False}})
    assert r.status == 200
    v = values(viewer)["values"]
    assert v["sensor"]["origin"] == pytest.approx([2.0, -1.5, 1.0], abs=1e-6)
    assert v["integrator"] == {"step_size": pytest.approx(0.02), "jitter": False}


def test_camera_and_marching_changes_compile_no_kernel(viewer):
    render(viewer, {"render": {"width": RES, "height": RES}})          # warm: this size is compiled
    warm_levels(viewer)
    for i, origin in enumerate(([2.5, 1.0, 2.0], [-1.0, 2.4, 1.5], [0.3, -2.8, -1.0])):
        for preview in (False, True):
            r = render(viewer, {"camera": {"origin": origin}, "render": {"step_size": 0.01 + 0.005 * i,
                                                                           "jitter": bool(i % 2)}}, preview)
            assert r.status == 200
            assert r.headers["X-Kernels-Compiled"] == "0", (origin, preview)


# ---------------------------------------------------------------------- bad input

BAD_STATES = [
    ({"render": {"width": 100000}}, "render.width = 100000 is invalid: expected an integer in [8, 2048]"),
    ({"render": {"height": 0}}, "render.height"),
    ({"render": {"width": 12.5}}, "render.width"),
    ({"render": {"width": "512"}}, "render.width"),
    ({"render": {"spp": 100000}}, "render.spp"),
    ({"render": {"spp": True}}, "render.spp"),
    ({"render": {"step_size": -1}}, "render.step_size"),
    ({"render": {"step_size": 1e-9}}, "render.step_size"),
    ({"render": {"jitter": "yes"}}, "render.jitter"),
    ({"render": {"colour": "#ff0000"}}, "render.colour"),
    ({"camera": {"origin": [1, 2]}}, "camera.origin"),
    ({"camera": {"origin": [1, 2, "x"]}}, "camera.origin"),
    ({"camera": {"origin": [1e30, 0, 0]}}, "camera.origin"),
    ({"camera": {"origin": [0, 0, 0], "target": [0, 0, 0]}}, "camera.target"),
    ({"camera": {"origin": [0, 0, 2], "target": [0, 0, 0], "up": [0, 0, 1]}}, "camera.up"),
    ({"camera": {"fov": 180}}, "camera.fov"),
    ({"lights": {}}, "lights"),
    ([1, 2, 3], "state"),
]


@pytest.mark.parametrize("state,message", BAD_STATES, ids=[m.split(" ")[0] for _, m in BAD_STATES])
def test_bad_state_is_refused_with_a_clear_message(viewer, state, message):
    before = api(viewer, "api/state").json()["state"]
    r = render(viewer, state)
    assert r.status == 400
    assert message in r.json()["error"]
    assert "is invalid: expected" in r.json()["error"]
    assert api(viewer, "api/state").json()["state"] == before      # nothing changed
    assert render(viewer).status == 200                                      # still serving


def test_non_finite_json_numbers_are_refused(viewer):
    # Python's json reads NaN and 1e999 (inf): they must not reach the renderer.
    for text in ('{"state": {"render": {"step_size": NaN}}}', '{"state": {"camera": {"fov": 1e999}}}',
                 '{"state": {"render": {"width": 1e999}}}'):
        r = api(viewer, "api/render", "POST", raw=text.encode(),
                    headers={"Content-Type": "application/json"})
        assert r.status == 400, text
        assert "is invalid" in r.json()["error"]


@pytest.mark.parametrize("body,headers,status,message", [
    (b"not json", {"Content-Type": "application/json"}, 400, 'body = "not json" is invalid: expected a JSON object'),
    (b'{"state": {}}', {"Content-Type": "text/plain"}, 415, "expected a JSON body"),
    (b'{"state": {}, "preview": "yes"}', {"Content-Type": "application/json"}, 400, "preview"),
    (b'{"state": {}, "colour": 1}', {"Content-Type": "application/json"}, 400, "not a parameter"),
    (b'{"state": {"x": "' + b"a" * (2 << 20) + b'"}}', {"Content-Type": "application/json"}, 413, "Too Large"),
    # Deeper than Python's json decoder goes (RecursionError), and deep but decodable.
    (b'{"state": ' + b"[" * 100000 + b"]" * 100000 + b"}", {"Content-Type": "application/json"}, 400,
     # the value shown as JSON, cut at 80 characters
     (json.dumps('{"state": ' + "[" * 100)[:77] + '... is invalid: expected a JSON object nested at most 16 '
      'levels deep')),
    (b'{"state": {"render": ' + b"[" * 200 + b"]" * 200 + b"}}", {"Content-Type": "application/json"}, 400,
     "is invalid: expected a JSON object nested at most 16 levels deep"),
])
def test_malformed_requests_are_refused(viewer, body, headers, status, message):
    r = api(viewer, "api/render", "POST", raw=body, headers=headers)
    assert r.status == status
    assert message in r.json()["error"]
    assert render(viewer).status == 200


@pytest.mark.parametrize("path,message", [
    ("../outside.png", "outside the scene's folder"),
    ("data/../../outside.xml", "outside the scene's folder"),
    ("/etc/passwd.png", "outside the scene's folder"),
    ("escape/x.png", "outside the scene's folder"),              # a symbolic link out of the folder
    ("image.jpg", "unknown extension"),
    ("no_such_folder/x.png", "folder does not exist"),
    ("heterogeneous_box.xml", "the scene being viewed"),
    ("", "is invalid"),
    (42, "is invalid"),
    ("a" * 300 + ".png", 'path = "' + "a" * 76 + '... is invalid: a name in it is longer than 200 bytes'),
    ("saved/" + "é" * 101 + ".xml", "longer than 200 bytes"),      # 202 bytes in UTF-8
    ("a-folder.png", 'path = "a-folder.png" is invalid: it is a folder; expected a file name'),
    ("a-folder.png/", "it is a folder"),
    ("two\nlines.png", "control character"),
])
def test_saving_outside_the_scene_folder_is_refused(viewer, scenes, tmp_path, path, message):
    link = os.path.join(scenes, "escape")
    if not os.path.islink(link):
        os.symlink(str(tmp_path), link)
    os.makedirs(os.path.join(scenes, "a-folder.png"), exist_ok=True)
    os.makedirs(os.path.join(scenes, "saved"), exist_ok=True)
    r = api(viewer, "api/save", "POST", {"path": path})
    assert r.status == 400
    error = r.json()["error"]
    assert message in error
    assert r.json()["parameter"] == "path"
    assert "\n" not in error and len(error) < 300         # one line, the value truncated
    assert os.listdir(tmp_path) == []
    assert os.listdir(os.path.join(scenes, "a-folder.png")) == []
    assert not os.path.exists(os.path.join(os.path.dirname(scenes), "outside.png"))


def test_oversized_chunked_body_is_refused_413(viewer):
    # Transfer-Encoding: chunked has no Content-Length for werkzeug to check first.
    c = http.client.HTTPConnection("127.0.0.1", viewer.port, timeout=60)
    try:
        c.putrequest("POST", "/api/render")
        c.putheader("Content-Type", "application/json")
        c.putheader(TOKEN_HEADER, viewer.token)
        c.putheader("Transfer-Encoding", "chunked")
        c.endheaders()
        body = b'{"state": {"x": "' + b"a" * (MAX_BODY + 1000) + b'"}}'
        for i in range(0, len(body), 1 << 16):
            part = body[i:i + (1 << 16)]
            c.send(b"%x\r\n%s\r\n" % (len(part), part))
        c.send(b"0\r\n\r\n")
        r = c.getresponse()
        assert r.status == 413
        assert f"body is too large: expected at most {MAX_BODY} bytes" in json.loads(r.read())["error"]
    finally:
        c.close()
    # A chunked body under the limit is read whole.
    c = http.client.HTTPConnection("127.0.0.1", viewer.port, timeout=60)
    try:
        c.request("POST", "/api/render", body=iter([b'{"state": ', b'{}, "preview": true}']),
                  headers={"Content-Type": "application/json", TOKEN_HEADER: viewer.token})
        r = c.getresponse()
        assert r.status == 200 and r.getheader("X-Preview") == "1"
        r.read()
    finally:
        c.close()


def test_only_its_own_assets_are_served(viewer):
    assert request(viewer.url).status == 200
    assert b"mitvol view" in request(viewer.url).body
    for asset in ("viewer.js", "camera.js", "viewer.css"):
        assert api(viewer, "static/" + asset).status == 200
    for path in ("static/../server.py", "static/%2e%2e/server.py", "static/..%2fserver.py",
                 "static/%2e%2e/%2e%2e/scenes/heterogeneous_box.xml", "heterogeneous_box.xml",
                 "data/blobs_32.vol", "etc/passwd", "static/../../../../etc/passwd"):
        r = api(viewer, path)
        assert r.status == 404, path
        assert b"import" not in r.body and b"<scene" not in r.body
    assert api(viewer, "api/nothing").json()["error"].startswith("Not Found")
    assert api(viewer, "api/state", "DELETE").status == 405


def test_a_failing_render_is_reported_and_the_state_restored(viewer, monkeypatch):
    assert render(viewer, {"render": {"spp": 2}}).status == 200
    good = api(viewer, "api/state").json()["state"]
    real = viewer.service.render

    def fail_once(*args, **kwargs):
        monkeypatch.setattr(viewer.service, "render", real)
        raise RuntimeError("the renderer failed on purpose")

    monkeypatch.setattr(viewer.service, "render", fail_once)
    r = render(viewer, {"render": {"spp": 3}})
    assert r.status == 500 and "the renderer failed on purpose" in r.json()["error"]
    assert api(viewer, "api/state").json()["state"] == good
    assert render(viewer).status == 200


def test_requests_for_other_host_names_are_refused(viewer):
    # DNS rebinding: a page of another site reaching the loopback port under its own name.
    r = api(viewer, "api/state", headers={"Host": "attacker.example:80"})
    assert r.status == 403 and "loopback" in r.json()["error"]
    assert api(viewer, "api/state", headers={"Host": f"localhost:{viewer.port}"}).status == 200


def test_listening_off_loopback_is_refused(scenes):
    with pytest.raises(ValueError, match="host = '0.0.0.0' is invalid: expected a loopback address"):
        mitvol.viewer.serve(os.path.join(scenes, "heterogeneous_box.xml"), host="0.0.0.0", block=False)


# ---------------------------------------------------------------------- newest wins

def test_newest_request_wins_waiting_ones_are_dropped(scenes):
    service = RenderService(os.path.join(scenes, "heterogeneous_box.xml"), {"res": str(RES)})
    try:
        states = [service.schema.validate({"camera": {"origin": [2.2, 1.8 - 0.3 * i, 2.6]}}, service.state)
                  for i in range(6)]
        # Six requests arrive while the worker is busy (it waits for the lock held here).
        with service._cond:
            tickets = [service.submit_render(s) for s in states]
        last = tickets[-1].wait(60)
        assert last.seq == tickets[-1].seq
        for t in tickets[:-1]:
            with pytest.raises(Superseded, match=f"request {t.seq} was superseded by request {t.seq + 1}"):
                t.wait(0)       # answered at once, not after a render
        assert service.stats == {"renders": 1, "dropped": 5, "compiled": service.stats["compiled"], "saves": 0}
        assert service.last_values["sensor"]["origin"] == pytest.approx([2.2, 1.8 - 1.5, 2.6], abs=1e-6)
    finally:
        service.stop()


def test_concurrent_requests_newest_wins_no_crash(viewer):
    render(viewer)
    start = threading.Barrier(8)
    results = {}

    def client(i):
        start.wait()
        results[i] = render(viewer, {"camera": {"origin": [2.2 + 0.05 * i, 1.8, 2.6]},
                                     "render": {"width": 96, "height": 96, "spp": 8}})

    threads = [threading.Thread(target=client, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert sorted(results) == list(range(8))
    assert {r.status for r in results.values()} <= {200, 409}
    seq = {i: int(r.headers["X-Request"]) if r.status == 200 else r.json()["request"] for i, r in results.items()}
    newest = max(seq, key=seq.get)
    assert results[newest].status == 200                    # the newest is always rendered
    assert any(r.status == 409 for r in results.values())    # stale ones were dropped
    for r in results.values():
        if r.status == 409:
            assert r.json()["superseded"] is True
    cam = values(viewer)["values"]["sensor"]["origin"]
    assert cam == pytest.approx([2.2 + 0.05 * newest, 1.8, 2.6], abs=1e-6)
    assert render(viewer).status == 200


# ---------------------------------------------------------------------- saves

def test_saved_scene_renders_the_shown_image(viewer, scenes):
    state = {"camera": {"origin": [1.7, -2.1, 1.4], "target": [0.1, 0.05, -0.05]},
             "render": {"width": 40, "height": 32, "spp": 4, "step_size": 0.013, "jitter": True}}
    shown = decode_png(render(viewer, state).body)
    os.makedirs(os.path.join(scenes, "saved"), exist_ok=True)
    for name in ("viewed.xml", "saved/viewed.xml"):       # relative data paths are rewritten
        r = api(viewer, "api/save", "POST", {"state": state, "path": name})
        assert r.status == 200, r.body
        assert r.json()["relative"] == name
        path = os.path.join(scenes, name)
        scene = mi.load_file(path)
        image = srgb8(mi.render(scene))
        assert image.shape == shown.shape == (32, 40, 3)
        np.testing.assert_array_equal(image, shown)
    assert "data/blobs_32.vol" in open(os.path.join(scenes, "viewed.xml")).read()
    assert "../data/blobs_32.vol" in open(os.path.join(scenes, "saved/viewed.xml")).read()
    assert not [f for f in os.listdir(scenes) if f.endswith(".tmp")]


def _tolerance_scene(scenes):
    """The CT-like scene with raymarch's tolerance 0.01 instead of jitter = false, served."""
    text = open(os.path.join(scenes, "ct_like.xml")).read()
    assert '<boolean name="jitter" value="false"/>' in text
    with open(os.path.join(scenes, "tolerance.xml"), "w") as f:
        f.write(text.replace('<boolean name="jitter" value="false"/>', '<float name="tolerance" value="0.01"/>'))
    return mitvol.viewer.serve(os.path.join(scenes, "tolerance.xml"), defines={"res": "32"}, state_path=False,
                               block=False, quiet=True)


def test_a_scene_whose_tolerance_chooses_the_step_is_shown_and_saved_with_it(scenes):
    """raymarch refuses a step_size edit when its tolerance chooses the step: the viewer
    leaves the step to it, and the saved scene keeps the tolerance (no step, no jitter)."""
    v = _tolerance_scene(scenes)
    try:
        assert api(v, "api/state").json()["marches"] is False
        state = {"camera": {"origin": [2.4, -1.9, 1.3]}}
        r = render(v, state)
        assert r.status == 200, r.body
        shown = decode_png(r.body)
        assert render(v, state, preview=True).status == 200
        saved = api(v, "api/save", "POST", {"state": state, "path": "tolerance_saved.xml"})
        assert saved.status == 200, saved.body
    finally:
        v.stop()
    path = os.path.join(scenes, "tolerance_saved.xml")
    xml = open(path).read()
    assert 'name="tolerance"' in xml and 'name="step_size"' not in xml and 'name="jitter"' not in xml
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(path))), shown)
    assert shown.std() > 5                                  # the scan is seen


def test_the_tolerance_is_edited_checked_and_saved(scenes, viewer):
    """render.tolerance, for a scene whose raymarch has one: an edit chooses the step
    again and compiles nothing; what the schema or raymarch refuses is a 400 naming it
    (and the state stays as it was); the saved scene carries the edited tolerance."""
    v = _tolerance_scene(scenes)
    try:
        info = api(v, "api/state").json()
        assert info["tolerates"] is True and info["state"]["render"]["tolerance"] == pytest.approx(0.01)
        assert render(v).status == 200                      # compiles this size
        step = values(v)["values"]["integrator"]["step_size"]
        r = render(v, {"render": {"tolerance": 0.03}})
        assert r.status == 200, r.body
        assert r.headers["X-Kernels-Compiled"] == "0"
        chosen = values(v)["values"]["integrator"]
        assert chosen["tolerance"] == pytest.approx(0.03) and chosen["step_size"] > step
        for bad, message in ((1.5, "render.tolerance = 1.5 is invalid: expected a number in (0, 1)"),
                             (1e-6, "expected a value in [1e-05, 1)"),
                             (1e-4, "below its float32 floor")):
            r = render(v, {"render": {"tolerance": bad}})
            assert r.status == 400, (bad, r.status, r.body)
            assert r.json()["parameter"] == "render.tolerance" and message in r.json()["error"], r.json()
        assert api(v, "api/state").json()["state"]["render"]["tolerance"] == pytest.approx(0.03)
        r = render(v)
        assert r.status == 200 and values(v)["values"]["integrator"]["tolerance"] == pytest.approx(0.03)
        saved = api(v, "api/save", "POST", {"path": "tolerance_edited.xml"})
        assert saved.status == 200, saved.body
    finally:
        v.stop()
    xml = open(os.path.join(scenes, "tolerance_edited.xml")).read()
    assert '<float name="tolerance" value="0.03"' in xml and 'name="step_size"' not in xml
    assert api(viewer, "api/state").json()["tolerates"] is False       # a scene without one


def _reference(scenes, tolerance):
    """The CT-like scene (32 pixels a side) loaded with raymarch's ``tolerance``,
    rendered with mi.render: the image (as the page shows it), the step and threshold chosen."""
    text = open(os.path.join(scenes, "ct_like.xml")).read()
    path = os.path.join(scenes, f"reference-{tolerance}.xml")
    with open(path, "w") as f:
        f.write(text.replace('<boolean name="jitter" value="false"/>', f'<float name="tolerance" value="{tolerance}"/>'))
    scene = mi.load_file(path, res="32")
    image = srgb8(mi.render(scene))
    q = mi.traverse(scene.integrator())
    return image, float(dr.slice(q["step_size"])), float(dr.slice(q["opacity_threshold"]))


def test_the_tolerance_is_switched_on_and_off(scenes):
    """render.tolerance on a raymarch scene loaded without one: a number loads the
    scene anew with the tolerance (its step, threshold and jitter left to it), and the
    frame is that of the scene loaded with it, at the step raymarch chose; an edit then
    compiles nothing; null goes back to the hand step's frame. Saves carry what is on."""
    reference, step, threshold = _reference(scenes, 0.01)
    with serve(scenes, "ct_like.xml", 32, state_path=False) as v:
        info = api(v, "api/state").json()
        assert info["switches_tolerance"] is True and info["tolerates"] is False
        assert info["state"]["render"]["tolerance"] is None
        hand = info["state"]["render"]["step_size"]
        r = render(v)
        assert r.status == 200 and float(r.headers["X-Step-Size"]) == hand
        off = decode_png(r.body)
        r = render(v, {"render": {"tolerance": 0.01}})
        assert r.status == 200, r.body
        on = decode_png(r.body)
        np.testing.assert_array_equal(on, reference)
        assert not np.array_equal(on, off)
        chosen = values(v)["values"]["integrator"]
        assert chosen == {"tolerance": pytest.approx(0.01), "step_size": step, "opacity_threshold": threshold}
        assert float(r.headers["X-Step-Size"]) == step != hand
        info = api(v, "api/state").json()
        assert (info["tolerates"], info["marches"], info["state"]["render"]["tolerance"]) == (True, False, 0.01)
        assert info["state"]["render"]["step_size"] == hand              # kept for the way back
        r = render(v, {"render": {"tolerance": 0.03}})
        assert r.status == 200 and r.headers["X-Kernels-Compiled"] == "0"
        assert values(v)["values"]["integrator"]["step_size"] > step
        shown = decode_png(r.body)
        assert api(v, "api/save", "POST", {"path": "switched-on.xml"}).status == 200
        r = render(v, {"render": {"tolerance": None}})
        assert r.status == 200, r.body
        np.testing.assert_array_equal(decode_png(r.body), off)
        assert values(v)["values"]["integrator"] == {"step_size": hand, "jitter": False}
        assert api(v, "api/state").json()["marches"] is True
        assert render(v, {"render": {"step_size": 2 * hand}}).headers["X-Kernels-Compiled"] == "0"
        assert api(v, "api/save", "POST", {"path": "switched-off.xml"}).status == 200
        off2 = decode_png(render(v).body)
    on_xml = open(os.path.join(scenes, "switched-on.xml")).read()
    assert '<float name="tolerance" value="0.03"' in on_xml
    assert not any(f'name="{name}"' in on_xml for name in ("step_size", "opacity_threshold", "jitter"))
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "switched-on.xml")))), shown)
    off_xml = open(os.path.join(scenes, "switched-off.xml")).read()
    assert 'name="tolerance"' not in off_xml and f'<float name="step_size" value="{2 * hand!r}"' in off_xml
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "switched-off.xml")))), off2)


def test_a_tolerance_the_scene_refuses_is_a_400_naming_it(scenes):
    """What raymarch refuses with a tolerance (a shaded preset, mode mip, a tolerance
    below the scene's float32 floor) is a 400 naming render.tolerance when the
    tolerance is switched on, and naming the mode or the preset when they are switched
    while it is on; the scene and the state before stay."""
    def refused(state, parameter, message):
        before = api(v, "api/state").json()["state"]
        r = render(v, state)
        assert r.status == 400 and r.json()["parameter"] == parameter, r.body
        assert message in r.json()["error"] and "\n" not in r.json()["error"], r.json()["error"]
        assert "Traceback" not in r.json()["error"] and "mitvol-view-" not in r.json()["error"]
        assert api(v, "api/state").json()["state"] == before

    with serve(scenes, "ct_like.xml", 32, state_path=False) as v:
        off = decode_png(render(v).body)
        for bad, message in ((1.5, "render.tolerance = 1.5 is invalid: expected a number in (0, 1), or null (off)"),
                             ("0.01", 'render.tolerance = "0.01" is invalid'),
                             (1e-6, "expected a tolerance this scene takes: raymarch: tolerance = 1e-06 is invalid: "
                                    "expected a value in [1e-05, 1)"),
                             (1e-4, "below its float32 floor")):
            refused({"render": {"tolerance": bad}}, "render.tolerance", message)
        np.testing.assert_array_equal(decode_png(render(v).body), off)       # the scene before
        assert render(v, {"transfer": {"preset": "mr-default"}}).status == 200      # shaded
        refused({"render": {"tolerance": 0.01}}, "render.tolerance", "bounds unshaded media")
        assert render(v, {"transfer": {"preset": None}, "mode": {"name": "mip"}}).status == 200
        refused({"render": {"tolerance": 0.01}}, "render.tolerance",
                'render.tolerance = 0.01 is invalid: expected a tolerance this scene takes: raymarch: tolerance = '
                '0.01 chooses the step of mode = "composite", integration = "midpoint": found mode = "mip"')
        r = render(v, {"mode": {"name": "composite"}, "render": {"tolerance": 0.01}})
        assert r.status == 200, r.body
        on = decode_png(r.body)
        # With the tolerance on, a mode or a shaded preset is refused by its own name
        refused({"mode": {"name": "mip"}}, "mode.name", 'mode.name = "mip" is invalid: expected a combination '
                                                        "this scene takes: raymarch: tolerance = 0.01 chooses")
        refused({"transfer": {"preset": "mr-default"}}, "transfer.preset", "bounds unshaded media")
        r = render(v)
        assert r.status == 200 and r.headers["X-Kernels-Compiled"] == "0"
        np.testing.assert_array_equal(decode_png(r.body), on)


def test_saved_images_png_and_exr(viewer, scenes):
    state = {"render": {"width": 36, "height": 20}}
    shown = decode_png(render(viewer, state).body)
    for name in ("shot.png", "shot.exr"):
        r = api(viewer, "api/save", "POST", {"state": state, "path": name})
        assert r.status == 200 and r.json()["width"] == 36 and r.json()["height"] == 20
    png = np.array(mi.Bitmap(os.path.join(scenes, "shot.png")))
    np.testing.assert_array_equal(png, shown)
    exr = mi.Bitmap(os.path.join(scenes, "shot.exr"))
    assert list(exr.size()) == [36, 20]
    np.testing.assert_array_equal(srgb8(np.array(exr)), shown)
    assert not [f for f in os.listdir(scenes) if f.startswith("tmp")]


def test_saving_never_replaces_a_file_unless_asked(viewer, scenes):
    other = os.path.join(scenes, "marschner_lobb.xml")            # another scene of the folder
    before = open(other, "rb").read()
    r = api(viewer, "api/save", "POST", {"path": "marschner_lobb.xml"})
    assert r.status == 409
    assert r.json() == {"error": 'path = "marschner_lobb.xml" is refused: the file exists; expected another '
                                 'name, or "overwrite": true to replace it', "exists": True, "parameter": "path"}
    assert open(other, "rb").read() == before
    assert api(viewer, "api/save", "POST", {"path": "keep.png", "state": {"render": {"width": 20}}}).status == 200
    first = open(os.path.join(scenes, "keep.png"), "rb").read()
    r = api(viewer, "api/save", "POST", {"path": "keep.png", "state": {"render": {"width": 30}}})
    assert r.status == 409 and r.json()["exists"] is True
    assert open(os.path.join(scenes, "keep.png"), "rb").read() == first
    assert api(viewer, "api/save", "POST", {"path": "keep.png", "overwrite": "yes"}).status == 400
    r = api(viewer, "api/save", "POST", {"path": "keep.png", "overwrite": True,
                                          "state": {"render": {"width": 30, "height": RES}}})
    assert r.status == 200 and r.json()["width"] == 30
    assert list(mi.Bitmap(os.path.join(scenes, "keep.png")).size()) == [30, RES]
    assert not [f for f in os.listdir(scenes) if f.startswith(".keep.png")]       # no temporary left
    assert api(viewer, "api/save", "POST", {"path": "heterogeneous_box.xml", "overwrite": True}).status == 400


def test_two_saves_to_one_new_name_write_once(viewer, scenes):
    # Both pass the HTTP thread's check while the worker is busy; the worker, which
    # runs saves one at a time, refuses the second.
    service = viewer.service
    path = os.path.join(scenes, "raced.xml")
    with service._cond:
        first = service.submit_save(service.state, "scene", path)
        second = service.submit_save(service.state, "scene", path)
    assert first.wait(60)["path"] == path
    with pytest.raises(FileExistsError):
        second.wait(60)
    assert render(viewer).status == 200


# ---------------------------------------------------------------------- the token and the Origin

def test_the_url_carries_a_per_session_token(viewer, scenes):
    parts = urllib.parse.urlsplit(viewer.url)
    assert viewer.url.startswith(viewer.base_url) and parts.path == "/"
    assert urllib.parse.parse_qs(parts.query) == {"token": [viewer.token]}
    assert len(viewer.token) >= 40                                 # secrets.token_urlsafe(32)
    with mitvol.viewer.serve(os.path.join(scenes, "heterogeneous_box.xml"), defines={"res": str(RES)},
                             state_path=False, block=False, quiet=True) as other:
        assert other.token != viewer.token
        assert api(other, "api/state", token=viewer.token).status == 403   # one session's token only


@pytest.mark.parametrize("method,path,data", [
    ("GET", "api/state", None), ("GET", "api/values", None), ("POST", "api/render", {"state": {}}),
    ("POST", "api/save", {"path": "no-token.png"}), ("GET", "api/nothing", None)])
def test_requests_without_the_right_token_are_refused(viewer, scenes, method, path, data):
    renders = viewer.service.stats["renders"]
    # One character changed (a token starting with "x" got "x" back: 1 session in 64 passed
    # the right token as the wrong one), and the case changed
    one_off = ("y" if viewer.token[0] == "x" else "x") + viewer.token[1:]
    for token, why in (("", "token is missing"), (one_off, "token is wrong"),
                       (viewer.token.upper(), "token is wrong")):
        assert token != viewer.token
        r = api(viewer, path, method, data, token=token)
        assert r.status == 403, (token, r.body)
        assert r.json()["error"].startswith(f"{why}: expected the token of this session")
        assert viewer.token not in r.body.decode()
    assert viewer.service.stats["renders"] == renders
    assert not os.path.exists(os.path.join(scenes, "no-token.png"))
    # The token as a query parameter, as the printed address carries it (scripts, curl).
    r = request(f"{viewer.base_url}api/state?token={viewer.token}")
    assert r.status == 200


def test_the_page_and_its_assets_need_no_token(viewer):
    # They are the shipped files, the same for everyone; the page then sends the token.
    assert request(viewer.base_url).status == 200
    assert request(viewer.base_url + "static/viewer.js").status == 200
    assert request(viewer.base_url).headers["Referrer-Policy"] == "no-referrer"


@pytest.mark.parametrize("origin", ["http://attacker.example", "null", "http://127.0.0.1:1",
                                    "https://127.0.0.1:{port}", "http://localhost:{port}.attacker.example"])
def test_state_changing_requests_from_another_origin_are_refused(viewer, scenes, origin):
    origin = origin.format(port=viewer.port)
    renders = viewer.service.stats["renders"]
    for path, data in (("api/render", {"state": {"render": {"spp": 2}}}), ("api/save", {"path": "foreign.xml"})):
        r = api(viewer, path, "POST", data, headers={"Origin": origin})
        assert r.status == 403, (path, r.body)
        assert r.json()["error"].startswith(f"Origin = {json.dumps(origin)} is refused: expected this viewer's own")
    assert viewer.service.stats["renders"] == renders
    assert not os.path.exists(os.path.join(scenes, "foreign.xml"))


def test_requests_from_the_own_origin_pass(viewer):
    for host in (f"127.0.0.1:{viewer.port}", f"localhost:{viewer.port}"):
        r = api(viewer, "api/render", "POST", {"state": {}}, headers={"Origin": f"http://{host}", "Host": host})
        assert r.status == 200, r.body
    # Reading needs the token, not an Origin check (browsers send none on a same-origin GET).
    assert api(viewer, "api/state", headers={"Origin": "http://attacker.example"}).status == 200


# ---------------------------------------------------------------------- persistence and stop

def test_state_survives_a_restart(scenes):
    scene = os.path.join(scenes, "heterogeneous_box.xml")
    state_file = os.path.join(scenes, "heterogeneous_box.view.json")
    if os.path.exists(state_file):
        os.unlink(state_file)
    moved = {"camera": {"origin": [0.5, 2.9, 1.1]}, "render": {"width": 24, "height": 16, "jitter": False}}
    with mitvol.viewer.serve(scene, defines={"res": str(RES)}, block=False, quiet=True) as v:
        assert render(v, moved).status == 200
        assert render(v, {"camera": {"origin": [9.0, 9.0, 9.0]}}, preview=True).status == 200
        assert render(v, {"camera": {"origin": [0.5, 2.9, 1.1]}}).status == 200
    saved = json.load(open(state_file))
    assert saved["version"] == 1 and saved["state"]["camera"]["origin"] == [0.5, 2.9, 1.1]
    with mitvol.viewer.serve(scene, defines={"res": str(RES)}, block=False, quiet=True) as v:
        s = api(v, "api/state").json()["state"]
        assert s["camera"]["origin"] == [0.5, 2.9, 1.1]
        assert s["render"]["width"] == 24 and s["render"]["jitter"] is False
        assert decode_png(render(v).body).shape == (16, 24, 3)
    # A state file that no longer fits is ignored, with a warning, not fatal.
    with open(state_file, "w") as f:
        f.write('{"version": 1, "state": {"render": {"width": -5}}}')
    with pytest.warns(UserWarning, match="ignoring the saved state"):
        with mitvol.viewer.serve(scene, defines={"res": str(RES)}, block=False, quiet=True) as v:
            assert api(v, "api/state").json()["state"]["render"]["width"] == RES
    os.unlink(state_file)


def unwritable_state_paths(tmp_path):
    """State paths that cannot be written, also by root: a folder in the file's place,
    and a file in a folder's place; a read-only folder where that stops the user."""
    folder = tmp_path / "a-folder.view.json"
    folder.mkdir()
    (tmp_path / "a-file").write_text("")
    paths = [str(folder), str(tmp_path / "a-file" / "box.view.json")]
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        paths.append(str(locked / "box.view.json"))
    return paths


def test_a_state_file_that_cannot_be_written_fails_no_render_and_no_stop(scenes, tmp_path):
    scene = os.path.join(scenes, "heterogeneous_box.xml")
    for i, state_path in enumerate(unwritable_state_paths(tmp_path)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            v = mitvol.viewer.serve(scene, defines={"res": str(RES)}, state_path=state_path,
                                    block=False, quiet=True)
            try:
                for k in range(3):
                    r = render(v, {"camera": {"origin": [2.2, 1.8 - 0.2 * k, 2.6]}})
                    assert r.status == 200, (state_path, r.body)
                assert api(v, "api/save", "POST", {"path": f"state-{i}.png"}).status == 200
                info = api(v, "api/state").json()["state_file"]
                assert info["path"] == state_path
                assert info["error"].startswith(f"state file {state_path} is not written: ")
            finally:
                v.stop()                      # does not raise
            v.stop()
        written = [str(w.message) for w in caught if "is not written" in str(w.message)]
        assert len(written) == 1, (state_path, written)           # reported once
        assert "what you set is not kept once the viewer stops" in written[0]


def test_stop_is_clean(scenes):
    v = mitvol.viewer.serve(os.path.join(scenes, "heterogeneous_box.xml"), defines={"res": str(RES)},
                            state_path=False, block=False, quiet=True)
    port = v.port
    assert render(v).status == 200
    # Requests waiting when the viewer stops are answered, not left hanging.
    service = v.service
    t1 = service.submit_render(service.state)
    t2 = service.submit_render(service.state)
    v.stop()
    for t in (t1, t2):
        try:
            t.wait(5)
        except (Superseded, ServiceStopped):
            pass
    assert not service._worker.is_alive()
    with pytest.raises(ServiceStopped):
        service.submit_render(service.state)
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    v.stop()       # twice is harmless


def test_command_line_view_prints_the_address_and_stops_on_interrupt(scenes):
    scene = os.path.join(scenes, "heterogeneous_box.xml")
    proc = subprocess.Popen([sys.executable, "-m", "mitvol.cli", "view", scene, "-D", f"res={RES}", "--no-state"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line[line.index("http://"):].split()[0]
        parts = urllib.parse.urlsplit(url)
        token = urllib.parse.parse_qs(parts.query)["token"][0]
        v = types.SimpleNamespace(base_url=f"http://{parts.netloc}/", token=token)
        assert request(url).status == 200 and b"mitvol view" in request(url).body      # the page, as printed
        assert api(v, "api/state", token="").status == 403
        assert api(v, "api/state").json()["scene"] == "heterogeneous_box.xml"
        assert render(v, {}).status == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not os.path.exists(os.path.join(scenes, "heterogeneous_box.view.json"))


def run_view(*args):
    return subprocess.run([sys.executable, "-m", "mitvol.cli", "view", *args, "--no-state"],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("args,message", [
    (["{readme}"], "mitvol: view: scene_path = '{readme}' is invalid: it is not XML (not well-formed (invalid "
                   "token): line 1, column 1); expected a Mitsuba XML scene file"),
    (["{scene}", "-D", "res=abc"], "with -D res=abc does not load: "),
    (["{scene}", "-D", "nosuch=1"], "mitvol: view: -D nosuch=1 is invalid: scene heterogeneous_box.xml has no "
                                    "parameter $nosuch; expected one of its parameters (integrator, res, spp)"),
    (["{scene}", "-D", "res=0"], "its film is 0×0 pixels at 4 samples per pixel (check its -D values); "
                                 "expected at least one pixel a side"),
    (["{scene}", "--variant", "scalar_rgb"], "--variant 'scalar_rgb' is invalid: expected a JIT variant"),
    (["{scene}", "--budget-ms", "0"], "mitvol: view: --budget-ms 0 is invalid: expected a positive number of "
                                      "milliseconds"),
])
def test_command_line_view_refuses_bad_input_in_one_line(scenes, args, message):
    readme = os.path.join(os.path.dirname(scenes), "README.md")
    with open(readme, "w") as f:
        f.write("# not a scene\n")
    scene = os.path.join(scenes, "heterogeneous_box.xml")
    args = [a.format(readme=readme, scene=scene) for a in args]
    result = run_view(*args)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert message.format(readme=readme) in lines[0]
    assert result.stdout == ""                             # never started serving


@pytest.mark.parametrize("res,spp,shown", [("5000", "1000", (2048, 256)), ("4", "1", (8, 1))])
def test_a_scene_beyond_the_limits_is_shown_within_them(scenes, res, spp, shown):
    # The viewer's own limits (2048 pixels a side, 256 samples, 8 pixels at least)
    # apply to the scene's film too: shown smaller or larger, not refused.
    service = RenderService(os.path.join(scenes, "heterogeneous_box.xml"), {"res": res, "spp": spp})
    try:
        r = service.state["render"]
        assert (r["width"], r["spp"]) == shown and r["height"] == r["width"]
        assert service.schema.validate(service.state, service.default_state) == service.state
    finally:
        service.stop()


def test_serve_refuses_a_scene_that_does_not_load_with_a_value_error(scenes):
    scene = os.path.join(scenes, "heterogeneous_box.xml")
    with pytest.raises(ValueError, match=r"with -D res=abc does not load: .*could not parse integer value \"abc\""):
        mitvol.viewer.serve(scene, defines={"res": "abc"}, block=False, quiet=True, state_path=False)
    with pytest.raises(ValueError, match=r"^scene_path = .* is invalid: it is not XML"):
        mitvol.viewer.serve(os.path.join(scenes, "data", "blobs_32.vol"), block=False, quiet=True)


def test_schema_messages_name_parameter_value_and_expectation(viewer):
    schema = viewer.service.schema
    with pytest.raises(StateError, match=r"^render.spp = 0 is invalid: expected an integer in \[1, 256\]$"):
        schema.validate({"render": {"spp": 0}}, viewer.service.state)
    with pytest.raises(StateError, match=r"camera.fov = \"wide\" is invalid: expected a number in \[1, 170\]"):
        schema.validate({"camera": {"fov": "wide"}}, viewer.service.state)


def test_kernel_history_flag_is_restored():
    # The worker records kernels in its own scope only.
    assert not dr.flag(dr.JitFlag.KernelHistory)


# ---------------------------------------------------------------------- the transfer function

@pytest.fixture(scope="module")
def classified(scenes):
    with serve(scenes, "marschner_lobb.xml", RES, state_path=False) as v:
        yield v


def test_transfer_state_comes_from_the_scene(classified):
    info = api(classified, "api/state").json()
    t = info["state"]["transfer"]
    expected = {"kind": "threecolour", "low": [0.1, 0.2, 0.9], "mid": [1.0, 0.75, 0.3], "high": [0.9, 0.15, 0.1],
                "mid_position": 0.5, "opacity": [[0.0, 0.0], [0.45, 0.0], [0.5, 1.0], [0.55, 0.0], [1.0, 0.0]],
                "scale": 40.0, "classification": "post", "shading": False, "preset": None}
    assert t == expected
    editor = info["transfer"]
    assert editor["classifications"] == ["post", "pre"]
    assert editor["kind"] == "threecolour" and editor["unit"] == "extinction"
    assert editor["range"] == [0.0, 255.0]
    assert len(editor["histogram"]) == 128 and sum(editor["histogram"]) == 41 ** 3


def test_transfer_changes_reach_the_plugin_and_compile_no_kernel(classified):
    first = decode_png(render(classified).body)
    warm_levels(classified)
    changes = [{"mid_position": 0.3}, {"low": "#ff0000"}, {"high": [0.0, 1.0, 0.2]},
               {"opacity": [[0.0, 0.0], [0.4, 0.0], [0.5, 2.0], [0.6, 0.0], [1.0, 0.0]]}, {"scale": 15.0}]
    for change in changes:
        for preview in (True, False):
            r = render(classified, {"transfer": change}, preview)
            assert r.status == 200
            assert r.headers["X-Kernels-Compiled"] == "0", change      # Dr.Jit's kernel history, server side
    t = values(classified)["values"]["transfer"]
    assert t["mid_position"] == pytest.approx(0.3)
    assert t["low"] == [1.0, 0.0, 0.0]
    assert t["high"] == pytest.approx([0.0, 1.0, 0.2])
    assert t["opacity_positions"] == pytest.approx([0.0, 0.4, 0.5, 0.6, 1.0])
    assert t["opacity_values"] == pytest.approx([0.0, 0.0, 2.0, 0.0, 0.0])
    assert t["scale"] == 15.0
    assert not np.array_equal(decode_png(render(classified).body), first)


def test_transfer_saved_scene_renders_the_shown_image(classified, scenes):
    state = {"transfer": {"mid_position": 0.42, "mid": "#20a0f0", "scale": 25.0,
                          "opacity": [[0.0, 0.0], [0.3, 0.0], [0.5, 1.5], [0.7, 0.2], [1.0, 0.0]]},
             "render": {"width": 40, "height": 40}}
    shown = decode_png(render(classified, state).body)
    r = api(classified, "api/save", "POST", {"state": state, "path": "ml-viewed.xml"})
    assert r.status == 200
    text = open(os.path.join(scenes, "ml-viewed.xml")).read()
    assert '<float name="mid_position" value="0.42" />' in text
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "ml-viewed.xml")))), shown)


BAD_TRANSFERS = [
    ({"low": "#12345"}, 'transfer.low = "#12345" is invalid: expected a colour "#rrggbb" or three linear RGB'),
    ({"low": "#gg0000"}, "transfer.low"),
    ({"mid": "red"}, "transfer.mid"),
    ({"high": [1, 0]}, "transfer.high"),
    ({"high": [1, 0, -0.5]}, "transfer.high"),
    ({"mid_position": 1.5}, "transfer.mid_position = 1.5 is invalid: expected a number in [0, 1]"),
    ({"mid_position": "0.5"}, "transfer.mid_position"),
    ({"scale": -1}, "transfer.scale"),
    ({"opacity": [[0.5, 1], [0.2, 0]]}, "transfer.opacity"),                  # not sorted
    ({"opacity": [[0.5, 1], [0.5, 0], [0.5, 2]]}, "transfer.opacity"),        # three at one position
    ({"opacity": [[0, 0], [1.5, 1]]}, "transfer.opacity"),
    ({"opacity": [[0, -1]]}, "transfer.opacity"),
    ({"opacity": []}, "transfer.opacity"),
    ({"opacity": [[i / 99, 0] for i in range(100)]}, "transfer.opacity"),     # too many points
    ({"kind": "colourmap"}, 'transfer.kind = "colourmap" is invalid: expected "threecolour"'),
    ({"gamma": 2}, "transfer.gamma"),
    ({"classification": "mid"}, 'transfer.classification = "mid" is invalid: expected "post" or "pre"'),
    ("red", "transfer"),
]


@pytest.mark.parametrize("change,message", BAD_TRANSFERS, ids=[m.split(" ")[0] + str(i)
                                                                 for i, (_, m) in enumerate(BAD_TRANSFERS)])
def test_bad_transfer_input_is_refused(classified, change, message):
    before = values(classified)["values"]["transfer"]
    r = render(classified, {"transfer": change})
    assert r.status == 400 and message in r.json()["error"], r.body
    assert render(classified).status == 200
    assert values(classified)["values"]["transfer"] == before


def test_classification_order_switch_reloads_and_renders_as_saved(classified, scenes):
    base = {"render": {"width": 40, "height": 40}, "transfer": {"scale": 40.0, "classification": "post"}}
    post = decode_png(render(classified, base).body)
    start = api(classified, "api/state").json()["state"]
    r = render(classified, {**base, "transfer": {"classification": "pre"}})
    assert r.status == 200
    pre = decode_png(r.body)
    assert values(classified)["values"]["transfer"]["classification"] == "pre"
    assert not np.array_equal(pre, post)                       # interpolated colours differ
    assert np.abs(pre.astype(int) - post.astype(int)).mean() < 20    # but it is the same volume
    # The camera and the transfer function still change without a kernel.
    for change in ({"camera": {"origin": [2.0, 2.0, 2.4]}}, {"transfer": {"mid_position": 0.35}}):
        r = render(classified, change)
        assert r.status == 200 and r.headers["X-Kernels-Compiled"] == "0", change
    shown = decode_png(render(classified).body)
    assert api(classified, "api/save", "POST", {"path": "ml-pre.xml"}).status == 200
    text = open(os.path.join(scenes, "ml-pre.xml")).read()
    assert '<string name="classification" value="pre" />' in text
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "ml-pre.xml")))), shown)
    # Back to post: Dr.Jit's cache still has that kernel.
    r = render(classified, start)
    assert r.status == 200 and r.headers["X-Kernels-Compiled"] == "0"
    np.testing.assert_array_equal(decode_png(r.body), post)


def test_transfer_function_survives_a_restart(scenes):
    scene = os.path.join(scenes, "marschner_lobb.xml")
    state_file = os.path.join(scenes, "marschner_lobb.view.json")
    change = {"transfer": {"mid_position": 0.31, "high": [0.2, 0.9, 0.1],
                           "opacity": [[0.0, 0.0], [0.5, 2.5], [1.0, 0.0]]}}
    with mitvol.viewer.serve(scene, defines={"res": str(RES)}, block=False, quiet=True) as v:
        shown = decode_png(render(v, change).body)
    with mitvol.viewer.serve(scene, defines={"res": str(RES)}, block=False, quiet=True) as v:
        t = api(v, "api/state").json()["state"]["transfer"]
        assert t["mid_position"] == 0.31 and t["high"] == [0.2, 0.9, 0.1]
        assert t["opacity"] == [[0.0, 0.0], [0.5, 2.5], [1.0, 0.0]]
        np.testing.assert_array_equal(decode_png(render(v).body), shown)
        assert values(v)["values"]["transfer"]["mid_position"] == pytest.approx(0.31)
    os.unlink(state_file)


def test_shading_switch_edits_the_scene_and_reloads_it(scenes):
    import mitvol.viewer.transfer as transfer
    scene = os.path.join(scenes, "marschner_lobb.xml")
    with mitvol.viewer.serve(scene, defines={"res": "40"}, block=False, quiet=True, state_path=False) as v:
        info = api(v, "api/state").json()
        assert info["transfer"]["shading"] is True and info["state"]["transfer"]["shading"] is False
        plain = decode_png(render(v).body)
        medium = v.service.transfer.medium
        r = render(v, {"transfer": {"shading": True}})
        assert r.status == 200
        shaded = decode_png(r.body)
        assert v.service.transfer.medium is not medium               # loaded anew
        assert values(v)["values"]["transfer"]["shading"] is True
        assert not np.array_equal(shaded, plain)
        assert api(v, "api/save", "POST", {"path": "ml-shaded.xml"}).status == 200
        saved = os.path.join(scenes, "ml-shaded.xml")
        assert f'<{transfer.SHADING_TAG} type="blinn_phong" name="shading" />' in open(saved).read()
        np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(saved))), shaded)
        assert render(v, {"transfer": {"shading": "on"}}).status == 400
        r = render(v, {"transfer": {"shading": False}})
        np.testing.assert_array_equal(decode_png(r.body), plain)
        assert api(v, "api/save", "POST", {"path": "ml-plain.xml"}).status == 200
        assert "blinn_phong" not in open(os.path.join(scenes, "ml-plain.xml")).read()


def test_the_histogram_comes_with_the_datas_percentiles(classified):
    import mitvol.viewer.transfer as transfer
    info = api(classified, "api/state").json()["transfer"]
    data = np.fromfile(os.path.join(os.path.dirname(__file__), "..", "scenes", "data",
                                    "marschner_lobb_41x41x41_uint8.raw"), np.uint8).astype(np.float64)
    expected = np.percentile(data / 255.0, transfer.PERCENTILES)
    assert list(info["percentiles"]) == [str(q) for q in transfer.PERCENTILES]
    assert list(info["percentiles"].values()) == pytest.approx(expected.tolist(), abs=1e-7)
    assert info["colour_points"] is True


@pytest.fixture(scope="module")
def piecewise(scenes):
    with serve(scenes, "tf_piecewise.xml", 32, state_path=False) as v:
        yield v


def test_piecewise_colour_points_are_state_reach_the_plugin_and_are_saved(piecewise, scenes):
    t = api(piecewise, "api/state").json()["state"]["transfer"]
    assert t["colour"] == [[0.0, 0.0, 0.0, 0.0], [0.3, 0.8, 0.3, 0.2], [0.5, 0.95, 0.92, 0.85],
                           [0.75, 1.0, 0.8, 0.1], [1.0, 1.0, 0.95, 0.3]]
    before = decode_png(render(piecewise).body)
    colour = [[0.0, 0.0, 0.0, 0.0], [0.4, 0.1, 0.9, 0.2], [0.5, 0.95, 0.92, 0.85], [1.0, 1.0, 0.2, 0.1]]
    shown = decode_png(render(piecewise, {"transfer": {"colour": colour}}).body)
    assert not np.array_equal(shown, before)
    assert values(piecewise)["values"]["transfer"]["colour"] == colour      # read back as float32, shortest digits
    assert api(piecewise, "api/save", "POST", {"path": "pw-viewed.xml"}).status == 200
    text = open(os.path.join(scenes, "pw-viewed.xml")).read()
    assert '<string name="colour" value="0.0 0.0 0.0 0.0, 0.4 0.1 0.9 0.2, 0.5 0.95 0.92 0.85, 1.0 1.0 0.2 0.1" />' in text
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "pw-viewed.xml")))), shown)


@pytest.mark.parametrize("colour,message", [
    ([[0.5, 1, 0, 0], [0.2, 0, 1, 0]], "transfer.colour = [[0.5, 1, 0, 0], [0.2, 0, 1, 0]] is invalid: expected "
                                       "1 to 64 points [u, r, g, b] with u in [0, 1] non-decreasing"),
    ([[0, 1, 0]], "transfer.colour"),
    ([[0, 1, 0, -1]], "transfer.colour"),
    ([], "transfer.colour"),
    ("red", "transfer.colour"),
])
def test_bad_colour_points_are_refused_by_name(piecewise, colour, message):
    r = render(piecewise, {"transfer": {"colour": colour}})
    assert r.status == 400 and message in r.json()["error"], r.body


def test_a_threecolour_function_has_no_colour_points_to_send(classified):
    r = render(classified, {"transfer": {"colour": [[0, 1, 1, 1]]}})
    assert r.status == 400 and r.json()["error"].startswith("transfer.colour = [[0, 1, 1, 1]] is invalid: expected "
                                                            "one of")


# ---------------------------------------------------------------------- mode, window, iso-surface, cuts

@pytest.fixture(scope="module")
def marched(scenes):
    """The Marschner–Lobb scene for mode and cut edits (each new mode loads the scene anew)."""
    with serve(scenes, "marschner_lobb.xml", 32, state_path=False) as v:
        yield v


def test_mode_and_cut_state_comes_from_the_scene(marched, scenes):
    info = api(marched, "api/state").json()
    assert info["state"]["mode"] == {"name": "composite", "window_min": 0.0, "window_max": 1.0, "attenuation": 0.05,
                                     "iso_value": 127.5, "iso_colour": [1.0, 1.0, 1.0], "iso_opacity": 1.0}
    assert info["state"]["clip"] == {"crop_min": [0.0, 0.0, 0.0], "crop_max": [1.0, 1.0, 1.0], "plane": False,
                                     "plane_point": [0.0, 0.0, 0.0], "plane_normal": [1.0, 0.0, 0.0]}
    assert info["modes"]["modes"] == ["composite", "mip", "minip", "average", "attenuated_mip", "additive", "iso"]
    assert info["modes"]["value_range"] == [0.0, 1.0] and info["modes"]["data_range"] == [0.0, 255.0]
    # A scene under volpath has no modes or cuts to edit.
    with mitvol.viewer.serve(os.path.join(scenes, "heterogeneous_box.xml"), state_path=False, block=False,
                             quiet=True, defines={"res": "16", "integrator": "volpath"}) as v:
        info = api(v, "api/state").json()
        assert "mode" not in info["state"] and "clip" not in info["state"] and "modes" not in info
        r = render(v, {"mode": {"name": "mip"}})
        assert r.status == 400 and r.json()["error"].startswith('mode = {"name": "mip"} is invalid: expected one '
                                                                "of the sections")


def test_each_mode_and_cut_control_reaches_the_integrator(marched):
    base = decode_png(render(marched).body)
    seen = {}
    for change, expected in [
            ({"mode": {"name": "mip", "window_min": 0.2, "window_max": 0.9}},
             {"mode": "mip", "window_min": 0.2, "window_max": 0.9}),
            ({"mode": {"name": "attenuated_mip", "attenuation": 0.3}}, {"mode": "attenuated_mip", "attenuation": 0.3}),
            ({"mode": {"name": "iso", "iso_value": 100.0, "iso_colour": "#ff8000", "iso_opacity": 0.6}},
             {"mode": "iso", "iso_value": 100.0, "iso_colour": [1.0, 0.21586, 0.0], "iso_opacity": 0.6}),
            ({"clip": {"crop_min": [0.1, 0.2, 0.0], "crop_max": [0.9, 1.0, 0.7]}},
             {"crop_min": [0.1, 0.2, 0.0], "crop_max": [0.9, 1.0, 0.7]}),
            ({"clip": {"plane": True, "plane_point": [0.2, 0.0, 0.1], "plane_normal": [-1.0, 0.5, 0.0]}},
             {"plane_point": [0.2, 0.0, 0.1], "plane_normal": [-1.0, 0.5, 0.0]})]:
        r = render(marched, change)
        assert r.status == 200, r.body
        image = decode_png(r.body)
        held = values(marched)["values"]["modes"]
        for key, value in expected.items():
            assert held[key] == (pytest.approx(value, abs=1e-5) if key != "mode" else value), (change, key)
        state = api(marched, "api/state").json()["state"]
        for section, fields in change.items():
            for key, value in fields.items():
                if key != "iso_colour":
                    assert state[section][key] == value
        assert not any(np.array_equal(image, other) for other in [base, *seen.values()]), change
        seen[json.dumps(change)] = image
    # The plane off: the viewer's scene keeps a plane that cuts nothing (the image of no plane)
    r = render(marched, {"clip": {"plane": False}})
    assert api(marched, "api/state").json()["state"]["clip"]["plane"] is False
    off = decode_png(r.body)
    r = render(marched, {"clip": {"plane": True}})
    np.testing.assert_array_equal(decode_png(r.body), list(seen.values())[-1])
    assert not np.array_equal(off, decode_png(r.body))
    assert render(marched, api(marched, "api/state").json()["default"]).status == 200


BAD_MODES = [
    ({"mode": {"name": "xray"}}, 'mode.name = "xray" is invalid: expected one of "composite", "mip"'),
    ({"mode": {"name": 3}}, "mode.name = 3 is invalid"),
    ({"mode": {"window_min": 0.8, "window_max": 0.2}},
     "mode.window_max = 0.2 is invalid: expected a number above mode.window_min = 0.8"),
    ({"mode": {"window_min": float("inf")}}, "mode.window_min"),
    ({"mode": {"window_max": "1"}}, 'mode.window_max = "1" is invalid: expected a number'),
    ({"mode": {"iso_value": None}}, "mode.iso_value = null is invalid: expected a number"),
    ({"mode": {"iso_opacity": 1.5}}, "mode.iso_opacity = 1.5 is invalid: expected a number in [0, 1]"),
    ({"mode": {"iso_colour": "white"}}, 'mode.iso_colour = "white" is invalid: expected a colour'),
    ({"mode": {"attenuation": -1}}, "mode.attenuation = -1 is invalid: expected a number in [0, 1e+06]"),
    ({"mode": {"step": 1}}, "mode.step = 1 is invalid: expected one of"),
    ({"mode": "mip"}, 'mode = "mip" is invalid: expected an object'),
    ({"clip": {"crop_min": [0.5, 0.0, 0.0], "crop_max": [0.4, 1.0, 1.0]}},
     "clip.crop_min = [0.5, 0.0, 0.0] is invalid: expected clip.crop_min < clip.crop_max on every axis"),
    ({"clip": {"crop_max": [1.0, 1.0, 0.0]}}, "clip.crop_max = [1.0, 1.0, 0.0] is invalid: expected clip.crop_min <"),
    ({"clip": {"crop_max": [1.2, 1.0, 1.0]}}, "clip.crop_max = [1.2, 1.0, 1.0] is invalid: expected three numbers "
                                              "in [0, 1]"),
    ({"clip": {"crop_min": [0, 0]}}, "clip.crop_min = [0, 0] is invalid"),
    ({"clip": {"plane": "on"}}, 'clip.plane = "on" is invalid: expected true or false'),
    ({"clip": {"plane_normal": [0, 0, 0]}}, "clip.plane_normal = [0.0, 0.0, 0.0] is invalid: expected a non-zero"),
    ({"clip": {"plane_point": [0, 0, 1e30]}}, "clip.plane_point = [0, 0, 1e+30] is invalid: expected three numbers"),
    ({"clip": {"planes": []}}, "clip.planes = [] is invalid: expected one of"),
]


@pytest.mark.parametrize("change,message", BAD_MODES,
                         ids=[m.split(" ")[0] + str(i) for i, (_, m) in enumerate(BAD_MODES)])
def test_bad_mode_or_cut_is_refused_by_name_and_changes_nothing(marched, change, message):
    assert render(marched, {"mode": {"name": "mip"}, "clip": {"crop_min": [0.1, 0.0, 0.0]}}).status == 200
    before, held = api(marched, "api/state").json()["state"], values(marched)["values"]["modes"]
    r = render(marched, change)
    assert r.status == 400 and message in r.json()["error"], r.body
    assert r.json()["parameter"].split(".")[0] in ("mode", "clip")
    assert api(marched, "api/state").json()["state"] == before
    assert render(marched).status == 200
    assert values(marched)["values"]["modes"] == held


def test_mode_and_cut_edits_compile_no_kernel_and_a_revisited_mode_nothing(marched):
    """X-Kernels-Compiled counts the kernels the process did not hold (compiled or from
    the disk cache), as conftest.new_kernels does, from Dr.Jit's kernel history."""
    def compiled(change):
        r = render(marched, change)
        assert r.status == 200, r.body
        return int(r.headers["X-Kernels-Compiled"])

    compiled({"mode": {"name": "composite"}})
    first = {}
    for mode, edits in [
            ("mip", [{"mode": {"window_min": 0.3}}, {"mode": {"window_max": 0.8}},
                     {"clip": {"crop_min": [0.2, 0.1, 0.0]}}, {"clip": {"crop_max": [0.9, 0.8, 1.0]}},
                     {"clip": {"plane": True}}, {"clip": {"plane_point": [0.1, 0.2, 0.0]}},
                     {"clip": {"plane_normal": [0.0, -1.0, 0.3]}}, {"clip": {"plane": False}}]),
            ("iso", [{"mode": {"iso_value": 90.0}}, {"mode": {"iso_colour": [0.2, 0.9, 0.4]}},
                     {"mode": {"iso_opacity": 0.4}}, {"clip": {"crop_max": [0.7, 0.8, 1.0]}},
                     {"clip": {"plane": True, "plane_normal": [1.0, 1.0, 0.0]}}]),
            ("composite", [{"transfer": {"mid_position": 0.4}}, {"clip": {"crop_min": [0.0, 0.3, 0.1]}},
                           {"clip": {"plane_point": [-0.2, 0.0, 0.0]}}])]:
        first[mode] = compiled({"mode": {"name": mode}})       # a first visit may compile (once)
        for edit in edits:
            assert compiled(edit) == 0, (mode, edit)
    assert first["mip"] <= 1 and first["iso"] <= 1
    # Revisits, after the values changed in other modes: Dr.Jit's cache has each mode
    for mode in ("mip", "iso", "composite", "mip"):
        assert compiled({"mode": {"name": mode}}) == 0, mode


def test_saved_scene_with_a_mode_crop_and_plane_renders_the_viewer_image(marched, scenes):
    for i, state in enumerate([
            {"mode": {"name": "mip", "window_min": 0.15, "window_max": 0.85},
             "clip": {"crop_min": [0.1, 0.2, 0.0], "crop_max": [0.9, 1.0, 0.8], "plane": True,
                      "plane_point": [0.1, 0.0, 0.0], "plane_normal": [-1.0, 0.2, 0.0]}},
            {"mode": {"name": "iso", "iso_value": 110.0, "iso_colour": [1.0, 0.5, 0.2], "iso_opacity": 0.7},
             "clip": {"plane": False}, "render": {"jitter": True, "spp": 2}},
            {"mode": {"name": "composite"}, "clip": {"crop_min": [0.0, 0.0, 0.0], "crop_max": [1.0, 1.0, 1.0]},
             "render": {"jitter": False, "spp": 1}}]):
        shown = decode_png(render(marched, state).body)
        path = os.path.join(scenes, f"ml-mode-{i}.xml")
        assert api(marched, "api/save", "POST", {"path": os.path.basename(path)}).status == 200
        text = open(path).read()
        mode = state["mode"]["name"]
        assert (f'<string name="mode" value="{mode}" />' in text) == (mode != "composite")
        assert ('name="crop_min"' in text) == (i < 2)             # only the cuts that cut are saved
        assert ('name="clip_normal_0"' in text) == (i == 0)
        np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(path))), shown)


# ---------------------------------------------------------------------- presets (issue 16)

def test_presets_that_fit_the_data_are_offered(classified, scenes):
    menu = api(classified, "api/state").json()["transfer"]["presets"]
    assert [p["name"] for p in menu] == ["ct-window", "mr-default", "mr-t1-brain"]    # 0-255: not HU
    with mitvol.viewer.serve(os.path.join(scenes, "first_run_ct.xml"), defines={"res": "24"},
                             state_path=False, block=False, quiet=True) as v:
        info = api(v, "api/state").json()
        # The scene's rescale (HU = 12 v - 1000) makes its data CT: the CT presets fit
        assert [p["name"] for p in info["transfer"]["presets"]] == \
            ["ct-bone", "ct-soft-tissue", "ct-lung", "ct-muscle", "ct-angio-mip", "ct-window"]
        t = info["state"]["transfer"]
        assert t["preset"] == "ct-bone" and t["shading"] is True      # the scene's own preset, which shades
        assert t == {**info["transfer"]["presets"][0]["state"], "classification": "post"}
        r = render(v, {"transfer": {"preset": None}})                  # it has no other function
        assert r.status == 400 and r.json()["error"].startswith('transfer.preset = null is invalid: expected one '
                                                                'of "ct-bone"')


def test_a_preset_sets_the_function_scale_and_shading_and_is_saved(classified, scenes):
    own = decode_png(render(classified, {"render": {"width": 32, "height": 32}}).body)
    start = api(classified, "api/state").json()["state"]
    r = render(classified, {"transfer": {"preset": "mr-default"}})
    assert r.status == 200
    preset = decode_png(r.body)
    t = api(classified, "api/state").json()["state"]["transfer"]
    entries = mitvol.transfer.presets.build("mr-default", (0.0, 255.0), 2 / 41)
    assert t["kind"] == "piecewise" and t["preset"] == "mr-default" and t["shading"] is True
    assert t["scale"] == entries["scale"]
    assert [p[0] for p in t["opacity"]] == pytest.approx(
        [float(x.split()[0]) for x in entries["transfer_function"]["opacity"].split(",")])
    held = values(classified)["values"]["transfer"]
    assert held["kind"] == "piecewise" and held["shading"] is True
    assert not np.array_equal(preset, own)
    # Its own function is saved as the preset; an edited one in full. Both render as shown.
    assert api(classified, "api/save", "POST", {"path": "ml-preset.xml"}).status == 200
    text = open(os.path.join(scenes, "ml-preset.xml")).read()
    assert '<string name="preset" value="mr-default" />' in text and "transfer_function" not in text
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "ml-preset.xml")))), preset)
    edited = {"transfer": {"opacity": [[0.0, 0.0], [0.3, 0.0], [0.6, 0.4], [1.0, 0.8]], "shading": False}}
    r = render(classified, edited)
    assert r.status == 200 and api(classified, "api/state").json()["state"]["transfer"]["preset"] == "mr-default"
    shown = decode_png(r.body)
    assert api(classified, "api/save", "POST", {"path": "ml-preset-edited.xml"}).status == 200
    text = open(os.path.join(scenes, "ml-preset-edited.xml")).read()
    assert 'name="preset"' not in text and '<string name="opacity_unit" value="alpha" />' in text
    np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(os.path.join(scenes, "ml-preset-edited.xml")))),
                                  shown)
    # Bad names are refused by name, and nothing changes
    for bad in ("ct-bone", "bone", 3):
        r = render(classified, {"transfer": {"preset": bad}})
        assert r.status == 400 and r.json()["error"].startswith(f"transfer.preset = {json.dumps(bad)} is invalid: "
                                                                "expected one of null (the scene's own), "
                                                                '"ct-window"'), r.body
        assert api(classified, "api/state").json()["state"]["transfer"]["preset"] == "mr-default"
    # Back to the scene's own function: the image it had, with no new kernel
    r = render(classified, start)
    assert r.status == 200 and r.headers["X-Kernels-Compiled"] == "0"
    np.testing.assert_array_equal(decode_png(r.body), own)


def test_a_scene_object_keeps_its_mode_and_cuts_and_offers_no_presets(scenes):
    from mitvol.viewer.transfer import factory_for
    text = open(os.path.join(scenes, "marschner_lobb.xml")).read().replace(
        '<boolean name="jitter" value="false"/>',
        '<boolean name="jitter" value="false"/><string name="mode" value="mip"/>'
        '<vector name="crop_min" value="0.1, 0, 0"/>')
    path = os.path.join(scenes, "ml-object.xml")
    with open(path, "w") as f:
        f.write(text)
    service = RenderService(None, scene=mi.load_file(path, res="24"), transfer_factory=factory_for)
    try:
        s = service.state
        # Not loaded anew: no tolerance to switch on
        assert "tolerance" not in s["render"] and service.switches_tolerance is False
        with pytest.raises(StateError, match=r"render.tolerance = 0.01 is invalid"):
            service.schema.validate({"render": {"tolerance": 0.01}}, s)
        assert s["mode"]["name"] == "mip" and s["clip"]["crop_min"] == [0.1, 0.0, 0.0]
        assert service.modes.info()["modes"] == ["mip"] and service.modes.info()["plane"] is False
        service.render(s)
        for patch in ({"mode": {"window_min": 0.3}}, {"clip": {"crop_max": [0.8, 1.0, 1.0]}}):
            s = service.schema.validate(patch, s)
            assert service.render(s).compiled == 0, patch
        assert service.scene_values()["modes"]["crop_max"] == [0.8, 1.0, 1.0]
        for patch, message in [
                ({"mode": {"name": "iso"}}, 'mode.name = "iso" is invalid: expected one of "mip" (this scene: a '
                                            "scene object is not loaded anew)"),
                ({"clip": {"plane": True}}, "clip.plane = true is invalid: expected false: this scene object's"),
                ({"transfer": {"preset": "mr-default"}}, 'transfer.preset = "mr-default" is invalid: expected one '
                                                         "of null (the scene's own): this scene offers no presets")]:
            with pytest.raises(StateError) as e:
                service.schema.validate(patch, s)
            assert str(e.value).startswith(message)
    finally:
        service.stop()


def test_mode_cuts_and_preset_survive_a_restart(scenes):
    scene = os.path.join(scenes, "marschner_lobb.xml")
    state_file = os.path.join(scenes, "marschner_lobb.view.json")
    change = {"mode": {"name": "mip", "window_max": 0.7}, "transfer": {"preset": "mr-t1-brain"},
              "clip": {"crop_min": [0.0, 0.25, 0.0], "plane": True, "plane_normal": [0.0, 0.0, -1.0]}}
    with mitvol.viewer.serve(scene, defines={"res": "24"}, block=False, quiet=True) as v:
        r = render(v, change)
        assert r.status == 200, r.body
        shown = decode_png(r.body)
    with mitvol.viewer.serve(scene, defines={"res": "24"}, block=False, quiet=True) as v:
        s = api(v, "api/state").json()["state"]
        assert s["mode"]["name"] == "mip" and s["mode"]["window_max"] == 0.7
        assert s["transfer"]["preset"] == "mr-t1-brain" and s["clip"]["crop_min"] == [0.0, 0.25, 0.0]
        np.testing.assert_array_equal(decode_png(render(v).body), shown)
    os.unlink(state_file)


def test_a_posed_volume_is_offered_no_plane_and_no_iso_surface(scenes):
    # raymarch's pose (pose_rotation, pose_translation) takes no world-space clipping
    # plane and no lit iso-surface: the viewer adds no plane 0 and offers neither.
    text = open(os.path.join(scenes, "marschner_lobb.xml")).read().replace(
        '<boolean name="jitter" value="false"/>',
        '<boolean name="jitter" value="false"/><vector name="pose_rotation" value="0, 0, 0.4"/>')
    path = os.path.join(scenes, "ml-posed.xml")
    with open(path, "w") as f:
        f.write(text)
    with mitvol.viewer.serve(path, defines={"res": "24"}, state_path=False, block=False, quiet=True) as v:
        info = api(v, "api/state").json()
        assert "iso" not in info["modes"]["modes"] and info["modes"]["plane"] is False and info["modes"]["crop"]
        r = render(v, {"mode": {"name": "mip"}, "clip": {"crop_max": [0.7, 1.0, 1.0]}})
        assert r.status == 200, r.body
        assert values(v)["values"]["modes"]["crop_max"] == [0.7, 1.0, 1.0]
        assert "plane_point" not in values(v)["values"]["modes"]
        r = render(v, {"clip": {"plane": True}})
        assert r.status == 400 and "clip.plane = true is invalid: expected false: this scene's volume is posed" \
            in r.json()["error"]
        r = render(v, {"mode": {"name": "iso"}})
        assert r.status == 400 and "a posed volume takes no iso-surface" in r.json()["error"]
        shown = decode_png(render(v).body)
        # A lit preset: the pose refuses the scene loaded anew, and the scene before stays
        r = render(v, {"transfer": {"preset": "mr-default"}})
        assert r.status == 400 and r.json()["parameter"] == "transfer.preset"
        assert r.json()["error"].startswith('transfer.preset = "mr-default" is invalid: expected a combination this '
                                            "scene takes: raymarch: pose_rotation/pose_translation with a lit volume")
        assert api(v, "api/state").json()["state"]["transfer"]["preset"] is None
        np.testing.assert_array_equal(decode_png(render(v).body), shown)
        assert api(v, "api/save", "POST", {"path": "ml-posed-saved.xml"}).status == 200
        saved = os.path.join(scenes, "ml-posed-saved.xml")
        np.testing.assert_array_equal(srgb8(mi.render(mi.load_file(saved))), shown)
