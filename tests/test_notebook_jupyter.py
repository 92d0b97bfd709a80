"""mitvol.show end to end in JupyterLab 4 and Notebook 7, in headless Chromium: a
Jupyter server on the loopback interface (its own token, its own config and data
folders), a notebook that shows a scene, the widget inline in the cell's output
through the notebook's comm channel, a drag in it that the kernel's view.state
sees, and the viewer's key r kept from the notebook's command-mode shortcut of the
same key (which would turn the cell into a raw one)."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.request

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_notebook
from viewer_tools import SCENES, shown_image

SHOW = ('import mitsuba as mi\nmi.set_variant("llvm_ad_rgb")\nimport mitvol\n'
        'view = mitvol.show("scenes/marschner_lobb.xml", defines={"res": "48"}, height=380)')
CAMERA = 'print("CAMERA", view.state["camera"]["origin"])'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def jupyter(tmp_path_factory):
    """A Jupyter server (JupyterLab and Notebook 7) on loopback, serving a folder with
    the shipped scenes and the test's notebook; stopped (with its kernels) after."""
    root = tmp_path_factory.mktemp("jupyter")
    shutil.copytree(SCENES, root / "scenes", ignore=shutil.ignore_patterns("*.view.json"))
    nb = new_notebook(cells=[new_code_cell(SHOW), new_code_cell(CAMERA)],
                      metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
    for name in ("lab", "nb7"):     # one notebook per app: none starts with the other's saved prompts
        nbformat.write(nb, root / f"show-{name}.ipynb")
    port, token = free_port(), secrets.token_urlsafe(16)
    home = root / ".jupyter-home"
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(home / "config"), JUPYTER_DATA_DIR=str(home / "data"),
               JUPYTER_RUNTIME_DIR=str(home / "runtime"), JUPYTERLAB_SETTINGS_DIR=str(home / "lab-settings"),
               JUPYTERLAB_WORKSPACES_DIR=str(home / "lab-workspaces"))
    args = [sys.executable, "-m", "jupyterlab", "--no-browser", f"--ServerApp.port={port}",
            "--ServerApp.ip=127.0.0.1", f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}",
            "--ServerApp.port_retries=0", "--LabApp.news_url=None",
            "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        args.append("--allow-root")           # this project's machines run as root
    log = open(root / "server.log", "w")
    proc = subprocess.Popen(args, cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}/"
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                with urllib.request.urlopen(f"{base}api/status?token={token}", timeout=5):
                    break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the Jupyter server did not start: {(root / 'server.log').read_text()[-2000:]}")
                time.sleep(0.5)
        yield base, token
    finally:
        proc.terminate()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()




PROMPT = """([i, marks]) => { const c = document.querySelectorAll('.jp-Notebook .jp-Cell')[i];
                              const p = c && c.querySelector('.jp-InputPrompt').textContent;
                              return !!p && marks.some((m) => p.includes(m)); }"""


def run_cell(pg, index: int, count: int, tries: int = 1):
    """Run cell ``index`` and wait for its prompt to show execution ``count``. With
    ``tries``, press again where the run did not start (a notebook whose kernel
    connection is not up yet drops the key)."""
    for attempt in range(tries):
        pg.locator(".jp-Notebook .jp-Cell").nth(index).locator(".jp-InputArea-editor").click()
        pg.keyboard.press("Shift+Enter")
        try:
            pg.wait_for_function(PROMPT, arg=[index, ["[*]", f"[{count}]"]], timeout=10000)
            break
        except Exception:
            if attempt == tries - 1:
                raise
    pg.wait_for_function(PROMPT, arg=[index, [f"[{count}]"]], timeout=180000)


def wait_for_kernel(base: str, token: str, name: str) -> None:
    """Until the notebook's session has a kernel that is idle (started, not busy)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        sessions = json.loads(urllib.request.urlopen(f"{base}api/sessions?token={token}").read())
        if any(s.get("path", "").endswith(name) and s["kernel"]["execution_state"] == "idle" for s in sessions):
            return
        time.sleep(0.5)
    raise TimeoutError(f"no idle kernel for {name} within 120 s")


def kernel_camera(pg, count: int) -> str:
    run_cell(pg, 1, count)
    return pg.locator(".jp-Notebook .jp-Cell").nth(1).locator(".jp-RenderedText").inner_text().strip()


REFINED = """() => { const r = document.querySelector('.mitvol-widget');
                     return !!(r && r.mitvolViewer) && !r.mitvolViewer.busy()
                            && r.querySelector('#view').dataset.preview === '0'; }"""


@pytest.mark.parametrize("app,path", [("JupyterLab 4", "lab/tree/show-lab.ipynb"),
                                      ("Notebook 7", "notebooks/show-nb7.ipynb")])
def test_mitvol_show_inline_in_jupyter(jupyter, chromium, app, path):
    base, token = jupyter
    # Each app starts the notebook's kernel anew: the kernels of the other are shut down.
    for kernel in json.loads(urllib.request.urlopen(f"{base}api/kernels?token={token}").read()):
        req = urllib.request.Request(f"{base}api/kernels/{kernel['id']}?token={token}", method="DELETE")
        urllib.request.urlopen(req).read()
    context = chromium.new_context(viewport={"width": 1280, "height": 900})
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        pg.goto(f"{base}{path}?token={token}")
        pg.wait_for_selector(".jp-Notebook .jp-Cell .jp-InputArea-editor", timeout=120000)
        wait_for_kernel(base, token, path.rsplit("/", 1)[1])
        run_cell(pg, 0, 1, tries=6)
        pg.wait_for_function(REFINED, timeout=180000)
        frame = pg.locator(".mitvol-widget #frame").bounding_box()
        w, h = map(int, pg.get_attribute(".mitvol-widget #frame", "data-view-size").split("x"))
        assert (w, h) == (round(frame["width"]), round(frame["height"])) and w > 200 and h > 200
        img = shown_image(pg, ".mitvol-widget #view")
        assert img.shape == (h, w, 3) and img.std() > 1.0              # the volume, at the view's size
        before = kernel_camera(pg, 2)
        x, y = frame["x"] + frame["width"] / 2, frame["y"] + frame["height"] / 2
        pg.mouse.move(x, y)
        pg.mouse.down()
        for i in range(1, 9):
            pg.mouse.move(x + 10 * i, y + 3 * i)
            time.sleep(0.05)
        pg.mouse.up()
        pg.wait_for_function(REFINED, timeout=120000)
        dragged = pg.evaluate("document.querySelector('.mitvol-widget').mitvolViewer.state().camera.origin")
        after = kernel_camera(pg, 3)
        assert after != before and after.startswith("CAMERA")
        assert after == "CAMERA " + str([float(v) for v in dragged])      # the kernel's view.state is the view's
        # "r" in the widget resets its camera; the notebook's own "r" (to a raw cell) does not fire.
        pg.mouse.click(x, y)
        pg.keyboard.press("r")
        pg.wait_for_function(REFINED, timeout=120000)
        assert "jp-CodeCell" in pg.locator(".jp-Notebook .jp-Cell").nth(0).get_attribute("class")
        assert kernel_camera(pg, 4) == before
        assert [e for e in errors if "mitvol" in e or "viewer" in e] == [], errors
    finally:
        context.close()
