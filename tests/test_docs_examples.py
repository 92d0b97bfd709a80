"""Every fenced code block of README.md and docs/ (``docs/**/*.md``) runs as pasted.

Each block is one test, named ``FILE:LINE`` (the line of its opening fence). The
blocks are run as follows.

Where they run. Every block runs in its own copy of the repository root: a fresh
temporary folder with ``scenes/`` copied into it and every other top-level entry
(``mitvol/``, ``docs/``, ``.venv``, ...) linked, so that the relative paths the docs
use (``scenes/heterogeneous_box.xml``, ``.venv/bin/mitvol``) work and what a block
writes (``box.png``, a viewer's state beside its scene) lands in the temporary
folder, never in the checkout. ``.venv/bin`` is put first on ``PATH`` (``mitvol``
alone is the installed command), matplotlib gets the Agg backend and ``BROWSER``
is ``true`` (``--open`` opens nothing).

```python`` blocks run in a fresh interpreter (``.venv/bin/python FILE``, working
directory the copy of the root, timeout ``TIMEOUT_S``). The rule for blocks that
build on each other: a block runs after the earlier ``python`` blocks of the same
*section* of its document, in order, in the same interpreter. A section starts at
every level-1 or level-2 heading (``#``, ``##``); so the first block of a section
must stand alone, and a block that follows it may use what it defined. The block
passes when the interpreter exits with status 0.

```sh``, ```bash``, ```console`` blocks (in ``console``, the lines starting with
``$ `` are the commands; the others are output and not checked). A line ending in
``\\`` continues on the next. ``#`` comments and blank lines are ignored. Lines that
start with ``make`` or are a ``pip install`` are set-up (they install packages and
system libraries) and are **not run**. ``mitvol ...`` and ``.venv/bin/mitvol ...``
commands run as written, through ``bash -c`` in the copy of the root, and must exit
with 0 (``render``'s ``-o`` file must then exist). ``mitvol view`` serves until
Ctrl-C: it is started, must print its address (with the session's token) and
answer a GET of it with 200, and is then stopped with SIGINT and must exit cleanly.
A line with any other command fails the test: teach this runner about it, or mark
the block (below).

```xml`` blocks: a whole ``<scene>`` is loaded with ``mi.load_file`` (its
``<default>`` parameters at a tiny ``res`` and ``spp`` where it declares them).
A fragment (one or more top-level elements: an ``<integrator>``, a ``<shape>``, a
``<medium>``, a ``<texture>`` for the medium, a ``<volume>``, ``<emitter>``,
``<default>``) is put into a minimal scene: a perspective sensor of 16x16 pixels at
1 sample, the fragment's integrator or a ``raymarch``, the fragment's shapes or a
null-BSDF cube around its medium (around a ``classified`` medium of
``scenes/data/tf_phantom_32.vol`` for a transfer function or shading texture or a
``volume``, a ``heterogeneous`` one for a ``sigma_t`` volume), and the fragment's
emitters or a ``constant`` one. The scene file is written into the copy's
``scenes/`` folder, so relative file names resolve as in the shipped scenes
(``data/blobs_32.vol``). It is loaded (so a misspelt plugin or property fails:
``raymarch`` and the other plugins refuse unknown properties) and rendered; every
pixel must be finite.

Blocks that are not run: ```text`` blocks (equations, error messages, layouts),
and a block right after an HTML comment ``<!-- not run: REASON -->`` (a fragment
that cannot stand alone, with the reason in the comment; the reason must not be
empty). A fence with no language, or with a language this runner does not know,
fails: say ```text or mark it. ``test_not_run_blocks`` lists the exceptions and
checks each has its reason.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
PYTHON = ROOT / ".venv" / "bin" / "python"
TIMEOUT_S = 90

PYTHON_LANGS = {"python", "py", "python3"}
SHELL_LANGS = {"sh", "bash", "shell", "console"}
XML_LANGS = {"xml"}
TEXT_LANGS = {"text", "txt"}

FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([^\s`]*)")
HEADING = re.compile(r"^(#{1,2})\s")
NOT_RUN = re.compile(r"^\s*<!--\s*not run\s*:?(.*?)-->\s*$", re.IGNORECASE)


@dataclass
class Block:
    doc: str            # path relative to the root
    line: int           # 1-based line of the opening fence
    lang: str
    code: str
    section: int        # index of the section (level-1/2 heading) it is in
    not_run: str | None  # the reason of a <!-- not run: ... --> marker before it

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def parse(path: Path) -> list[Block]:
    """The fenced code blocks of one markdown file."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, section, i = [], 0, 0
    rel = path.relative_to(ROOT).as_posix()
    while i < len(lines):
        line = lines[i]
        if HEADING.match(line):
            section += 1
        m = FENCE.match(line)
        if not m:
            i += 1
            continue
        indent, fence, lang = m.group(1), m.group(2), m.group(3).lower()
        start = i
        body = []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i][len(indent):] if lines[i].startswith(indent) else lines[i])
            i += 1
        i += 1          # the closing fence
        j = start - 1
        while j >= 0 and not lines[j].strip():
            j -= 1
        mark = NOT_RUN.match(lines[j]) if j >= 0 else None
        blocks.append(Block(rel, start + 1, lang, "\n".join(body) + "\n", section,
                            mark.group(1).strip() if mark else None))
    return blocks


ALL = [b for doc in DOCS for b in parse(doc)]
RUN = [b for b in ALL if b.not_run is None and b.lang not in TEXT_LANGS]
NOT_RUN_BLOCKS = [b for b in ALL if b not in RUN]


def test_blocks_found():
    """The parser sees the documents' blocks (a broken parser would pass vacuously)."""
    docs = {b.doc for b in ALL}
    assert "README.md" in docs and "docs/raymarch.md" in docs and "docs/transfer_functions.md" in docs
    assert sum(b.lang in PYTHON_LANGS for b in RUN) >= 3
    assert sum(b.lang in XML_LANGS for b in RUN) >= 3
    assert sum(b.lang in SHELL_LANGS for b in RUN) >= 2


def test_not_run_blocks():
    """The blocks that are not run are few, and each says why: a ```text fence, or a
    ``<!-- not run: REASON -->`` comment with a reason."""
    bad = [b.id for b in NOT_RUN_BLOCKS if b.lang not in TEXT_LANGS and not b.not_run]
    assert not bad, f"<!-- not run --> without a reason at {bad}"
    marked = [b for b in NOT_RUN_BLOCKS if b.lang not in TEXT_LANGS]
    assert len(marked) <= 3, "keep the not-run fragments rare: " + ", ".join(b.id for b in marked)


# ---------------------------------------------------------------------------- the sandbox


@pytest.fixture
def root(tmp_path) -> Path:
    """A copy of the repository root: scenes/ copied, everything else linked."""
    root = tmp_path / "root"
    root.mkdir()
    for entry in ROOT.iterdir():
        if entry.name in (".git", "scenes", "out"):
            continue
        (root / entry.name).symlink_to(entry)
    shutil.copytree(ROOT / "scenes", root / "scenes",
                    ignore=shutil.ignore_patterns("*.view.json", "__pycache__"))
    return root


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{ROOT / '.venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    env["BROWSER"] = "true"
    env.pop("PYTHONPATH", None)
    return env


def check(result: subprocess.CompletedProcess, what: str) -> None:
    if result.returncode != 0:
        out = (result.stdout or "") + (result.stderr or "")
        pytest.fail(f"{what} exited with {result.returncode}:\n{out[-4000:]}")


# ---------------------------------------------------------------------------- python


def run_python(block: Block, root: Path, tmp_path: Path) -> None:
    before = [b for b in RUN if b.doc == block.doc and b.section == block.section
              and b.lang in PYTHON_LANGS and b.line < block.line]
    source = "".join(f"# ---- {b.id}\n{b.code}" for b in before + [block])
    script = tmp_path / "doc_block.py"
    script.write_text(source, encoding="utf-8")
    result = subprocess.run([str(PYTHON), str(script)], cwd=root, env=environment(),
                            capture_output=True, text=True, timeout=TIMEOUT_S)
    check(result, f"the python block {block.id}"
          + (f" (after {', '.join(b.id for b in before)})" if before else ""))


# ---------------------------------------------------------------------------- shell


def commands(block: Block) -> list[str]:
    lines = block.code.splitlines()
    if block.lang == "console":
        lines = [ln[2:] for ln in lines if ln.startswith("$ ")]
    out, pending = [], ""
    for ln in lines:
        if ln.rstrip().endswith("\\"):
            pending += ln.rstrip()[:-1] + " "
            continue
        ln = (pending + ln).strip()
        pending = ""
        if ln and not ln.startswith("#"):
            out.append(ln)
    return out


def is_setup(words: list[str]) -> bool:
    if words[0] == "make":
        return True
    return "pip" in {Path(w).name for w in words[:3]} and "install" in words


def is_mitvol(words: list[str]) -> bool:
    return words[0] in ("mitvol", ".venv/bin/mitvol")


def run_view(line: str, root: Path) -> None:
    """``mitvol view``: started, its printed address answers, stopped with SIGINT."""
    # SIGINT back to its default first: a job started in the background by a shell (a CI
    # runner's `cmd &`) inherits it ignored, and the viewer would then rightly ignore Ctrl-C
    reset = "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execvp('bash', sys.argv[1:])"
    proc = subprocess.Popen([sys.executable, "-c", reset, "bash", "-c", f"exec {line}"], cwd=root, env=environment(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        seen, url, deadline = [], None, time.monotonic() + TIMEOUT_S
        while url is None and time.monotonic() < deadline:
            out = proc.stdout.readline()
            if not out:
                break
            seen.append(out)
            m = re.search(r"(http://\S+)", out)
            url = m.group(1) if m else None
        assert url, f"`{line}` printed no address:\n{''.join(seen)[-3000:]}"
        assert "token=" in url, f"`{line}`: the address {url} has no token"
        with urllib.request.urlopen(url, timeout=30) as response:
            assert response.status == 200
        proc.send_signal(signal.SIGINT)
        # Ctrl-C lets the render in progress finish (the service waits up to 60 s for its
        # worker, then 30 s for the serving thread): wait as long, and say what it printed
        try:
            rest, _ = proc.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            rest, _ = proc.communicate()
            pytest.fail(f"`{line}` did not stop {TIMEOUT_S} s after Ctrl-C:\n{(''.join(seen) + rest)[-3000:]}")
        assert proc.returncode in (0, 130, -signal.SIGINT), \
            f"`{line}` exited with {proc.returncode} after Ctrl-C:\n{(''.join(seen) + rest)[-3000:]}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def run_shell(block: Block, root: Path, tmp_path: Path) -> None:
    for line in commands(block):
        words = shlex.split(line, comments=True)
        if not words or is_setup(words):
            continue
        assert is_mitvol(words), (
            f"{block.id}: `{line}` is neither a mitvol command nor set-up (make, pip install): "
            "teach tests/test_docs_examples.py about it or mark the block <!-- not run: reason -->")
        if len(words) > 1 and words[1] == "view":
            run_view(line, root)
        else:
            result = subprocess.run(["bash", "-c", line], cwd=root, env=environment(),
                                    capture_output=True, text=True, timeout=TIMEOUT_S)
            check(result, f"`{line}` ({block.id})")
            if words[1] == "render" and "-o" in words:
                output = root / words[words.index("-o") + 1]
                assert output.is_file(), f"`{line}` wrote no {output.name}"


# ---------------------------------------------------------------------------- xml

SENSOR = """
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="2.6, -3.4, 1.6" target="0, 0, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/></film>
    </sensor>"""

GRID = """
            <volume type="gridvolume" name="volume">
                <string name="filename" value="data/tf_phantom_32.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
            </volume>"""

TF = """
            <texture type="threecolour" name="transfer_function">
                <string name="opacity" value="0 0, 0.3 0.2, 1 4"/>
            </texture>"""


def source(element: ET.Element) -> str:
    return ET.tostring(element, encoding="unicode")


def wrap(fragment: str) -> str:
    """A minimal scene around an XML fragment (see the module docstring)."""
    top = list(ET.fromstring(f"<fragment>{fragment}</fragment>"))
    tags = [e.tag for e in top]
    unknown = set(tags) - {"integrator", "shape", "medium", "texture", "volume", "emitter", "default", "bsdf"}
    assert not unknown, f"no rule to wrap top-level <{'>, <'.join(sorted(unknown))}> into a scene"
    of = {t: [source(e) for e in top if e.tag == t] for t in set(tags)}
    parts = of.get("default", []) + (of.get("integrator") or ['<integrator type="raymarch"/>']) + [SENSOR]
    if "shape" in of:
        assert not ({"medium", "texture", "volume"} & set(of)), \
            "a fragment with shapes and loose media/textures/volumes: no rule to wrap it"
        parts += of["shape"]
    else:
        media = of.get("medium", [])
        if not media:
            volumes = [e for e in top if e.tag == "volume"]
            if volumes and all(v.get("name") == "sigma_t" for v in volumes):
                media = ['<medium type="heterogeneous" name="interior">' + "".join(of["volume"])
                         + '<rgb name="albedo" value="0"/></medium>']
            else:
                textures = of.get("texture", [])
                if not any('name="transfer_function"' in t for t in textures):
                    textures = [TF] + textures
                media = ['<medium type="classified" name="interior">'
                         + ("".join(of["volume"]) if "volume" in of else GRID)
                         + "".join(textures)
                         + ('' if "volume" in of else '<float name="range_min" value="0"/>'
                            '<float name="range_max" value="255"/>')
                         + "</medium>"]
        parts += [f'<shape type="cube"><bsdf type="null"/>{m}</shape>' for m in media]
    parts += of.get("emitter") or ['<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>']
    parts += of.get("bsdf", [])
    return '<scene version="3.0.0">\n' + "\n".join(parts) + "\n</scene>\n"


def run_xml(block: Block, root: Path, tmp_path: Path) -> None:
    import mitsuba as mi

    code = block.code
    top = list(ET.fromstring(f"<fragment>{code}</fragment>"))
    whole = len(top) == 1 and top[0].tag == "scene"
    scene_file = root / "scenes" / "_doc_block.xml"
    scene_file.write_text(code if whole else wrap(code), encoding="utf-8")
    params = {}
    if whole:
        declared = {e.get("name") for e in top[0] if e.tag == "default"}
        params = {k: v for k, v in (("res", "16"), ("spp", "1")) if k in declared}
    scene = mi.load_file(str(scene_file), **params)
    film = scene.sensors()[0].film()
    if whole and int(np.prod(film.size())) > 64 * 64:
        return      # a whole scene at a size we cannot change: loading it is the check
    image = np.array(mi.render(scene, seed=1))
    assert image.size and np.isfinite(image).all(), f"{block.id}: non-finite pixels"


@pytest.mark.parametrize("fragment", [
    '<integrator type="raymarch"><float name="stepsize" value="0.01"/></integrator>',
    '<texture type="threecolour" name="transfer_function"><float name="mid_positon" value="0.3"/></texture>',
    '<shape type="cube"><bsdf type="null"/><medium type="classified" name="interior">'
    '<volume type="implicit_sphere" name="volume"><float name="radiu" value="0.8"/></volume></medium></shape>',
], ids=["integrator", "texture", "shape"])
def test_xml_runner_refuses_a_misspelt_property(fragment, root, tmp_path):
    """The runner's wrapping keeps what the fragment says: a misspelt property fails."""
    with pytest.raises(Exception, match="stepsize|mid_positon|radiu"):
        run_xml(Block("fragment.md", 1, "xml", fragment, 0, None), root, tmp_path)


# ---------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("block", RUN, ids=[b.id for b in RUN])
def test_doc_block(block: Block, root: Path, tmp_path: Path):
    if block.lang in PYTHON_LANGS:
        run_python(block, root, tmp_path)
    elif block.lang in SHELL_LANGS:
        run_shell(block, root, tmp_path)
    elif block.lang in XML_LANGS:
        run_xml(block, root, tmp_path)
    elif not block.lang:
        pytest.fail(f"{block.id}: a fence without a language: say ```python, ```sh, ```xml "
                    "(run) or ```text (not run), or mark it <!-- not run: reason -->")
    else:
        pytest.fail(f"{block.id}: no runner for ```{block.lang} blocks: "
                    "say ```text or mark it <!-- not run: reason -->")
