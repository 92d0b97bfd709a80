"""Byte-level file access shared by the readers and writers.

Two guarantees hold for every format: a reader checks that the file holds exactly
the bytes its header (or the caller) promises before it returns anything, and a
writer never leaves a half-written file under the target name (it writes a
temporary file in the same folder and renames it into place with ``os.replace``,
which is atomic on POSIX and Windows).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile

import numpy as np

from .progress import bytes_bar

#: Bytes per read or write call: large enough to run at disk speed, small enough
#: for a progress bar to move on a 512³ volume.
CHUNK_BYTES = 16 << 20


#: Characters refused in the name of a file mitvol writes: the C0 and C1 control
#: characters and DEL. A newline in a file name breaks every line-based tool and
#: log that later lists it, and is never what a user meant to type.
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f]")


def check_file_name(path) -> str:
    """``path`` as a string, or a clear error when it holds a control character."""
    path = os.fspath(path)
    bad = _CONTROL.search(path)
    if bad is not None:
        raise ValueError(f"{path!r}: the file name holds the control character {bad.group()!r} at "
                         f"position {bad.start()}: expected printable characters only")
    return path


def check_writable(path) -> str:
    """``path`` as a string when a file can be written there, else a clear error that
    names it: meant to be called before work that would be lost if the write failed."""
    path = check_file_name(path)
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path}: is a folder: expected the name of a file to write")
    if os.path.lexists(path) and not os.path.isfile(path):
        # os.replace would replace a device or a pipe by a regular file
        raise ValueError(f"{path}: exists and is not a regular file: expected a file to replace")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.exists(folder):
        raise FileNotFoundError(f"{path}: cannot be written: the folder {folder} does not exist")
    if not os.path.isdir(folder):
        raise NotADirectoryError(f"{path}: cannot be written: {folder} is not a folder")
    name_bytes = len(os.fsencode(os.path.basename(path)))
    if name_bytes > _name_max(folder):
        # said now: the temporary file would be written, then fail to take this name
        raise OSError(f"{path}: cannot be written: the file name is {name_bytes} bytes long, "
                      f"expected at most {_name_max(folder)}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"{path}: cannot be written: no permission to create files in {folder}")
    return path


def _name_max(folder: str) -> int:
    """The longest file name, in bytes, the file system of ``folder`` allows."""
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):     # not POSIX, or not said
        return 255


@contextlib.contextmanager
def atomic_write(path: str):
    """Yields a temporary path next to ``path``; moves it onto ``path`` on success.

    The temporary name keeps ``path``'s extension, since some writers (pynrrd)
    choose the layout from it. On any exception the temporary file is removed and
    ``path`` is left as it was. A ``path`` that cannot be written is refused with
    an ``OSError`` (or ``ValueError``) naming it, before anything is written.
    """
    path = check_writable(path)
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    ext = ".nii.gz" if base.endswith(".nii.gz") else os.path.splitext(base)[1]
    try:
        # A short prefix, so that the temporary name fits wherever ``path`` itself fits
        # (file names are limited to 255 bytes)
        fd, tmp = tempfile.mkstemp(prefix=f".{base[:32]}.", suffix=ext[:16], dir=folder)
    except OSError as e:
        raise type(e)(f"{path}: cannot be written: {e.strerror or e}") from e
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates the file private (0600); give it the mode a plain open() would.
        os.chmod(tmp, _default_mode(path))
        try:
            os.replace(tmp, path)
        except OSError as e:
            raise type(e)(f"{path}: cannot be replaced: {e.strerror or e}") from e
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _default_mode(path: str) -> int:
    """The mode of the file ``path`` replaces, or 0666 less the umask for a new one."""
    try:
        return os.stat(path).st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def require_file(path: str) -> str:
    """``path`` as a string, or a clear error when it is not a readable file."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise ValueError(f"{path}: is not a regular file")
    return path


def in_file(path: str, error: Exception) -> ValueError:
    """``error`` as a ValueError whose message starts with ``path``: the checks shared by
    every format (dims, spacing, types) do not know which file they are checking."""
    message = str(error)
    return ValueError(message if message.startswith(f"{path}:") else f"{path}: {message}")


def check_count(value, parameter: str, minimum: int, path: str) -> int:
    """``value`` as an int >= ``minimum``; a fraction or a non-number is refused, not
    truncated (``channels = 2.5`` is a mistake, not 2)."""
    try:
        number = int(value)
        exact = float(value) == number
    except (TypeError, ValueError, OverflowError):
        number, exact = None, False
    if not exact or number < minimum or isinstance(value, bool):
        raise ValueError(f"{path}: {parameter} = {value!r} is invalid: expected an integer >= {minimum}")
    return number


def check_index(value, parameter: str, n: int, path: str, data: str, axis: str = "",
                missing: str | None = None) -> int:
    """The index ``value`` picks among the ``n`` channels or time points of ``data`` (a
    description: ``"TIFF axes TZCYX (shape …)"``), 0 where none is given and ``n`` is 1;
    a one-line refusal otherwise. ``axis`` names the axis in the messages where the
    format names axes; ``missing`` is given where ``data`` has no such axis (then only
    0 or none is accepted) and is what the refusal calls it."""
    what = "channels" if parameter == "channel" else "time points"
    on = f" on axis {axis}" if axis else ""
    if value is None:
        if n == 1:
            return 0
        raise ValueError(f"{path}: {data} hold {n} {what}{on}: expected {parameter}= to pick one "
                         f"(0 to {n - 1})")
    index = check_count(value, parameter, 0, path)
    if missing is not None and index != 0:
        raise ValueError(f"{path}: {parameter} = {value!r} is invalid: the {data} have no {missing} "
                         f"axis: expected {parameter} 0 or none")
    if index >= n:
        raise ValueError(f"{path}: {parameter} = {value!r} is invalid: the {data} have {n}{on}: "
                         f"expected 0 to {n - 1}")
    return index


def describe_bytes(n: int) -> str:
    """``n`` bytes for a message: exact, with a readable size where it helps."""
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n} bytes ({n / size:.1f} {unit})"
    return f"{n} bytes"


def check_size(path: str, found: int, expected: int, what: str) -> None:
    """Refuse a file whose size ``found`` is not ``expected``; ``what`` explains
    where ``expected`` comes from (e.g. "256×256×256 uint8 voxels")."""
    if found == expected:
        return
    if found == 0:
        verdict = "the file is empty"
    elif found < expected:
        verdict = f"the file is truncated ({describe_bytes(expected - found)} missing)"
    else:
        verdict = f"the file is too long ({describe_bytes(found - expected)} extra)"
    raise ValueError(f"{path}: file holds {describe_bytes(found)}, but {what} need "
                     f"{describe_bytes(expected)}: {verdict}")


def read_array(path: str, offset: int, dtype: np.dtype, count: int, progress=None,
               float32: bool = False) -> np.ndarray:
    """``count`` items of ``dtype`` (any byte order) from ``path`` at byte ``offset``,
    as a native-byte-order array. ``progress(n)`` is called with each chunk's size
    (without one, a large read shows a bar on a terminal: :mod:`mitvol.io.progress`).

    ``float32``: the values as float32 (``astype``'s values). Types of at most 4 bytes
    are widened in place: the file's bytes are read into the *end* of the float32
    buffer and converted front to back, each slab written below the bytes still to
    be read, so a uint8 volume takes 4 bytes per voxel at its peak, not 5."""
    dtype = np.dtype(dtype)
    if not float32 or dtype.itemsize > 4:
        out = np.empty(count, dtype)
        _read_into(path, offset, memoryview(out).cast("B"), progress)
        out = to_native(out)
        return out.astype(np.float32) if float32 else out
    out = np.empty(count, np.float32)
    tail = out.view(np.uint8)[out.nbytes - count * dtype.itemsize:]
    _read_into(path, offset, memoryview(tail), progress)
    source = tail.view(dtype)
    if not dtype.isnative:
        source = source.byteswap(inplace=True).view(dtype.newbyteorder("="))
    # Slab [a, b) writes bytes [4a, 4b) and reads those from 4n - s(n - a) on (s: the
    # item size): below every unread item for b ≤ n; numpy buffers the last slabs, whose
    # source and destination overlap
    step = CHUNK_BYTES // 4
    for a in range(0, count, step):
        out[a:a + step] = source[a:a + step]
    return out


def _read_into(path: str, offset: int, view: memoryview, progress) -> None:
    """Fill ``view`` (bytes) from ``path`` at byte ``offset``, in chunks."""
    with open(path, "rb") as f, bytes_bar(len(view), f"reading {os.path.basename(path)}", progress) as update:
        f.seek(offset)
        done = 0
        while done < len(view):
            n = f.readinto(view[done:done + CHUNK_BYTES])
            if not n:
                raise ValueError(f"{path}: file ended after {describe_bytes(offset + done)}, "
                                 f"expected {describe_bytes(offset + len(view))}")
            done += n
            if update is not None:
                update(n)


def write_array(f, array: np.ndarray, progress=None) -> None:
    """Write ``array``'s bytes (C order) to the open binary file ``f`` in chunks."""
    view = memoryview(np.ascontiguousarray(array)).cast("B")
    for start in range(0, len(view), CHUNK_BYTES):
        chunk = view[start:start + CHUNK_BYTES]
        f.write(chunk)
        if progress is not None:
            progress(len(chunk))


def to_native(array: np.ndarray) -> np.ndarray:
    """``array`` in the machine's byte order (a copy only when it has to swap)."""
    if array.dtype.byteorder in ("=", "|") or array.dtype.isnative:
        return array
    return array.byteswap().view(array.dtype.newbyteorder("="))
