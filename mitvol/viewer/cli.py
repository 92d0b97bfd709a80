"""``mitvol view SCENE.xml``: the viewer's command line.

Kept apart from the server so that ``mitvol render`` does not import Flask.
"""

from __future__ import annotations

import math
import os


def add_view_parser(sub) -> None:
    p = sub.add_parser("view", help="interactive viewer in the browser (loopback only)")
    p.add_argument("scene", help="Mitsuba XML scene file")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter, as $KEY in the scene file (repeatable)")
    p.add_argument("--port", type=int, default=0, help="port (default: a free one)")
    p.add_argument("--host", default="127.0.0.1", help="loopback address to listen on (default: 127.0.0.1)")
    p.add_argument("--state", default=None, metavar="FILE",
                   help="where to keep what you set (default: SCENE.view.json beside the scene)")
    p.add_argument("--no-state", action="store_true", help="keep no state file")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    p.add_argument("--budget-ms", type=float, default=None, metavar="MS",
                   help="frame time to hold while dragging, by rendering fewer pixels (default: 50)")
    p.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    """Errors are one line (``SystemExit`` with the message): the parameter, the
    value and what was expected; no traceback."""
    try:
        from .server import serve
    except ImportError as e:
        raise SystemExit(f"mitvol: the viewer needs its web server ({e.name}): "
                         "pip install 'mitvol[viewer]'")
    if not os.path.isfile(args.scene):
        raise SystemExit(f"mitvol view: scene {args.scene!r} is invalid: expected an existing Mitsuba XML file")
    if not 0 <= args.port <= 65535:
        raise SystemExit(f"mitvol view: --port {args.port} is invalid: expected 0 (a free port) to 65535")
    defines = args.defines                  # a dict: parsed once by mitvol.cli.main
    import mitsuba as mi

    import mitvol
    if args.variant:
        if not mitvol.supports(args.variant):
            raise SystemExit(f"mitvol view: --variant {args.variant!r} is invalid: expected a JIT variant "
                             "with AD in RGB or mono, e.g. 'llvm_ad_rgb' or 'cuda_ad_rgb'")
        try:
            mi.set_variant(args.variant)
        except Exception as e:
            reason = " ".join(str(e).split())
            raise SystemExit(f"mitvol view: --variant {args.variant!r} is not available: {reason}")
    if args.budget_ms is not None and not (math.isfinite(args.budget_ms) and args.budget_ms > 0):
        raise SystemExit(f"mitvol view: --budget-ms {args.budget_ms:g} is invalid: expected a positive number "
                         "of milliseconds")
    state = False if args.no_state else (args.state or True)
    try:
        extra = {} if args.budget_ms is None else {"budget_ms": args.budget_ms}
        serve(args.scene, host=args.host, port=args.port, defines=defines,
              state_path=state, open_browser=args.open, **extra)
    except (ValueError, OSError) as e:
        raise SystemExit("mitvol view: " + " ".join(str(e).split()))
    return 0
