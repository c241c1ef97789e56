"""The kernel cache: generated modules, numba's machine code beside them, and what may run.

Layout of the cache folder (``$MTNFTC_CACHE_DIR``, else ``$XDG_CACHE_HOME/mtnftc`` or
``~/.cache/mtnftc``)::

    driver/  mtnftc_driver_<hash>.py   the structure-independent driver (one per
                                       mtnftc and numba version), compiled once
    models/  mtnftc_model_<hash>.py    one small model function per structure shape
    scenarios/  <hash>.json            what `mtnftc show` and `validate` print, per input
                                       (:mod:`mtnftc.cli._checked`; JSON, never executed)
    */__pycache__/                     numba's index (.nbi) and machine code (.nbc)
    */<name>.sha256                    SHA-256 of each of numba's files, as written

Trust model. The generated modules are loaded from the source text mtnftc has just
generated and checked against the file (``exec`` of that text; Python's bytecode
cache is never consulted). numba's files are pickles: they are loaded only when each
matches the digest recorded when it was written; otherwise they are deleted and
rebuilt (so a damaged entry is rebuilt once, and the run goes on compiled). The
folder is created owner-only; a folder (or a parent) that another user can write
to, or that the user does not own, is refused with a one-line warning and a private
temporary cache is used instead, as ssh does for its keys. Someone who can write as
the user can change the digests too: the cache is as trustworthy as the user's own
files, no more.

Concurrency: each entry is built under an exclusive lock (``<name>.lock``), so two
processes compiling the same new structure both succeed and leave one valid entry.
The ``models`` folder is kept under a size limit (``$MTNFTC_CACHE_MB``, default 256)
by removing the least recently used entries; ``driver`` keeps the three drivers used last.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import stat
import sys
import tempfile
import threading
import warnings
from pathlib import Path
from types import ModuleType

__all__ = ["CacheWarning", "cache_clear", "cache_dir", "cache_info", "load_module"]

log = logging.getLogger("mtnftc")
_LOCK = threading.Lock()
_FALLBACK: Path | None = None
DEFAULT_LIMIT_MB = 256
DRIVERS_KEPT = 3  # driver entries (one per mtnftc and numba version) kept in the cache


class CacheWarning(UserWarning):
    """The cache folder cannot be trusted or used; a private temporary one is used instead."""


def _configured() -> Path:
    env = os.environ.get("MTNFTC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mtnftc"


def _untrusted(path: Path) -> str | None:
    """Return why ``path`` (an existing folder) may not be trusted, or None."""
    info = path.lstat()
    if stat.S_ISLNK(info.st_mode):
        info = path.stat()
    if not stat.S_ISDIR(info.st_mode):
        return "it is not a folder"
    if info.st_uid != os.geteuid():
        return "it belongs to another user"
    if info.st_mode & 0o022:
        return "other users can write to it"
    for parent in path.resolve().parents:
        pinfo = parent.stat()
        writable = pinfo.st_mode & 0o022 and not pinfo.st_mode & stat.S_ISVTX
        if pinfo.st_uid not in (0, os.geteuid()) or writable:
            return f"other users can replace it (through {parent})"
    return None


def _private() -> Path:
    global _FALLBACK
    if _FALLBACK is None:
        _FALLBACK = Path(tempfile.mkdtemp(prefix="mtnftc-cache-"))
    return _FALLBACK


def cache_subfolder(name: str) -> Path | None:
    """Return the cache folder's subfolder ``name`` (created owner-only), or None.

    None when the cache folder cannot be created or trusted (another owner, writable by
    others): unlike :func:`cache_dir`, no private temporary folder stands in.
    """
    root = _configured()
    try:
        if not root.exists():
            root.mkdir(parents=True, mode=0o700)
            root.chmod(0o700)
        if _untrusted(root) is not None:
            return None
        folder = root / name
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return None
    return folder


def cache_dir() -> Path:
    """Return the cache folder, created owner-only; a private temporary one if it is unsafe."""
    path = _configured()
    try:
        if not path.exists():
            path.mkdir(parents=True, mode=0o700)
            path.chmod(0o700)
        reason = _untrusted(path)
    except OSError as exc:
        reason = f"it cannot be used ({exc.strerror or exc})"
    if reason is None:
        return path
    with _LOCK:
        first = _FALLBACK is None
        fallback = _private()
    if first:
        warnings.warn(
            f"mtnftc: not using the cache folder {path}: {reason}; compiling into the private "
            f"temporary folder {fallback} instead",
            CacheWarning,
            stacklevel=_caller_level(),
        )
    return fallback


_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep


def _caller_level() -> int:
    """Return the ``stacklevel`` of the first frame outside mtnftc, for ``cache_dir``'s warning.

    Python prints a warning's source line under it: the line of mtnftc that happened to
    ask for the cache first means nothing to the user, and made the warning two lines.
    Attributed to the user's own call instead (``python -c`` code has no source line:
    one line), as ``skip_file_prefixes`` does from Python 3.12 on. The command line
    prints every warning as one line of its own.
    """
    level, frame = 1, sys._getframe(2)  # cache_dir's caller is stacklevel 2
    while frame is not None:
        level += 1
        if not os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE):
            break
        frame = frame.f_back
    return level


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _numba_files(folder: Path, name: str) -> list[Path]:
    return sorted((folder / "__pycache__").glob(f"{name}.*"))


def _recorded(folder: Path, name: str) -> dict:
    try:
        data = json.loads((folder / f"{name}.sha256").read_text("utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _manifest_ok(folder: Path, name: str) -> bool:
    """Return whether every recorded numba file of ``name`` is there and as recorded.

    Files that are not recorded do not count: loading deletes them (:func:`_verify`).
    """
    recorded = _recorded(folder, name)
    cache = folder / "__pycache__"
    try:
        return bool(recorded) and all(_digest(cache / f) == d for f, d in recorded.items())
    except OSError:
        return False


def _verify(folder: Path, name: str) -> bool:
    """Delete every numba file of ``name`` that is not as recorded; return whether all were."""
    recorded, ok = _recorded(folder, name), True
    for f in _numba_files(folder, name):
        try:
            good = recorded.get(f.name) == _digest(f)
        except OSError:
            good = False
        if not good:
            f.unlink(missing_ok=True)
            ok = False
    return ok and bool(recorded)


def _purge_numba(folder: Path, name: str) -> None:
    for f in _numba_files(folder, name):
        f.unlink(missing_ok=True)
    (folder / f"{name}.sha256").unlink(missing_ok=True)


def _write_manifest(folder: Path, name: str) -> None:
    files = {f.name: _digest(f) for f in _numba_files(folder, name)}
    _write_private(folder / f"{name}.sha256", json.dumps(files, indent=1))


def _write_private(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def _locked(folder: Path, name: str):
    fd = os.open(folder / f"{name}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _exec(path: Path, name: str, source: str, build) -> ModuleType:
    """Execute generated ``source`` as module ``name``; never user text.

    The only sources are mtnftc's own: the driver (the text of its package modules
    :mod:`mtnftc.simulation.engines.kernel`) and a model (printed from validated SymPy objects and
    refused unless it passes :func:`mtnftc.simulation.engines._model._check_printed`'s allow-list).
    """
    module = ModuleType(name)
    module.__file__ = str(path)
    sys.modules[name] = module
    try:
        exec(compile(source, str(path), "exec"), module.__dict__)
        if build is not None:
            build(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


def load_module(kind: str, name: str, source: str, build=None) -> tuple[ModuleType, bool]:
    """Load the generated module ``name`` of ``kind`` (``driver`` or ``models``).

    ``source`` is the text just generated; the file is (re)written if it differs, and
    the module is executed from ``source`` itself. ``build(module)`` compiles (or loads
    from numba's cache) whatever must be ready before the module is used. Returns the
    module and whether numba's files were valid (False: they were rebuilt).
    """
    folder = cache_dir() / kind
    folder.mkdir(mode=0o700, exist_ok=True)
    path = folder / f"{name}.py"
    with _locked(folder, name):
        try:
            current = path.read_text("utf-8")
        except (OSError, UnicodeDecodeError):
            current = None
        if current != source:
            _purge_numba(folder, name)
            _write_private(path, source)
        valid = _verify(folder, name)
        try:
            module = _exec(path, name, source, build)
        except Exception as exc:  # a damaged entry the digests did not catch: rebuild once
            log.warning("mtnftc: rebuilding the cache entry %s (%s)", name, exc)
            _purge_numba(folder, name)
            module = _exec(path, name, source, build)
            valid = False
        _write_manifest(folder, name)
    if kind == "models":
        _prune(folder, keep=name, limit=_limit())
    else:  # drivers of other versions: keep the few used last
        _prune(folder, keep=name, limit=None, entries=DRIVERS_KEPT)
    return module, valid


def _entries(folder: Path) -> dict[str, list[Path]]:
    out: dict[str, list[Path]] = {}
    for f in folder.glob("mtnftc_*.py"):
        name = f.stem
        files = [f, *_numba_files(folder, name)]
        files += [p for p in (folder / f"{name}.sha256",) if p.exists()]
        out[name] = files
    return out


def _size(files) -> int:
    total = 0
    for f in files:
        with contextlib.suppress(OSError):
            total += f.stat().st_size
    return total


def _limit() -> int:
    try:
        return int(float(os.environ.get("MTNFTC_CACHE_MB", DEFAULT_LIMIT_MB)) * 2**20)
    except ValueError:
        return DEFAULT_LIMIT_MB * 2**20


def _last_used(files: list[Path]) -> float:
    with contextlib.suppress(OSError):
        return max(f.stat().st_mtime for f in files)
    return 0.0


def _prune(folder: Path, keep: str, limit: int | None, entries: int | None = None) -> None:
    """Remove the least recently used entries beyond ``limit`` bytes or ``entries`` entries."""
    with contextlib.suppress(OSError):
        os.utime(folder / f"{keep}.sha256")
    found = _entries(folder)
    total = sum(_size(f) for f in found.values())
    count = len(found)
    for name in sorted(found, key=lambda k: _last_used(found[k])):
        over_size = limit is not None and total > limit
        over_count = entries is not None and count > entries
        if not (over_size or over_count):
            break
        if name == keep:
            continue
        total -= _size(found[name])
        count -= 1
        for f in [*found[name], folder / f"{name}.lock"]:
            f.unlink(missing_ok=True)


def cache_info() -> dict:
    """Return the cache folder, its entries and their size."""
    root = cache_dir()
    out = {"folder": str(root), "limit_bytes": _limit()}
    for kind in ("driver", "models"):
        entries = _entries(root / kind) if (root / kind).is_dir() else {}
        out[kind] = {"entries": len(entries), "bytes": sum(_size(f) for f in entries.values())}
    records = list((root / "scenarios").glob("*.json"))
    out["scenarios"] = {"entries": len(records), "bytes": _size(records)}
    return out


def cache_clear(*, driver: bool = False) -> int:
    """Remove the model entries and scenario records (and with ``driver=True`` the driver).

    With the driver go the folders a driver build's second process left behind, should
    the build have been killed (``.segment-*``, :func:`._portable.start_segment_build`).
    Returns the bytes freed.
    """
    root = cache_dir()
    freed = 0
    for side in sorted(root.glob(".segment-*")) if driver else ():
        freed += _size(f for f in side.rglob("*") if f.is_file())
        shutil.rmtree(side, ignore_errors=True)
    if (root / "scenarios").is_dir():
        freed += _size((root / "scenarios").glob("*.json"))
        shutil.rmtree(root / "scenarios")
    for kind in ("models", "driver") if driver else ("models",):
        folder = root / kind
        if folder.is_dir():
            freed += sum(_size(f) for f in _entries(folder).values())
            shutil.rmtree(folder)
    return freed
