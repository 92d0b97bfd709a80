"""The viewer's requests, whatever carries them: the web server's HTTP
(:mod:`.server`) and a notebook widget's comm channel (:mod:`.widget`) both check a
request and submit it here, so that both transports answer alike.

A request is a JSON object: a render ``{"state": {...}, "preview": bool, "view":
{"width": w, "height": h}, "level": k}`` or a save ``{"state": {...}, "path":
"name.png|.exr|.xml", "overwrite": bool}``. A refusal is a :class:`RequestError`
(or a :class:`.state.StateError`) whose message names the parameter, the value and
what was expected.
"""

from __future__ import annotations

import os
import re

from .refine import LEVELS
from .render import RenderService, ServiceStopped, Ticket
from .state import Schema, StateError, integer, shown_value

#: What a saved file may be, by extension.
SAVE_KINDS = {".png": "image", ".exr": "image", ".xml": "scene"}
#: Longest name of each part of a saved path, in bytes: the file system allows 255,
#: and the atomic writer's temporary name adds a prefix and a suffix to it.
MAX_NAME_BYTES = 200
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class RequestError(Exception):
    """A refused request: ``status`` (as HTTP would say it), a message for the user
    and, where one value is at fault, the ``parameter`` that holds it."""

    def __init__(self, message: str, status: int = 400, parameter: str | None = None, **fields):
        super().__init__(message)
        self.status = status
        self.parameter = parameter
        self.fields = fields


def path_refused(value, problem: str, expected: str, status: int = 400, **fields) -> RequestError:
    return RequestError(f"path = {shown_value(value)} is {problem}; expected {expected}", status, "path", **fields)


def exists_refused(value) -> RequestError:
    return path_refused(value, "refused: the file exists", 'another name, or "overwrite": true to replace it',
                        409, exists=True)


def output_path(value, folder: str, scene_path: str | None) -> str:
    """The absolute path to save to, from ``value`` relative to the scene's ``folder``.

    Refuses anything that would write outside that folder (``..``, absolute paths
    elsewhere, symbolic links out of it), a missing sub-folder, an unknown
    extension, names the file system cannot hold, a folder, and the scene file
    itself. Whether an existing file may be replaced is the caller's decision."""
    expected = f"a file name inside the scene's folder {folder} ending in {', '.join(SAVE_KINDS)}"
    if not isinstance(value, str) or not value.strip() or len(value) > 1024:
        raise path_refused(value, "invalid", expected)
    if _CONTROL.search(value):
        raise path_refused(value, "invalid: it holds a control character (a newline, a tab, NUL)", expected)
    if any(len(part.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES for part in re.split(r"[/\\]", value)):
        raise path_refused(value, f"invalid: a name in it is longer than {MAX_NAME_BYTES} bytes", expected)
    folder = os.path.realpath(folder)
    full = os.path.realpath(os.path.join(folder, value))
    if os.path.commonpath([folder, full]) != folder or full == folder:
        raise path_refused(value, "invalid: it lies outside the scene's folder", expected)
    if os.path.isdir(full):
        raise path_refused(value, "invalid: it is a folder", expected)
    if os.path.splitext(full)[1].lower() not in SAVE_KINDS:
        raise path_refused(value, "invalid: unknown extension", expected)
    if not os.path.isdir(os.path.dirname(full)):
        raise path_refused(value, "invalid: its folder does not exist", expected)
    if scene_path is not None and full == os.path.realpath(scene_path):
        raise path_refused(value, "invalid: it is the scene being viewed", "another name")
    if os.path.lexists(full) and not os.path.isfile(full):
        raise path_refused(value, "invalid: it exists and is not a regular file", expected)
    return full


def render_options(data: dict) -> tuple[bool, tuple[int, int] | None, int | None]:
    """``preview``, ``view`` and ``level`` of a render request, checked.

    ``view``: the size the image is shown at, in device pixels (the page's image
    area), within the viewer's image limits; ``level``: a refinement level to render
    at instead of the controller's choice (benchmarks, tests, scripts)."""
    preview = data.get("preview", False)
    if not isinstance(preview, bool):
        raise StateError("preview", preview, "true or false")
    view = data.get("view")
    if view is not None:
        if not isinstance(view, dict) or set(view) != {"width", "height"}:
            raise StateError("view", view, 'an object {"width": w, "height": h} (device pixels)')
        side = integer(8, Schema.MAX_SIDE)
        view = (side("view.width", view["width"]), side("view.height", view["height"]))
        if view[0] * view[1] > Schema.MAX_PIXELS:
            raise StateError("view.width × view.height", view[0] * view[1], f"at most {Schema.MAX_PIXELS} pixels")
    level = data.get("level")
    if level is not None:
        level = integer(0, len(LEVELS) - 1)("level", level)
    return preview, view, level


def merged_state(service: RenderService, data: dict, allowed: set[str]) -> dict:
    """The request's state merged onto the service's current one, checked; refuses
    keys the request does not have."""
    if not isinstance(data, dict):
        raise StateError("body", data, "a JSON object")
    for key in data:
        if key not in allowed:
            raise RequestError(f"{key} is not a parameter of this request: expected one of {sorted(allowed)}")
    return service.schema.validate(data.get("state", {}), service.state)


def state_info(service: RenderService) -> dict:
    """What the front end starts from: current and default state, limits, scene, the
    refinement's budget and levels, the editor's info."""
    info = {"state": service.state, "default": service.default_state,
            "limits": service.schema.limits(),
            "scene": service.scene_name,
            "folder": service.folder, "marches": service.marches, "tolerates": service.tolerates,
            "switches_tolerance": service.switches_tolerance,
            "extent": service.extent,
            "refine": service.refinement.info(), "saves_xml": service.document is not None}
    info["state_file"] = {"path": service.state_file.path, "error": service.state_file.error}
    if service.transfer is not None:
        info["transfer"] = service.transfer.info()
    if service.modes is not None:
        info["modes"] = service.modes.info()
    return info


def submit_render(service: RenderService, data: dict) -> Ticket:
    """Check a render request and queue it (newest wins)."""
    state = merged_state(service, data, {"state", "preview", "view", "level"})
    preview, view, level = render_options(data)
    return service.submit_render(state, preview, view, level)


def frame_meta(frame) -> dict:
    """What comes with a frame's PNG (the server's X- headers, the widget's message)."""
    return {"request": frame.seq, "render_ms": round(frame.render_ms, 1),
            "size": f"{frame.width}x{frame.height}", "preview": frame.preview, "level": frame.level,
            "spp": frame.plan.spp, "step": frame.plan.step_size, "compiled": frame.compiled}


class SaveRequest:
    """A checked save request: ``ticket`` is queued; :meth:`result` waits for it and
    answers as the front end expects (``relative``: the path from the scene's folder)."""

    def __init__(self, service: RenderService, data: dict):
        state = merged_state(service, data, {"state", "path", "overwrite"})
        self.value = data.get("path")
        self.path = output_path(self.value, service.folder, service.scene_path)
        overwrite = data.get("overwrite", False)
        if not isinstance(overwrite, bool):
            raise StateError("overwrite", overwrite, "true or false")
        kind = SAVE_KINDS[os.path.splitext(self.path)[1].lower()]
        if kind == "scene" and service.document is None:
            raise path_refused(self.value, "invalid: this view was made from a scene object, not a file, and "
                                           "there is no scene file to save", "a .png or .exr file name")
        # Another scene or image of the folder is the user's work: replaced only when
        # asked (the page asks the user first). Checked here for a quick answer and
        # again by the worker just before it writes, since saves queue.
        if not overwrite and os.path.lexists(self.path):
            raise exists_refused(self.value)
        self.service = service
        self.ticket = service.submit_save(state, kind, self.path, overwrite)

    def result(self, timeout: float) -> dict:
        try:
            result = self.ticket.wait(timeout)
        except ServiceStopped as e:
            raise RequestError(str(e), 503) from None
        except FileExistsError:
            raise exists_refused(self.value) from None
        except OSError as e:
            raise path_refused(self.value, f"not written: {e.strerror or e}", "a folder the viewer may write to",
                               500) from None
        result["relative"] = os.path.relpath(self.path, self.service.folder)
        return result
