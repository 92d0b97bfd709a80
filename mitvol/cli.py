"""The ``mitvol`` command line.

    mitvol render SCENE.xml -o OUT.exr|.png [-D key=value ...] [--spp N] [--variant V]

Mitsuba's own ``mitsuba`` executable cannot load Python plugins, so scenes that
use mitvol's plugins are rendered with this command. Each subcommand lives in its
own function ``cmd_<name>`` with its parser built by ``add_<name>_parser``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from .io.convert import add_convert_parser
from .io.files import atomic_write
from .llvm import select_libllvm
from .viewer.cli import add_view_parser


def parse_defines(items: list[str]) -> dict[str, str]:
    """``["key=value", ...]`` (Mitsuba's ``-D``) to a dict; a malformed item is refused."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"mitvol: -D {item!r} is invalid: expected key=value")
        out[key] = value
    return out


def error_chain(e: BaseException) -> str:
    """An exception and its causes as one line: mi.render wraps plugin errors."""
    parts = []
    while e is not None:
        parts.append(str(e).strip())
        e = e.__cause__ or e.__context__
    return " <- ".join(p for p in parts if p and "see above" not in p) or "unknown error"


IMAGE_EXTENSIONS = (".exr", ".png", ".jpg", ".jpeg", ".hdr", ".pfm")


def check_image_path(path: str) -> str:
    """The lower-case extension of an output image path; refuses unknown formats."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in IMAGE_EXTENSIONS:
        raise SystemExit(f"mitvol: output {path!r} has an unsupported extension: "
                         f"expected one of {', '.join(IMAGE_EXTENSIONS)}")
    return ext


def write_image_atomic(bitmap, path: str) -> None:
    """Write ``bitmap`` to ``path`` (format from the extension) via a temporary file,
    so that a failed write never leaves a half-written image behind."""
    import mitsuba as mi

    ext = check_image_path(path)
    if ext in (".png", ".jpg", ".jpeg"):
        # 8-bit formats: tonemap to sRGB and drop AOV channels.
        bitmap = bitmap.split()[0][1] if len(bitmap.split()) > 1 else bitmap
        bitmap = bitmap.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    with atomic_write(path) as tmp:
        bitmap.write(tmp)


def add_render_parser(sub) -> None:
    p = sub.add_parser("render", help="render a Mitsuba scene file that may use mitvol's plugins")
    p.add_argument("scene", help="Mitsuba XML scene file")
    p.add_argument("-o", "--output", required=True, help="output image (.exr keeps AOVs, .png is tonemapped)")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter, as $KEY in the scene file (repeatable)")
    p.add_argument("--spp", type=int, default=0, help="samples per pixel (default: the scene's sampler)")
    p.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba variant (default: llvm_ad_rgb)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.set_defaults(func=cmd_render)


def cmd_render(args) -> int:
    if not os.path.isfile(args.scene):
        raise SystemExit(f"mitvol: scene {args.scene!r} does not exist")
    if args.spp < 0:
        raise SystemExit(f"mitvol: --spp {args.spp} is invalid: expected a value >= 0")
    check_image_path(args.output)
    import drjit as dr
    import mitsuba as mi

    try:
        mi.set_variant(args.variant)
    except Exception as e:
        raise SystemExit(f"mitvol: --variant {args.variant!r} is not available: {e}")
    import mitvol
    mitvol.register()

    defines = parse_defines(args.defines)
    try:
        t0 = time.perf_counter()
        scene = mi.load_file(args.scene, **defines)
        t1 = time.perf_counter()
        image = mi.render(scene, spp=args.spp, seed=args.seed)
        dr.eval(image)
        dr.sync_thread()
        t2 = time.perf_counter()
    except Exception as e:
        raise SystemExit(f"mitvol: rendering {args.scene} failed: {error_chain(e)}")
    write_image_atomic(scene.sensors()[0].film().bitmap(), args.output)
    print(f"mitvol: loaded {args.scene} in {t1 - t0:.3f} s, rendered in {t2 - t1:.3f} s "
          f"(including JIT compilation), wrote {args.output}")
    return 0


PARSERS = [add_render_parser, add_convert_parser, add_view_parser]


def main(argv: list[str] | None = None) -> int:
    select_libllvm()   # before anything imports drjit
    parser = argparse.ArgumentParser(prog="mitvol", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for add in PARSERS:
        add(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
