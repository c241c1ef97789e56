"""Atomic file output: write to a temporary file beside the target, then rename.

A target that exists and is not a regular file (a folder, a FIFO, a device, a socket)
is never replaced: the rename would put a regular file in its place. Every file
mtnftc writes goes through :func:`atomic_write_bytes`, which refuses such a target
(checked before writing and again just before the rename), and the command line
checks its output paths with :func:`file_target_problem` before any work starts.
Errors name the path the caller gave, never the temporary file.
"""

from __future__ import annotations

import errno
import math
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write_bytes", "atomic_write_text", "file_target_problem", "json_plain"]

_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)
_TEMP_STEM = 100  # characters of the target's name kept in the temporary file's name


def file_target_problem(path: str | Path) -> str | None:
    """Return why a regular file may not be written at ``path``, or None if it may.

    ``path`` may be absent, or a regular file (or a symbolic link to one). Anything else
    that exists there is kept: ``"is a folder, expected a file name"``, or ``"exists and
    is not a regular file (a FIFO)"`` (a character or block device, a socket).
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # absent (or unreadable): the write itself says why it fails
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "is a folder, expected a file name"
    kind = next((name for test, name in _KINDS if test(mode)), "not a file")
    return f"exists and is not a regular file ({kind})"


def _refuse(path: Path) -> None:
    problem = file_target_problem(path)
    if problem is not None:
        code = errno.EISDIR if problem.startswith("is a folder") else errno.EEXIST
        raise OSError(code, problem, str(path))


def atomic_write_bytes(path: Path, data: bytes | Callable[[BinaryIO], None]) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    ``data`` is the bytes, or a function that writes them to the binary file it is given
    (so that a large file is streamed, never held whole).

    Raises
    ------
    OSError
        If the file cannot be written, or ``path`` exists and is not a regular file
        (:func:`file_target_problem`; nothing is replaced). Its ``filename`` is ``path``.
    """
    path = Path(path)
    _refuse(path)
    path.parent.mkdir(parents=True, exist_ok=True)  # its error names the user's folder
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name[:_TEMP_STEM]}.", suffix=".tmp"
        )
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        _refuse(path)  # something may have been made there while this wrote
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if type(exc).__module__ != "builtins" or exc.errno is None:
            raise  # an error of the caller's writer (OutputWriteError...) says it already
        if exc.filename == str(path) and exc.filename2 is None:
            raise
        # Name the user's path, not the temporary file (or the folder) the error names.
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) atomically; see :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_plain(value):
    """Return ``value`` as JSON data: NumPy scalars as Python's, non-finite floats as None.

    Dicts (their keys as strings), lists and tuples are converted all the way down; JSON
    has no NaN or infinity, so a file written with ``allow_nan=False`` stays standard.
    """
    if isinstance(value, dict):
        return {str(k): json_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_plain(v) for v in value]
    if type(value).__module__ == "numpy":  # NumPy only when one of its scalars is met
        import numpy as np

        if isinstance(value, (np.floating, np.integer)):
            value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
