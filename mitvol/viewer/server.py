"""The viewer's web server: a Flask application over the :class:`RenderService`.

Why Flask: it is the well-kept, minimal Python web library (Pallets), already a
common dependency, and gives exactly what the viewer needs and no more — routing,
JSON errors, and static files served through ``safe_join`` (no path escapes the
asset folder). It runs on Werkzeug's threaded WSGI server (Flask's own
dependency), which binds a free port on request (port 0), and which a script, a
notebook or a test can start in a thread and stop cleanly with ``shutdown()``.

Every ``/api/`` request needs the session's token (``X-Mitvol-Token`` header, or a
``token`` query parameter), which the server makes at start and prints in its URL
(``http://127.0.0.1:PORT/?token=...``), as Jupyter does: the loopback port is open
to every local user and to every page's scripts. A state-changing request whose
``Origin`` is present and not the server's own is refused. The API (all JSON
unless noted; every POST needs ``Content-Type: application/json``, which a
cross-site form cannot send without a CORS pre-flight that this server never
grants)::

    GET  /                 the page
    GET  /static/<file>    its assets, and nothing else
    GET  /api/state        current and default state, limits, scene info
    POST /api/render       {"state": {...}, "preview": bool, "view": {"width": w, "height": h},
                            "level": k} -> image/png (409: superseded); all but state optional
    POST /api/save         {"state": {...}, "path": "out.png|.exr|.xml", "overwrite": bool}
                           -> {"path": ...} (409: the file exists and overwrite is not true)
    GET  /api/values       what the scene's plugins hold now (read back from mi.traverse)
"""

from __future__ import annotations

import ipaddress
import os
import secrets
import socket
import threading
import urllib.parse

from flask import Flask, jsonify, request, send_from_directory
from werkzeug.exceptions import HTTPException, RequestEntityTooLarge
from werkzeug.serving import WSGIRequestHandler, make_server

from .api import RequestError, SaveRequest, frame_meta, state_info, submit_render
from .refine import DEFAULT_BUDGET_MS, RefinementController
from .render import RenderService, ServiceStopped, Superseded
from .state import StateError, default_state_path, shown_value

STATIC = os.path.join(os.path.dirname(__file__), "static")

#: Longest a request waits for its render before it is answered 504.
RENDER_TIMEOUT_S = 300.0

#: Longest request body, in bytes: a state is a few kilobytes.
MAX_BODY = 1 << 20
#: Deepest nesting of a request's JSON. A state nests five levels (body, state,
#: transfer, opacity, a point); deeper bodies are not states, and Python's json and
#: copy would hit the interpreter's recursion limit on them.
MAX_JSON_DEPTH = 16

#: The header that carries the session's token (the page sends it on every request).
TOKEN_HEADER = "X-Mitvol-Token"
#: Methods that change nothing: no Origin check.
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}


def _json_depth(value) -> int:
    """How deeply ``value`` nests (a scalar: 0), without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, depth)
            if deepest > MAX_JSON_DEPTH:
                break
            stack.extend((x, depth + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def _is_loopback_host(host: str | None) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def create_app(service: RenderService, token: str) -> Flask:
    """The Flask application serving ``service`` to requests that carry ``token``."""
    app = Flask(__name__, static_folder=STATIC, static_url_path="/static")
    # A state is a few kilobytes: anything much larger is not a state. Werkzeug
    # answers a larger Content-Length with RequestEntityTooLarge (413).
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    app.json.sort_keys = False
    expected_token = token.encode()

    def too_large() -> RequestEntityTooLarge:
        return RequestEntityTooLarge(f"body is too large: expected at most {MAX_BODY} bytes")

    def body() -> dict:
        if not request.is_json:
            raise RequestError("expected a JSON body (Content-Type: application/json)", 415)
        try:
            raw = request.get_data()
        except RequestEntityTooLarge:
            raise too_large() from None
        # A chunked body has no Content-Length: werkzeug then reads at most
        # MAX_CONTENT_LENGTH bytes and stops there without a word, so a body that
        # fills the limit is one that did not fit.
        if request.content_length is None and len(raw) >= MAX_BODY:
            raise too_large()
        expected = f"a JSON object nested at most {MAX_JSON_DEPTH} levels deep"
        try:
            data = request.get_json(silent=True)
        except RecursionError:      # the C decoder's own limit, far beyond any state
            raise StateError("body", raw[:100].decode("utf-8", "replace"), expected) from None
        if not isinstance(data, dict):
            raise StateError("body", raw[:100].decode("utf-8", "replace"), "a JSON object")
        if _json_depth(data) > MAX_JSON_DEPTH:
            raise StateError("body", raw[:100].decode("utf-8", "replace"), expected)
        return data

    @app.before_request
    def only_loopback_hosts():
        # A page on another site could reach this server through DNS rebinding; its
        # requests carry that site's host name, which is refused here.
        hostname = urllib.parse.urlsplit("//" + request.host).hostname
        if not _is_loopback_host(hostname):
            raise RequestError(f"host {request.host!r} is refused: the viewer answers loopback addresses only", 403)

    @app.before_request
    def only_own_origin():
        # A script on another page (any site, or another local server) may send
        # requests here; the browser names its page in Origin, which it cannot
        # forge. Requests without Origin (scripts, curl) still need the token.
        origin = request.headers.get("Origin")
        own = f"{request.scheme}://{request.host}"
        if request.method not in SAFE_METHODS and origin is not None and origin.lower() != own.lower():
            raise RequestError(f"Origin = {shown_value(origin)} is refused: expected this viewer's own "
                               f"page ({own})", 403, "Origin")

    @app.before_request
    def only_with_the_token():
        # The loopback port is open to every local user and every page's scripts:
        # only someone given the URL (with the token) drives the viewer. The page
        # itself and its assets hold nothing private; the API needs the token.
        if not request.path.startswith("/api/"):
            return
        given = request.headers.get(TOKEN_HEADER) or request.args.get("token")
        hint = (f"the token of this session, from the address mitvol view printed "
                f"(http://{request.host}/?token=...), in the {TOKEN_HEADER} header or ?token=")
        if not given:
            raise RequestError(f"token is missing: expected {hint}", 403, "token")
        if not secrets.compare_digest(given.encode("utf-8", "surrogateescape"), expected_token):
            raise RequestError(f"token is wrong: expected {hint}", 403, "token")

    @app.after_request
    def no_referrer(response):
        # The page's address holds the token: never send it on in a Referer.
        response.headers["Referrer-Policy"] = "no-referrer"
        response.headers["X-Content-Type-Options"] = "nosniff"
        return response

    @app.errorhandler(RequestError)
    def refused(e: RequestError):
        extra = dict(e.fields)
        if e.parameter is not None:
            extra["parameter"] = e.parameter
        return jsonify(error=str(e), **extra), e.status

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
        return jsonify(state_info(service))

    @app.post("/api/render")
    def render():
        ticket = submit_render(service, body())
        try:
            frame = ticket.wait(RENDER_TIMEOUT_S)
        except Superseded as e:
            return jsonify(error=str(e), superseded=True, request=ticket.seq), 409
        except ServiceStopped as e:
            raise RequestError(str(e), 503)
        except TimeoutError as e:
            raise RequestError(str(e), 504)
        meta = frame_meta(frame)
        response = app.response_class(frame.png(), mimetype="image/png")
        response.headers.update({
            "Cache-Control": "no-store",
            "X-Request": str(meta["request"]),
            "X-Render-Ms": f"{meta['render_ms']:.1f}",
            "X-Image-Size": meta["size"],
            "X-Preview": "1" if meta["preview"] else "0",
            "X-Level": str(meta["level"]),
            "X-Spp": str(meta["spp"]),
            "X-Step-Size": repr(meta["step"]),
            "X-Kernels-Compiled": str(meta["compiled"]),
        })
        return response

    @app.post("/api/save")
    def save():
        return jsonify(SaveRequest(service, body()).result(RENDER_TIMEOUT_S))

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
        #: This session's secret: every API request must carry it.
        self.token = secrets.token_urlsafe(32)
        self.app = create_app(service, self.token)
        self._server = make_server(host, port, self.app, threaded=True, request_handler=_QuietHandler)
        self.host, self.port = host, self._server.server_port
        shown = f"[{host}]" if ":" in host else host
        #: The server's root, without the token (API paths are relative to it).
        self.base_url = f"http://{shown}:{self.port}/"
        #: The page's address with the token: what to open in a browser.
        self.url = f"{self.base_url}?token={self.token}"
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
        try:
            self.service.stop()
        finally:
            # The port is released whatever happened to the worker.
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
    into the scene's folder, and a token in a URL is no protection on a network
    (plain HTTP)."""
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except (socket.gaierror, UnicodeError):
        addresses = set()
    if not addresses or not all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses):
        raise ValueError(f"host = {host!r} is invalid: expected a loopback address "
                         "(127.0.0.1, ::1 or localhost); the viewer speaks plain HTTP")


def serve(scene_path: str, *, host: str = "127.0.0.1", port: int = 0,
          defines: dict[str, str] | None = None, state_path: str | bool | None = True,
          block: bool = True, open_browser: bool = False, quiet: bool = False,
          budget_ms: float = DEFAULT_BUDGET_MS) -> Viewer:
    """Serve the viewer for ``scene_path`` on ``host:port`` (a free port by default).

    ``state_path``: where the viewer keeps what the user set (True: beside the scene,
    ``<scene>.view.json``; False/None: nowhere). ``block=False`` returns the running
    :class:`Viewer` at once (call ``.stop()`` when done); otherwise this serves until
    interrupted (Ctrl-C) and returns the stopped viewer. Its ``url`` is the page's
    address with this session's token (``http://127.0.0.1:PORT/?token=...``); API
    requests go to ``base_url`` with the token in the ``X-Mitvol-Token`` header.
    ``budget_ms``: the frame time interactive frames (while the user drags) keep to.

    A scene that cannot be loaded (not XML, a bad ``defines`` value) raises
    ``ValueError`` with a one-line message.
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
    service = RenderService(scene_path, defines, state_path, transfer_factory=factory_for,
                            refinement=RefinementController(budget_ms))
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
