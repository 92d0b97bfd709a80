"""The ``mitvol`` command line.

    mitvol render SCENE.xml -o OUT.exr|.png [-D key=value ...] [--spp N] [--variant V]

Mitsuba's own ``mitsuba`` executable cannot load Python plugins, so scenes that
use mitvol's plugins are rendered with this command. Each subcommand lives in its
own function ``cmd_<name>`` with its parser built by ``add_<name>_parser``.

Errors, for every subcommand: one line on stderr, ``mitvol: <message>``, naming
what was refused, its value and what was expected; exit status 2 when the command
line is refused before any work starts (argparse's own errors included), 1 when
loading, rendering, reading or writing fails. Nothing is written on failure and an
existing output is left as it was. ``--debug`` (before or after the subcommand)
prints the Python traceback as well.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
import traceback
import warnings

from .dask.cli import add_render_many_parser, add_stats_parser
from .io.convert import add_convert_parser
from .io.info import add_info_parser
from .io.files import check_writable
from .io.images import IMAGE_ONLY, check_image_path, write_image_atomic
from .llvm import select_libllvm
from .viewer.cli import add_view_parser

#: The largest film side ``mitvol render`` accepts: 16384² pixels are 1 GiB per
#: float32 channel, and beyond it Dr.Jit fails inside its kernels instead of saying why.
MAX_FILM_SIDE = 16384

#: Mitsuba's limit on the samples of one rendering pass (pixels × spp).
MAX_SAMPLES = 2 ** 32

#: Seeds are 32-bit unsigned integers in Mitsuba's samplers.
SEED_LIMIT = 2 ** 32


class CommandError(ValueError):
    """A refusal that ``main`` reports as one line, ``mitvol: <message>``, with exit
    status ``status``: 2 when the command line itself is wrong, 1 when what it names
    fails (a scene, a file, a render). A ValueError, so that callers outside the
    command line (the viewer saving an image) take it as the bad value it reports."""

    def __init__(self, message: str, status: int = 1):
        super().__init__(message)
        self.status = status


def usage_error(message: str) -> CommandError:
    return CommandError(message, status=2)


class Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line like every other error of the command."""

    def error(self, message):
        # argparse prints the whole usage before the message; the usage is one --help away
        self.exit(2, f"mitvol: {message} (see {self.prog} --help)\n")


def parse_defines(items: list[str]) -> dict[str, str]:
    """``["key=value", ...]`` (Mitsuba's ``-D``) to a dict; a malformed item is refused."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise usage_error(f"-D {item!r} is invalid: expected key=value")
        out[key] = value
    return out


# ----------------------------------------------------------------- messages

_TRACEBACK = "Traceback (most recent call last):"
#: ``[parser.cpp:1718] ``: where in Mitsuba's C++ sources a message was raised.
_SOURCE_TAG = re.compile(r"\[[\w./\\-]+\.(?:cpp|h|hpp|inl):\d+\]\s*")
#: The location Mitsuba's XML parser puts before a plugin's own error.
_INSTANTIATE = re.compile(r'At (?P<file>.+?) \((?P<pos>line \d+, col \d+)\): failed to instantiate '
                          r'(?P<kind>\w+) plugin of type "(?P<type>[^"]+)": ')
#: ``ValueError: `` and the like before an exception's text (a Python type name).
_EXCEPTION_NAME = re.compile(r"^(?:[A-Za-z_]\w*\.)*[A-Za-z_]\w*(?:Error|Exception|Warning|Exit): ")


def _python_error(text: str) -> str:
    """The exception text at the end of a Python traceback that Mitsuba has put
    inside its own message (it wraps exceptions raised in a plugin's constructor)."""
    lines = text.rsplit(_TRACEBACK, 1)[1].split("\n")
    # The frames are indented ("  File ...", "    code", "    ^^^^"); the exception
    # (and its message, which may span lines) starts at the first line that is not.
    start = next((i for i, line in enumerate(lines) if line.strip() and not line[0].isspace()),
                 len(lines))
    error = "\n".join(lines[start:]).strip()
    if error.startswith(("KeyError:", "IndexError:")):
        return error            # their text is only the key: the name says what it means
    stripped = _EXCEPTION_NAME.sub("", error, count=1)
    return stripped if stripped.strip() else error


def clean_message(text: str) -> str:
    """Mitsuba's or Python's message as one line for a user: without the Python
    traceback inside it, without C++ source locations, keeping the scene file's
    line and column."""
    text = _SOURCE_TAG.sub("", str(text))
    if _TRACEBACK in text:
        text = text.split(_TRACEBACK, 1)[0] + _python_error(text)

    def location(m):
        # 'At scene.xml (line 3, col 5): failed to instantiate integrator plugin of
        # type "raymarch": raymarch: ...' -> 'scene.xml (line 3, col 5): raymarch: ...'
        # The plugin's name is kept where its own message does not start with it.
        rest = text[m.end():]
        plugin = "" if rest.startswith(f"{m['type']}:") else f'{m["kind"]} "{m["type"]}": '
        return f"{m['file']} ({m['pos']}): {plugin}"

    text = _INSTANTIATE.sub(location, text)
    # Lists ("Found unused parameters:\n  - $foo=3\n  - $bar=1") on one line
    text = re.sub(r":\s*\n\s*-\s+", ": ", text)
    text = re.sub(r"\n\s*-\s+", ", ", text)
    return " ".join(text.split())


def describe(e: BaseException) -> str:
    """An exception and its causes as one line: mi.render wraps plugin errors."""
    parts = []
    while e is not None:
        part = clean_message(str(e))
        if isinstance(e, (KeyError, IndexError)) or not part:
            part = f"{type(e).__name__}: {part}" if part else type(e).__name__
        if not any(part in p for p in parts):
            parts.append(part)
        # Dr.Jit's "error while performing a custom differentiable operation (see
        # above)" suppresses the context that holds the real error: follow it anyway.
        follow = not e.__suppress_context__ or "see above" in str(e)
        e = e.__cause__ or (e.__context__ if follow else None)
    return " <- ".join(p for p in parts if "see above" not in p) or "unknown error"


def _show_warning(message, category, filename, lineno, file=None, line=None):
    # One line per warning, as for errors; the source line of the warnings.warn
    # call is noise to someone running a command.
    print(f"mitvol: warning: {clean_message(str(message))}", file=file or sys.stderr)


# ----------------------------------------------------------------- render

def add_render_parser(sub) -> None:
    p = sub.add_parser("render", help="render a Mitsuba scene file that may use mitvol's plugins")
    p.add_argument("scene", help="Mitsuba XML scene file")
    p.add_argument("-o", "--output", required=True,
                   help="output image: .exr keeps every channel of the film (its AOVs included); "
                        ".png and .jpg are tonemapped to 8-bit sRGB (.png keeps an alpha channel), "
                        ".hdr and .pfm hold linear RGB; these four hold the image only and leave "
                        "out the AOVs, which the command says before rendering")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter, as $KEY in the scene file (repeatable)")
    p.add_argument("--spp", type=int, default=None,
                   help="samples per pixel, >= 1 (default: the scene's sampler)")
    p.add_argument("--variant", default="llvm_ad_rgb",
                   help="Mitsuba variant: llvm_ad_* or cuda_ad_*, RGB or mono (default: llvm_ad_rgb)")
    p.add_argument("--seed", type=int, default=0, help=f"sampler seed, 0 to {SEED_LIMIT - 1}")
    p.set_defaults(func=cmd_render)


def check_render_arguments(args) -> None:
    """Refuse what the command line alone shows to be wrong, before Mitsuba loads."""
    if not os.path.exists(args.scene):
        raise usage_error(f"scene {args.scene!r} does not exist")
    if not os.path.isfile(args.scene):
        raise usage_error(f"scene {args.scene!r} is not a file: expected a Mitsuba XML scene file")
    try:
        check_image_path(args.output)
    except ValueError as e:
        raise usage_error(str(e)) from e
    try:
        check_writable(args.output)
    except (OSError, ValueError) as e:
        raise usage_error(f"output {describe(e)}") from e
    if args.spp is not None and not 1 <= args.spp < 2 ** 32:
        raise usage_error(f"--spp {args.spp} is invalid: expected an integer >= 1 "
                          "(or no --spp for the scene's own sample count)")
    if not 0 <= args.seed < SEED_LIMIT:
        raise usage_error(f"--seed {args.seed} is invalid: expected an integer from 0 to {SEED_LIMIT - 1}")


def set_variant(name: str) -> None:
    """Make ``name`` the active variant, or refuse it naming the ones mitvol runs on."""
    import mitsuba as mi

    from . import register, supports

    usable = [v for v in mi.variants() if supports(v)]
    expected = (f"one of {', '.join(usable)} (a JIT variant with automatic differentiation: "
                "llvm_ad_* or cuda_ad_*, RGB or mono)")
    if name not in mi.variants():
        raise usage_error(f"--variant {name!r} is not a variant of this Mitsuba: expected {expected}")
    if not supports(name):
        raise usage_error(f"--variant {name!r} is not supported by mitvol: expected {expected}")
    try:
        mi.set_variant(name)
    except Exception as e:
        raise usage_error(f"--variant {name!r} is not available here: {describe(e)}") from e
    register()


def check_scene(scene, args) -> int:
    """The samples per pixel the render will take; refuses, before rendering, a film
    and a sample count that Mitsuba would fail on inside its kernels (or crash on:
    0 spp is a division by zero), and says which channels the output leaves out."""
    sensors = scene.sensors()
    if not sensors:
        raise CommandError(f"{args.scene}: the scene has no sensor: expected a <sensor> to render")
    sensor = sensors[0]
    film = sensor.film()
    for what, (w, h) in (("size", film.size()), ("crop size", film.crop_size())):
        if not (1 <= w <= MAX_FILM_SIDE and 1 <= h <= MAX_FILM_SIDE):
            raise CommandError(f"{args.scene}: the film's {what} {w}×{h} is invalid: expected a width "
                               f"and height from 1 to {MAX_FILM_SIDE} pixels")
    spp = args.spp if args.spp is not None else sensor.sampler().sample_count()
    if spp < 1:
        raise CommandError(f"{args.scene}: the sampler's sample_count is {spp}: expected at least 1 "
                           "sample per pixel (--spp N overrides the scene's)")
    w, h = film.crop_size()
    if w * h * spp > MAX_SAMPLES:
        raise CommandError(f"{args.scene}: {w}×{h} pixels at {spp} spp are {w * h * spp} samples: "
                           f"expected at most 2^32 = {MAX_SAMPLES} (Mitsuba's limit for one pass); "
                           "lower the resolution or spp")
    ext = check_image_path(args.output)
    # AOVs by the names the integrator was given ("d:depth" gives the channel "d.T")
    aovs = list(dict.fromkeys(name.split(".")[0] for name in scene.integrator().aov_names()))
    if ext in IMAGE_ONLY and aovs:
        print(f"mitvol: note: {args.output} holds the image only ({IMAGE_ONLY[ext]}): the AOVs "
              f"{', '.join(aovs)} are left out (write .exr to keep them)", file=sys.stderr)
    return spp


def cmd_render(args) -> int:
    check_render_arguments(args)
    import drjit as dr
    import mitsuba as mi

    set_variant(args.variant)
    t0 = time.perf_counter()
    try:
        scene = mi.load_file(args.scene, **args.defines)
    except Exception as e:
        message = describe(e)
        raise CommandError(message if args.scene in message else f"{args.scene}: {message}") from e
    t1 = time.perf_counter()
    spp = check_scene(scene, args)
    try:
        image = mi.render(scene, spp=spp, seed=args.seed)
        dr.eval(image)
        dr.sync_thread()
    except Exception as e:
        raise CommandError(f"rendering {args.scene} failed: {describe(e)}") from e
    t2 = time.perf_counter()
    write_image_atomic(scene.sensors()[0].film().bitmap(), args.output)
    print(f"mitvol: loaded {args.scene} in {t1 - t0:.3f} s, rendered in {t2 - t1:.3f} s "
          f"(including JIT compilation), wrote {args.output}")
    return 0


# ----------------------------------------------------------------- main

PARSERS = [add_render_parser, add_convert_parser, add_info_parser, add_view_parser, add_render_many_parser,
           add_stats_parser]


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="mitvol", description=__doc__.split("\n\n")[0])
    debug = "print the Python traceback of an error, not only its one-line message"
    parser.add_argument("--debug", action="store_true", help=debug)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in PARSERS:
        add(sub)
    for command in sub.choices.values():
        # Also after the subcommand; SUPPRESS so that it does not reset the main parser's
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug)
    return parser


def _one_line(message: str) -> str:
    """A refusal as ``mitvol: <message>``, on one line, whoever raised it."""
    message = clean_message(message)
    m = re.match(r"mitvol(?: (\w+))?: ", message)
    if m is not None:
        # 'mitvol convert: X' (raised by a subcommand) -> 'mitvol: convert: X'
        message = (f"{m[1]}: " if m[1] else "") + message[m.end():]
    return f"mitvol: {message}"


def main(argv: list[str] | None = None) -> int:
    select_libllvm()   # before anything imports drjit
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():     # restores the caller's showwarning (main in tests)
            warnings.showwarning = _show_warning
            if hasattr(args, "defines"):
                # Parsed once, here: a bad -D is refused before any subcommand's work,
                # and every subcommand gets the dictionary
                args.defines = parse_defines(args.defines)
            return args.func(args)
    except KeyboardInterrupt as e:
        error, status, message = e, 130, "mitvol: interrupted"
    except CommandError as e:
        error, status, message = e, e.status, _one_line(str(e))
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            raise
        error, status, message = e, 1, _one_line(str(e.code))
    except Exception as e:
        error, status, message = e, 1, _one_line(describe(e))
    if args.debug:
        traceback.print_exception(error)
    print(message, file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
