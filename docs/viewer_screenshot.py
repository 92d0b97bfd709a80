"""Regenerate docs/viewer.png: the viewer in headless Chromium.

    python docs/viewer_screenshot.py

The scene is a copy of scenes/ct_like.xml (the CT-like potted tree) with a
three-colour transfer function instead of its colour map: leaves green, soil and
trunk brown, the pot terracotta. The page is driven as a user would: a colour
picked, the mid-position slider moved, a little orbit with the mouse; the window is
1100×720, so the image fills the 756×652 area beside the panel.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time

import mitvol  # noqa: F401  (selects libLLVM first)
import mitvol.viewer

HERE = os.path.dirname(os.path.abspath(__file__))
THREE_COLOUR = """<texture type="threecolour" name="transfer_function">
                <rgb name="low" value="0.05, 0.35, 0.04"/>
                <rgb name="mid" value="0.3, 0.16, 0.05"/>
                <rgb name="high" value="0.7, 0.22, 0.1"/>
                <float name="mid_position" value="0.5"/>
                <string name="opacity" value="0 0, 0.2 0, 0.3 0.8, 0.5 0.5, 1 1"/>
            </texture>"""
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> None:
    from playwright.sync_api import sync_playwright

    folder = tempfile.mkdtemp()
    shutil.copytree(os.path.join(HERE, "..", "scenes"), os.path.join(folder, "scenes"))
    scene = os.path.join(folder, "scenes", "ct_like.xml")
    text = open(scene).read()
    start, end = text.index("<texture"), text.index("</texture>") + len("</texture>")
    with open(scene, "w") as f:
        f.write(text[:start] + THREE_COLOUR + text[end:])
    viewer = mitvol.viewer.serve(scene, defines={"res": "448"}, block=False, state_path=False, quiet=True)
    wait = """() => { const i = document.getElementById('view');
                      return i.dataset.preview === '0' && !window.viewerBusy(); }"""
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(tempfile.mkdtemp(), executable_path="/usr/bin/chromium",
                                                       headless=True, args=ARGS,
                                                       viewport={"width": 1100, "height": 720})
            page = ctx.new_page()
            page.goto(viewer.url)
            page.wait_for_function(wait, timeout=60000)
            page.fill("#tf-high", "#d2603c")
            page.wait_for_function(wait, timeout=60000)
            page.fill("#tf-mid-position", "0.55")
            page.wait_for_function(wait, timeout=60000)
            box = page.locator("#frame").bounding_box()
            x, y = box["x"] + 200, box["y"] + 200
            page.mouse.move(x, y)
            page.mouse.down()
            for i in range(1, 6):
                page.mouse.move(x + 6 * i, y - 3 * i)
                time.sleep(0.05)
            page.mouse.up()
            time.sleep(0.3)
            page.wait_for_function(wait, timeout=60000)
            page.screenshot(path=os.path.join(HERE, "viewer.png"))
            ctx.close()
    finally:
        viewer.stop()
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
