"""Helpers of the viewer tests: a copy of the shipped scenes, HTTP calls (with the
session's token, as the page sends it), PNG decoding, headless Chromium."""

from __future__ import annotations

import json
import os
import shutil
import urllib.error
import urllib.request

import mitsuba as mi
import numpy as np

SCENES = os.path.join(os.path.dirname(__file__), "..", "scenes")


def copy_scenes(folder) -> str:
    """A private copy of ``scenes/`` (the viewer writes its state file beside the scene)."""
    dst = os.path.join(str(folder), "scenes")
    shutil.copytree(SCENES, dst, ignore=shutil.ignore_patterns("*.view.json"))
    return dst


def serve(scenes, name: str, res, **options):
    """The viewer of ``scenes/name`` with ``-D res=res``, in the background and quiet;
    ``options`` go to :func:`mitvol.viewer.serve` (``state_path=False``). Use it as
    ``with serve(...) as viewer:`` (it stops at the end)."""
    import mitvol.viewer
    return mitvol.viewer.serve(os.path.join(scenes, name), defines={"res": str(res)}, block=False, quiet=True,
                               **options)


class Response:
    def __init__(self, status: int, headers, body: bytes):
        self.status, self.headers, self.body = status, headers, body

    def json(self):
        return json.loads(self.body)


def request(url: str, method: str = "GET", data=None, headers=None, raw: bytes | None = None,
            timeout: float = 120.0) -> Response:
    """One HTTP request; error statuses are returned, not raised."""
    hdrs = dict(headers or {})
    body = raw
    if data is not None:
        body = json.dumps(data).encode()
        hdrs.setdefault("Content-Type", "application/json")
    req = urllib.request.Request(url, data=body, headers=hdrs, method=method)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return Response(r.status, r.headers, r.read())
    except urllib.error.HTTPError as e:
        return Response(e.code, e.headers, e.read())


def api(viewer, path: str, method: str = "GET", data=None, headers=None, raw: bytes | None = None,
        token: str | None = None, timeout: float = 120.0) -> Response:
    """A request to ``viewer`` (anything with ``base_url`` and ``token``) as its page
    makes it: the token in the ``X-Mitvol-Token`` header (``token`` overrides it;
    ``""`` sends none)."""
    from mitvol.viewer.server import TOKEN_HEADER
    hdrs = dict(headers or {})
    token = viewer.token if token is None else token
    if token:
        hdrs[TOKEN_HEADER] = token
    return request(viewer.base_url + path, method, data, hdrs, raw, timeout)


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes to a uint8 (h, w, 3) array, read by Mitsuba."""
    stream = mi.MemoryStream()
    stream.write(data)
    stream.seek(0)
    return np.array(mi.Bitmap(stream))


def srgb8(image) -> np.ndarray:
    """A linear RGB render as the viewer shows it (sRGB, 8 bits)."""
    rgb = np.array(image)[..., :3]
    bmp = mi.Bitmap(rgb).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    return np.array(bmp)


CHROMIUM = "/usr/bin/chromium"
# As the machine's notes require: no sandbox as root, no GPU, and no background
# networking (this machine's closed network refuses it, many connections at a time).
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def launch_chromium(playwright):
    """Debian's Chromium, headless, driven by Playwright (no browser download)."""
    assert os.path.exists(CHROMIUM), "Debian's chromium is missing: `make setup` installs it"
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


def shown_image(pg, selector: str = "#view") -> np.ndarray:
    """The image on screen, decoded from the bytes the page received (its blob URL)."""
    import base64
    data = pg.evaluate("""async (selector) => {
        const r = await fetch(document.querySelector(selector).src);
        const bytes = new Uint8Array(await r.arrayBuffer());
        let s = ''; for (const b of bytes) s += String.fromCharCode(b);
        return btoa(s); }""", selector)
    return decode_png(base64.b64decode(data))
