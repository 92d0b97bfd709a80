"""The viewer's web server: a Flask application over the :class:`RenderService`.

Why Flask: it is the well-kept, minimal Python web library (Pallets), already a
common dependency, and gives exactly what the viewer needs and no more — routing,
JSON errors, and static files served through ``safe_join`` (no path escapes the
asset folder). It runs on Werkzeug's threaded WSGI server (Flask's own
dependency), which binds a free port on request (port 0), and which a script, a
notebook or a test can start in a thread and stop cleanly with ``shutdown()``.

The API (all JSON unless noted; every POST needs ``Content-Type: application/json``,
which a cross-site form cannot send without a CORS pre-flight that this server
never grants)::

    GET  /                 the page
    GET  /static/<file>    its assets, and nothing else
    GET  /api/state        current and default state, limits, scene info
    POST /api/render       {"state": {...}, "preview": bool} -> image/png (409: superseded)
    POST /api/save         {"state": {...}, "path": "out.png|.exr|.xml"} -> {"path": ...}
    GET  /api/values       what the scene's plugins hold now (read back from mi.traverse)
"""

from __future__ import annotations

import ipaddress
import os
import socket
import threading
import urllib.parse

from flask import Flask, jsonify, request, send_from_directory
from werkzeug.exceptions import HTTPException
from werkzeug.serving import WSGIRequestHandler, make_server

from .render import RenderService, ServiceStopped, Superseded
from .state import StateError, default_state_path

STATIC = os.path.join(os.path.dirname(__file__), "static")

#: Longest a request waits for its render before it is answered 504.
RENDER_TIMEOUT_S = 300.0

#: What a saved file may be, by extension.
SAVE_KINDS = {".png": "image", ".exr": "image", ".xml": "scene"}


class RequestError(Exception):
    """A refused request: ``status`` and a message for the user."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def output_path(value, folder: str, scene_path: str) -> str:
    """The absolute path to save to, from ``value`` relative to the scene's ``folder``.

    Refuses anything that would write outside that folder (``..``, absolute paths
    elsewhere, symbolic links out of it), a missing sub-folder, an unknown
    extension, and the scene file itself."""
    expected = f"a file name inside the scene's folder {folder} ending in {', '.join(SAVE_KINDS)}"
    if not isinstance(value, str) or not value.strip() or "\0" in value or len(value) > 1024:
        raise RequestError(f"path = {value!r} is invalid: expected {expected}")
    folder = os.path.realpath(folder)
    full = os.path.realpath(os.path.join(folder, value))
    if os.path.commonpath([folder, full]) != folder or full == folder:
        raise RequestError(f"path = {value!r} is invalid: it lies outside the scene's folder; expected {expected}")
    if os.path.splitext(full)[1].lower() not in SAVE_KINDS:
        raise RequestError(f"path = {value!r} is invalid: unknown extension; expected {expected}")
    if not os.path.isdir(os.path.dirname(full)):
        raise RequestError(f"path = {value!r} is invalid: its folder does not exist; expected {expected}")
    if full == os.path.realpath(scene_path):
        raise RequestError(f"path = {value!r} is invalid: it is the scene being viewed; choose another name")
    return full


def _is_loopback_host(host: str | None) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def create_app(service: RenderService) -> Flask:
    """The Flask application serving ``service``."""
    app = Flask(__name__, static_folder=STATIC, static_url_path="/static")
    # A state is a few kilobytes: anything much larger is not a state.
    app.config["MAX_CONTENT_LENGTH"] = 1 << 20
    app.json.sort_keys = False

    def body() -> dict:
        if not request.is_json:
            raise RequestError("expected a JSON body (Content-Type: application/json)", 415)
        data = request.get_json(silent=True)
        if not isinstance(data, dict):
            raise RequestError("the body is not a JSON object", 400)
        return data

    def merged_state(data: dict, allowed: set[str]) -> dict:
        for key in data:
            if key not in allowed:
                raise RequestError(f"{key} is not a parameter of this request: expected one of {sorted(allowed)}")
        return service.schema.validate(data.get("state", {}), service.state)

    @app.before_request
    def only_loopback_hosts():
        # A page on another site could reach this server through DNS rebinding; its
        # requests carry that site's host name, which is refused here.
        hostname = urllib.parse.urlsplit("//" + request.host).hostname
        if not _is_loopback_host(hostname):
            raise RequestError(f"host {request.host!r} is refused: the viewer answers loopback addresses only", 403)

    @app.errorhandler(RequestError)
    def refused(e: RequestError):
        return jsonify(error=str(e)), e.status

    @app.errorhandler(StateError)
    def bad_state(e: StateError):
        return jsonify(error=str(e), parameter=e.name), 400

    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException):
        return jsonify(error=f"{e.name}: {e.description}"), e.code

    @app.errorhandler(Exception)
    def failed(e: Exception):
        app.logger.exception("mitvol view: request failed")
        return jsonify(error=f"{type(e).__name__}: {e}"), 500

    @app.get("/")
    def index():
        return send_from_directory(STATIC, "index.html")

    @app.get("/api/state")
    def get_state():
        info = {"state": service.state, "default": service.default_state,
                "limits": service.schema.limits(),
                "scene": os.path.basename(service.scene_path),
                "folder": service.folder, "marches": service.marches, "extent": service.extent}
        if service.transfer is not None:
            info["transfer"] = service.transfer.info()
        return jsonify(info)

    @app.post("/api/render")
    def render():
        data = body()
        state = merged_state(data, {"state", "preview"})
        preview = data.get("preview", False)
        if not isinstance(preview, bool):
            raise StateError("preview", preview, "true or false")
        ticket = service.submit_render(state, preview)
        try:
            frame = ticket.wait(RENDER_TIMEOUT_S)
        except Superseded as e:
            return jsonify(error=str(e), superseded=True, request=ticket.seq), 409
        except ServiceStopped as e:
            raise RequestError(str(e), 503)
        except TimeoutError as e:
            raise RequestError(str(e), 504)
        response = app.response_class(frame.png(), mimetype="image/png")
        response.headers.update({
            "Cache-Control": "no-store",
            "X-Request": str(frame.seq),
            "X-Render-Ms": f"{frame.render_ms:.1f}",
            "X-Image-Size": f"{frame.width}x{frame.height}",
            "X-Preview": "1" if frame.preview else "0",
            "X-Kernels-Compiled": str(frame.compiled),
        })
        return response

    @app.post("/api/save")
    def save():
        data = body()
        state = merged_state(data, {"state", "path"})
        path = output_path(data.get("path"), service.folder, service.scene_path)
        kind = SAVE_KINDS[os.path.splitext(path)[1].lower()]
        try:
            result = service.submit_save(state, kind, path).wait(RENDER_TIMEOUT_S)
        except ServiceStopped as e:
            raise RequestError(str(e), 503)
        result["relative"] = os.path.relpath(path, service.folder)
        return jsonify(result)

    @app.get("/api/values")
    def values():
        return jsonify(values=service.last_values, stats=service.stats)

    return app


class _QuietHandler(WSGIRequestHandler):
    """Werkzeug's handler without a log line per request (the page sends many)."""

    def log_request(self, code="-", size="-"):
        if str(code).startswith("5"):
            super().log_request(code, size)


class Viewer:
    """A running viewer: the render service and its HTTP server.

    ``start()`` serves in a background thread (scripts, notebooks, tests);
    ``serve_forever()`` in the calling thread; ``stop()`` ends both cleanly. Also a
    context manager."""

    def __init__(self, service: RenderService, host: str = "127.0.0.1", port: int = 0):
        check_loopback(host)
        self.service = service
        self.app = create_app(service)
        self._server = make_server(host, port, self.app, threaded=True, request_handler=_QuietHandler)
        self.host, self.port = host, self._server.server_port
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.port}/"
        self._thread = None           # the thread that serves, once serving
        self._stopped = False

    def start(self) -> "Viewer":
        self._thread = threading.Thread(target=self._server.serve_forever, name="mitvol-view-http", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self._thread = threading.current_thread()
        try:
            self._server.serve_forever()
        finally:
            self.stop()

    def stop(self) -> None:
        """Stop serving: refuse waiting renders, end the worker, close the socket.
        From any thread, also from a request handler's or the serving one's."""
        if self._stopped:
            return
        self._stopped = True
        self.service.stop()
        serving = self._thread
        if serving is not None and serving is not threading.current_thread():
            self._server.shutdown()      # returns once serve_forever has returned
            serving.join(30)
        self._server.server_close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def check_loopback(host: str) -> None:
    """Refuse to listen on anything but a loopback address: the viewer writes files
    into the scene's folder and has no authentication."""
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except (socket.gaierror, UnicodeError):
        addresses = set()
    if not addresses or not all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses):
        raise ValueError(f"host = {host!r} is invalid: expected a loopback address "
                         "(127.0.0.1, ::1 or localhost); the viewer has no authentication")


def serve(scene_path: str, *, host: str = "127.0.0.1", port: int = 0,
          defines: dict[str, str] | None = None, state_path: str | bool | None = True,
          block: bool = True, open_browser: bool = False, quiet: bool = False) -> Viewer:
    """Serve the viewer for ``scene_path`` on ``host:port`` (a free port by default).

    ``state_path``: where the viewer keeps what the user set (True: beside the scene,
    ``<scene>.view.json``; False/None: nowhere). ``block=False`` returns the running
    :class:`Viewer` at once (call ``.stop()`` when done); otherwise this serves until
    interrupted (Ctrl-C) and returns the stopped viewer.
    """
    import mitsuba as mi

    import mitvol
    if not mitvol.supports(mi.variant()):
        mi.set_variant(mitvol.DEFAULT_VARIANT)
    mitvol.register()
    from .transfer import factory_for

    if not os.path.isfile(scene_path):
        raise FileNotFoundError(f"scene_path = {scene_path!r} is invalid: no such file")
    check_loopback(host)
    if state_path is True:
        state_path = default_state_path(scene_path)
    elif state_path is False:
        state_path = None
    service = RenderService(scene_path, defines, state_path, transfer_factory=factory_for)
    try:
        viewer = Viewer(service, host, port)
    except BaseException:
        service.stop()
        raise
    if not quiet:
        print(f"mitvol view: {scene_path} at {viewer.url}  (Ctrl-C to stop)", flush=True)
    if open_browser:
        import webbrowser
        webbrowser.open(viewer.url)
    if not block:
        return viewer.start()
    try:
        viewer.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    return viewer
