"""Progress bars for set-up work on large volumes (tqdm, on stderr, a terminal only).

A scene that names a 1024³ scan spends seconds before its first frame: reading the
file, converting its voxels to the float32 grid, finding the ranges of the bricks that
empty-space skipping needs. Each of these stages shows a bar in bytes when it handles
at least :data:`PROGRESS_BYTES` (64 MiB: about a second of work at this machine's
speed, less for reading) and stderr is a terminal; below that, or in a pipe or a log, it
is silent. A caller that passes its own ``progress`` (a callable taking a byte count)
gets the updates instead of a bar.
"""

from __future__ import annotations

import contextlib
import sys

#: Stages handling fewer bytes than this show no bar.
PROGRESS_BYTES = 64 << 20


@contextlib.contextmanager
def bytes_bar(total: int, desc: str, progress=None):
    """A context yielding ``update(n)`` for ``n`` more bytes done of ``total``: the
    caller's ``progress`` when given, else a tqdm bar when ``total`` reaches
    :data:`PROGRESS_BYTES` and stderr is a terminal, else None (nothing to call)."""
    if progress is not None:
        yield progress
        return
    if total < PROGRESS_BYTES or not sys.stderr.isatty():
        yield None
        return
    from tqdm import tqdm
    with tqdm(total=total, unit="B", unit_scale=True, unit_divisor=1024, desc=desc,
              file=sys.stderr, leave=False) as bar:
        yield bar.update
