"""The viewer inline in a Jupyter notebook: an anywidget over Jupyter's comm channel.

:func:`show` (``mitvol.show``) builds a :class:`RenderService` for a scene file or
a loaded ``mi.Scene`` and a :class:`ViewerWidget` whose front end is the viewer's
own (``static/viewer.js`` and the modules it imports, joined by
:mod:`.assets`), with a transport over the widget's messages instead of HTTP. The
messages carry the same requests as the web server's API and are checked and
answered by the same functions (:mod:`.api`), so the controls, their checks, the
newest-wins rule and the refinement are one implementation. Nothing listens on a
port: the browser talks to the kernel through the notebook server, which is what
makes it work with remote kernels (JupyterHub, a kernel over SSH).

The :class:`View` returned gives the notebook's code the current state
(``.state``, ``.update()``), the scene (``.scene``, ``.params``), the image
(``.image()``) and saving (``.save()``); it stops the render service, and with it
drops the scene, when it is closed, when it is garbage-collected, or when the
kernel exits.
"""

from __future__ import annotations

import copy
import functools
import os
import weakref

import anywidget
import mitsuba as mi
import traitlets

from .api import SAVE_KINDS, RequestError, SaveRequest, frame_meta, state_info, submit_render
from .assets import widget_css, widget_esm
from .refine import DEFAULT_BUDGET_MS, RefinementController
from .render import RenderService, ServiceStopped, Superseded
from .state import StateError, shown_value
from .transfer import factory_for

#: Longest the notebook's code waits for a render (seconds).
WAIT_S = 600.0


class ViewerWidget(anywidget.AnyWidget):
    """The front end: the viewer's modules as one ES module, its style sheet, and the
    height of the view in the notebook (CSS pixels; the width is the output's)."""

    _esm = widget_esm()
    _css = widget_css()
    height = traitlets.Int(520).tag(sync=True)


# ---------------------------------------------------------------------- messages

def _error_reply(reply: dict, e: Exception) -> dict:
    if isinstance(e, RequestError):
        status, fields = e.status, dict(e.fields, **({"parameter": e.parameter} if e.parameter else {}))
    elif isinstance(e, StateError):
        status, fields = 400, {"parameter": e.name}
    elif isinstance(e, ServiceStopped):
        status, fields = 503, {}
    else:
        status, fields = 500, {}
    message = str(e) if status != 500 else f"{type(e).__name__}: {e}"
    return {**reply, "status": status, "error": message, "json": {"error": message, **fields}}


def _frame_reply(send, reply: dict, ticket) -> None:
    frame, error = ticket.outcome()
    if isinstance(error, Superseded):
        send({**reply, "status": 409, "error": str(error), "superseded": True}, [])
    elif error is not None:
        send(_error_reply(reply, error), [])
    else:
        send({**reply, "status": 200, "meta": frame_meta(frame)}, [frame.png()])


def _save_reply(send, reply: dict, request: SaveRequest) -> None:
    try:
        send({**reply, "status": 200, "json": request.result(0)}, [])
    except Exception as e:          # answered to the front end, which shows it
        send(_error_reply(reply, e), [])


def handle_message(service: RenderService, send, content) -> None:
    """Answer one front-end request ``content`` through ``send(message, buffers)``:
    at once where it is refused, else when the render service has done it (in its
    worker thread: a frame is sent as soon as it is rendered)."""
    if not isinstance(content, dict):
        return
    reply = {"type": "reply", "id": content.get("id")}
    kind, body = content.get("type"), content.get("body") or {}
    try:
        if kind == "state":
            send({**reply, "status": 200, "info": state_info(service)}, [])
        elif kind == "render":
            ticket = submit_render(service, body)
            ticket.then(functools.partial(_frame_reply, send, reply))
        elif kind == "save":
            request = SaveRequest(service, body)
            request.ticket.then(lambda _: _save_reply(send, reply, request))
        else:
            raise RequestError(f"type = {shown_value(kind)} is invalid: expected state, render or save")
    except Exception as e:
        send(_error_reply(reply, e), [])


def _on_widget_message(service, widget, content, buffers):
    handle_message(service, widget.send, content)


# ---------------------------------------------------------------------- the notebook's object

def _release(service: RenderService, widget) -> None:
    """Stop the renderer (the scene goes with it) and close the widget's comm."""
    try:
        service.stop()
    finally:
        try:
            widget.close()
        except Exception:       # the kernel is going away: its comm is gone already
            pass


def _execution_count():
    try:
        from IPython import get_ipython
        shell = get_ipython()
        return None if shell is None else shell.execution_count
    except ImportError:
        return None


class View:
    """The viewer shown by :func:`show`, for the notebook's code.

    ``state``: what the view shows (camera, render settings, transfer function), a
    copy; ``update(...)``: change it (the view follows); ``scene`` and ``params``:
    the Mitsuba scene holding it at the saved size and its ``mi.traverse``;
    ``image()``: it rendered at the saved size; ``save(path)``: a PNG, EXR or the
    scene as XML; ``close()``: release the renderer now (else when this object is
    garbage-collected or the kernel exits)."""

    def __init__(self, service: RenderService, widget: ViewerWidget):
        self._service = service
        self.widget = widget
        self._shown_in = None
        self._finalizer = weakref.finalize(self, _release, service, widget)

    # ------------------------------------------------------------------ state

    @property
    def state(self) -> dict:
        return copy.deepcopy(self._service.state)

    @property
    def default_state(self) -> dict:
        return copy.deepcopy(self._service.default_state)

    def update(self, patch: dict | None = None, **sections) -> dict:
        """Merge ``patch`` and/or sections (``transfer={...}``, ``camera={...}``,
        ``render={...}``, ``mode={...}``, ``clip={...}``) onto the state, checked as the front end's requests are
        (a bad value raises ``ValueError`` naming it); the view shows the result.
        Returns the new state."""
        patch = {**(patch or {}), **sections}
        state = self._service.schema.validate(patch, self._service.state)
        self._service.set_state(state)
        self.widget.send({"type": "state", "state": state})
        return copy.deepcopy(state)

    def reset(self) -> dict:
        """Back to the scene's own state."""
        return self.update(self._service.default_state)

    # ------------------------------------------------------------------ the scene

    def _call(self, fn):
        return self._service.submit_call(self._service.state, fn).wait(WAIT_S)

    @property
    def scene(self) -> mi.Scene:
        """The scene, holding the current state at the saved size. It is the
        viewer's: it changes as the view is edited."""
        return self._call(lambda svc, state: (svc.apply(state, svc.plan(state)[0]), svc.scene)[1])

    @property
    def params(self) -> mi.SceneParameters:
        """``mi.traverse`` of :attr:`scene`: the plugins' values now."""
        return mi.traverse(self.scene)

    def image(self) -> mi.Bitmap:
        """The current state rendered at the saved size (linear RGB, float32): the
        pixels of a saved EXR, and of the view's refined frame at that size."""
        frame = self._call(lambda svc, state: svc.render(state))
        return mi.Bitmap(frame.rgb)

    def save(self, path, overwrite: bool = False) -> str:
        """Save the current image (``.png``, ``.exr``) or scene (``.xml``) to ``path``
        (relative to the working folder); an existing file only with ``overwrite``.
        Returns the absolute path."""
        full = os.path.abspath(os.fspath(path))
        kind = SAVE_KINDS.get(os.path.splitext(full)[1].lower())
        if kind is None:
            raise ValueError(f"path = {shown_value(os.fspath(path))} is invalid: unknown extension; expected "
                             f"a file name ending in {', '.join(SAVE_KINDS)}")
        if kind == "scene" and self._service.document is None:
            raise ValueError(f"path = {shown_value(os.fspath(path))} is invalid: this view was made from a scene "
                             "object, not a file, and there is no scene file to save; expected .png or .exr")
        if not overwrite and os.path.lexists(full):
            raise FileExistsError(f"path = {shown_value(os.fspath(path))} is refused: the file exists; expected "
                                  "another name, or overwrite=True to replace it")
        self._service.submit_save(self._service.state, kind, full, overwrite).wait(WAIT_S)
        return full

    # ------------------------------------------------------------------ lifetime and display

    def close(self) -> None:
        """Stop the renderer and close the view (its scene is released)."""
        self._finalizer()

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def _ipython_display_(self):
        # show() displayed the view already: a View as the cell's last value is not
        # shown a second time in that cell.
        if self._shown_in is not None and self._shown_in == _execution_count():
            self._shown_in = None
            return
        from IPython.display import display
        if self.closed:         # nothing left to show but what it was
            display({"text/plain": repr(self)}, raw=True)
        else:
            display(self.widget)

    def __repr__(self) -> str:
        r = self._service.state["render"]
        return (f"<mitvol view of {self._service.scene_name}: saves {r['width']}×{r['height']} at "
                f"{r['spp']} spp{', closed' if self.closed else ''}>")


def show(scene_or_file, *, defines: dict[str, str] | None = None, height: int = 520,
         budget_ms: float = DEFAULT_BUDGET_MS, state_path: str | None = None, display: bool = True) -> View:
    """Show ``scene_or_file`` (a scene file's path, or a loaded ``mi.Scene``) as an
    interactive view in the notebook; returns its :class:`View`.

    ``defines``: the scene file's ``$name`` values; ``height``: of the view, CSS
    pixels; ``budget_ms``: the frame time to hold while dragging; ``state_path``:
    a file to keep the state in (default: none); ``display``: show it now."""
    if isinstance(height, bool) or not isinstance(height, int) or not 120 <= height <= 4000:
        raise ValueError(f"height = {shown_value(height)} is invalid: expected an integer in [120, 4000] (CSS pixels)")
    refinement = RefinementController(budget_ms)
    if isinstance(scene_or_file, mi.Scene):
        if defines:
            raise ValueError(f"defines = {shown_value(defines)} is invalid: a loaded scene has no $name "
                             "parameters; expected none (or pass the scene file's path)")
        service = RenderService(None, None, state_path, transfer_factory=factory_for, refinement=refinement,
                                scene=scene_or_file)
    elif isinstance(scene_or_file, (str, os.PathLike)):
        path = os.fspath(scene_or_file)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"scene_or_file = {path!r} is invalid: no such file")
        service = RenderService(path, defines, state_path, transfer_factory=factory_for, refinement=refinement)
    else:
        raise ValueError(f"scene_or_file = {type(scene_or_file).__name__} is invalid: expected a scene file's path "
                         "or an mi.Scene")
    widget = ViewerWidget(height=height)
    widget.on_msg(functools.partial(_on_widget_message, service))
    view = View(service, widget)
    if display:
        from IPython.display import display as _display
        _display(widget)
        view._shown_in = _execution_count()
    return view


