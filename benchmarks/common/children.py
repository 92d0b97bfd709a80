"""The command line of a benchmark that measures in one child process per LLVM target
(a process compiles for one target: :mod:`benchmarks.common.width`).

The script's ``child(target, runs, res, out)`` runs in each child and returns what it
measured, written to the JSON file it is given; ``measure(runs, res)`` starts the
children and collects their results; ``fragment(results)`` is the report's fragment.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main(argv, doc: str, child, measure, fragment, json_name: str, fragment_name: str) -> int:
    """Parses ``--runs``, ``--res`` and ``--out`` (and the children's hidden ``--child``
    and ``--json``), sets Mitsuba's variant, then runs this process's part."""
    from benchmarks.common.report import write_fragment

    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"))
    ap.add_argument("--child", help=argparse.SUPPRESS)          # this process's target
    ap.add_argument("--json", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401  (registers the plugins)

    if args.child:
        path = Path(args.json)
        path.write_text(json.dumps(child(args.child, args.runs, args.res, path.parent)))
        return 0
    write_fragment(args.out, json_name, fragment_name, measure(args.runs, args.res), fragment)
    return 0
