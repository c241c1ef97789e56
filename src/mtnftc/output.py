"""The run folder: every file a run leaves behind, each written atomically.

A run folder holds

================ ===========================================================
file             content
================ ===========================================================
scenario.toml    the resolved scenario (``--set`` overrides applied)
timeseries.csv   every series (:meth:`SimulationResult.to_csv`)
metrics.json     the metrics; ``status`` says whether the run is partial
run.json         provenance: versions, engine, command line, seed, time
summary.txt      the summary the CLI prints, with the paper's claims check
<figure>.<fmt>   the figure set of :mod:`mtnftc.simulation.plotting` (``png`` by default); in the
                 ``paper`` style the paper's examples name them by figure number
                 (``fig2-tracking.png`` ... ``fig13-switching.png``)
================ ===========================================================

The whole folder is built in a hidden temporary folder beside it (same parent) and
renamed into place only once every file is written, ``run.json`` last; an existing
folder (``--force``) is replaced in that same rename. A failure, ``Ctrl-C`` or a
``SIGKILL`` while writing therefore leaves the old folder (or no folder) exactly as it
was, never a mix of old and new files. After a ``SIGKILL`` the temporary folder
(``.<name>.<random>.partial``) may remain beside the target; it is never read.

A write that fails after the checks raises :class:`OutputWriteError`, whose message
names the file (in the target folder) and the reason, e.g. ``cannot write
runs/x/metrics.json: No space left on device``.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import io
import json
import math
import os
import platform
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

from mtnftc._base.files import (  # atomic_write_text: for the commands' own files
    atomic_write_bytes,
    atomic_write_text,  # noqa: F401
    file_target_problem,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from mtnftc.simulation.result import SimulationResult

__all__ = [
    "FORMATS",
    "OutputFolderError",
    "OutputWriteError",
    "check_again",
    "check_output_file",
    "check_output_folder",
    "figure_bytes",
    "is_run_record",
    "run_info",
    "save_figure",
    "summary_text",
    "write_run",
]

FORMATS = ("png", "pdf", "svg")
DPI = 150
VERSIONED = ("mtnftc", "numpy", "scipy", "sympy", "matplotlib", "click", "numba")
DATA_FILES = ("scenario.toml", "timeseries.csv", "metrics.json", "summary.txt", "run.json")
_STAGE_SUFFIX = ".partial"
_OLD_SUFFIX = ".old"


class OutputFolderError(ValueError):
    """The output folder cannot be used (exists and is not empty, not writable...)."""


class OutputWriteError(OSError):
    """Writing the run folder failed (disk full, permission denied...); nothing was written.

    Parameters
    ----------
    action
        What failed, e.g. ``"cannot write"``.
    path
        The file or folder concerned, as the user named it (never the temporary folder).
    cause
        The underlying error.
    """

    def __init__(self, action: str, path: str | Path, cause: BaseException):
        reason = getattr(cause, "strerror", None) or str(cause) or type(cause).__name__
        super().__init__(getattr(cause, "errno", None), f"{action} {path}: {reason}")
        self.path = Path(path)
        self.reason = reason

    def __str__(self) -> str:
        return self.strerror


def check_output_folder(
    folder: str | Path, *, force: bool = False, own_run: str | None = None
) -> Path:
    """Check that a run may be written to ``folder``, without creating anything.

    Parameters
    ----------
    folder
        The run folder. It may not exist yet.
    force
        Accept an existing non-empty folder (its files of the same names are replaced).
    own_run
        A scenario name: accept, without ``force``, a folder that holds only an earlier
        run record of this scenario (see :func:`is_run_record`), which is then replaced
        as a whole. ``mtnftc reproduce`` uses this to replace its own output.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    OutputFolderError
        If ``folder`` is a file, a non-empty folder (without ``force``), or cannot be
        created or written.
    """
    path = Path(folder)
    if path.is_symlink() and not path.exists():
        raise OutputFolderError(
            f"{path}: is a symbolic link to {os.readlink(path)}, which does not exist"
        )
    if path.exists():
        if not path.is_dir():
            raise OutputFolderError(f"{path}: exists and is not a folder")
        entries = sorted(p.name for p in path.iterdir())
        if own_run is not None and not force:
            force = is_run_record(path, own_run)
        if entries and not force:
            raise OutputFolderError(
                f"{path}: output folder exists and is not empty (use --force to overwrite)"
            )
        foreign = [name for name in entries if not _is_run_entry(path, name)]
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise OutputFolderError(
                f"{path}: --force replaces a whole run folder, and this one holds files "
                f"that are not a run's ({shown}): move them or choose another folder"
            )
        _check_writable(path)
        _check_writable(_target(path).parent)
        return path
    parent = _existing_ancestor(path)
    if not parent.is_dir():
        raise OutputFolderError(f"{path}: cannot create the folder ({parent} is not a folder)")
    _check_writable(parent)
    return path


def refuse_foreign(path: Path, foreign: list[str], kind: str, owner: str) -> None:
    """Refuse ``--force`` on a folder ``path`` that holds ``foreign`` files (names).

    ``kind`` names what the command writes (``comparison``), ``owner`` whose files the
    others are not (``a comparison's``): the user's files are never replaced.
    """
    if foreign:
        foreign = sorted(foreign)
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise OutputFolderError(
            f"{path}: --force replaces a whole {kind} folder, and this one holds files "
            f"that are not {owner} ({shown}): move them or choose another folder"
        )


def check_again(check: Callable[[], object], during: str) -> Callable[[], None]:
    """Return ``check`` to run once more just before an output folder is moved into place.

    Its refusal then says that the folder changed ``during`` the work (``"the tune"``)
    and that nothing was written: the folder, and what appeared in it, is left as it is.
    """

    def again() -> None:
        try:
            check()
        except OutputFolderError as exc:
            raise OutputFolderError(
                f"{exc}; it changed while {during} ran: nothing written (the folder is left "
                "as it is)"
            ) from None

    return again


def check_empty_folder(out: Path) -> None:
    """Refuse an output folder that exists and is not an empty folder (a tune's, a search's).

    Raises
    ------
    OutputFolderError
        Naming the folder and the reason.
    """
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise OutputFolderError(f"{out}: output folder exists and is not empty (use another)")


def csv_cell(value) -> str:
    """Return one CSV cell of a study's table: floats read back bit for bit, booleans as TOML's."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if value != value else str(value))
    return str(value)


def check_output_file(path: str | Path, *, replace: bool = True) -> Path:
    """Check that a regular file may be written at ``path``, without creating anything.

    The one check of every file the command line writes on its own (``init``, ``report``,
    ``sweep --boundary``); files inside an output folder are checked by
    :func:`mtnftc._base.files.atomic_write_bytes` as they are written.

    Parameters
    ----------
    path
        The file. It may not exist yet, nor its folder.
    replace
        Accept an existing regular file (it is replaced); otherwise it is refused.

    Raises
    ------
    OutputFolderError
        If ``path`` is a folder, or exists and is not a regular file (a FIFO, a device,
        a socket: never replaced, ``replace`` or not), or is an existing file and not
        ``replace``, or its folder cannot be created or written.
    """
    path = Path(path)
    problem = file_target_problem(path)
    if problem is not None:
        raise OutputFolderError(f"{path}: {problem}")
    if os.path.lexists(path) and not replace:
        raise OutputFolderError(f"{path}: exists (use --force to overwrite)")
    parent = _existing_ancestor(path)
    if not parent.is_dir():
        raise OutputFolderError(f"{path}: cannot create the folder ({parent} is not a folder)")
    _check_writable(parent)
    return path


def is_run_record(folder: str | Path, scenario: str | None = None) -> bool:
    """Return whether ``folder`` holds only a run folder that mtnftc wrote.

    That is: a ``run.json`` that parses as mtnftc's provenance record (of ``scenario``,
    if given), and no file that a run does not write. Anything else (a folder a user
    filled, a half-written or foreign ``run.json``) is not a run record.
    """
    path = Path(folder)
    try:
        names = [p.name for p in path.iterdir()]
        info = json.loads((path / "run.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    if not isinstance(info, dict) or not isinstance(info.get("mtnftc_version"), str):
        return False
    if scenario is not None and info.get("scenario") != scenario:
        return False
    return all(_is_run_entry(path, name) for name in names)


def _is_run_entry(folder: Path, name: str) -> bool:
    """Return whether ``folder/name`` is a file a run writes: its name, and a regular file.

    A folder, FIFO or device under a run file's name is not a run's: replacing the run
    folder would remove it.
    """
    return _is_run_file(name) and (folder / name).is_file()


def _is_run_file(name: str) -> bool:
    """Return whether ``name`` is a file that a run writes (or an older run's temporary)."""
    from mtnftc.simulation._plot_style import figure_stem
    from mtnftc.simulation.plotting import FIGURES

    stems = {figure_stem(sc, figure, style) for figure in FIGURES for sc, style in _NUMBERINGS}
    figures = {f"{stem}.{fmt}" for stem in stems for fmt in FORMATS}
    if name in DATA_FILES or name in figures or name == "report.html":  # mtnftc report
        return True
    return name[:1] == "." and name[-4:] == ".tmp"


# The scenario names whose paper-style figures carry the paper's numbers (and the rest).
_NUMBERINGS = (("", "screen"), ("paper-example-1", "paper"), ("paper-example-2", "paper"))


def _target(path: Path) -> Path:
    """Return the folder that is really replaced: absolute, a symbolic link's target."""
    return Path(os.path.realpath(path) if path.is_symlink() else os.path.abspath(path))


def _existing_ancestor(path: Path) -> Path:
    for candidate in path.absolute().parents:
        if candidate.exists():
            return candidate
    return Path(path.absolute().anchor)  # pragma: no cover - the root always exists


def _check_writable(folder: Path) -> None:
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputFolderError(f"{folder}: folder is not writable")


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def run_info(
    result: SimulationResult,
    *,
    command: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
) -> dict:
    """Return the provenance of a run (the content of ``run.json``).

    Parameters
    ----------
    result
        The run.
    command
        The command line that made it (``None``: not run from the command line).
    overrides
        The ``KEY=VALUE`` overrides applied to the scenario.
    """
    from mtnftc._version import __version__
    from mtnftc.system.switching import RandomSwitching

    sc = result.scenario
    switching = sc.switching
    return {
        "mtnftc_version": __version__,
        "scenario": sc.name,
        "engine": result.engine,
        "status": result.status,
        "partial": result.status != "completed",
        "message": result.message,
        "command": list(command) if command is not None else None,
        "overrides": list(overrides),
        "seed": switching.seed if isinstance(switching, RandomSwitching) else None,
        "versions": _versions(),
        "platform": platform.platform(),
        "executable": sys.executable,
        "timestamp": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def _claims_lines(result: SimulationResult) -> list[str]:
    lines = []
    for claim, held, detail in result.claims():
        lines.append(f"  [{'held' if held else 'FAILED'}] {claim}: {detail}")
    return lines


def _status_line(result: SimulationResult) -> str:
    if result.status == "completed":
        held = [held for _, held, _ in result.claims()]
        if all(held):
            return f"status: completed, all {len(held)} claims held"
        return f"status: completed, {len(held) - sum(held)} of {len(held)} claims FAILED"
    return (
        f"status: PARTIAL: {result.status} at t={result.stop_time:.6g} s "
        f"(of {result.scenario.simulation.t_final:g} s): {result.message}"
    )


def _stop_lines(result: SimulationResult) -> list[str]:
    """Return where a partial run stopped: the error against the funnel, the inputs.

    A run that failed between output points shows its last one (and says when).
    """
    values = result.event.get("values") if result.status != "completed" else None
    if not values:
        return []
    p, plant = result.scenario.p, result.scenario.plant
    inputs = plant.input_values([values.get(f"u{j}", float("nan")) for j in range(1, p + 1)])
    where = "at the stop"
    at = result.event.get("values_time", result.stop_time)
    if at != result.stop_time:
        where = f"at the last output point (t = {at:.6g} s)"
    return [
        f"  {where}: gamma {values.get('gamma', float('nan')):.6g} in "
        f"({values.get('funnel_lower', float('nan')):.6g}, "
        f"{values.get('funnel_upper', float('nan')):.6g}), u_j {inputs}"
    ]


def _inner(m: dict) -> str:
    """Return the PPC's inner funnels' smallest margins, or nothing for other controllers."""
    inner = m.get("min_inner_funnel_margin")
    if inner is None:
        return ""
    return " (inner funnels: " + ", ".join(f"e{i + 2} {x:.4g}" for i, x in enumerate(inner)) + ")"


def _settled(m: dict) -> str:
    """Return the steady-state errors, or why there are none."""
    rms, peak = m["rms_tracking_error"], m["max_abs_tracking_error"]
    if not (math.isfinite(rms) and math.isfinite(peak)):
        return "no steady-state error (the run ended before)"
    return f"rms |gamma| {rms:.4g}, max |gamma| {peak:.4g}"


def summary_text(result: SimulationResult) -> str:
    """Return a short summary of a run: what ran, key metrics, the claims check, the status."""
    from mtnftc.simulation.metrics import claims_heading

    m, sc = result.metrics, result.scenario
    inputs = sc.plant.input_values(m["max_abs_input"])
    lines = [
        f"{sc.name}: n={sc.n}, p={sc.p}, s={sc.s}, t = 0..{result.t_end:.6g} s "
        f"of {m['t_final']:g} s, engine {result.engine}",
        f"  steps {m['n_steps']} (rejected {m['n_rejected']}), rhs evaluations {m['n_rhs']}",
        f"  min funnel margin {m['min_funnel_margin']:.4g}{_inner(m)}; after t = "
        f"{m['settle_time']:.3g} s: " + _settled(m),
        f"  max |u_j| {inputs}; control energy {m['control_energy']:.4g}",
        *_stop_lines(result),
        f"{claims_heading(result)}:",
        *_claims_lines(result),
        _status_line(result),
    ]
    return "\n".join(lines) + "\n"


def figure_bytes(fig: Figure, *, fmt: str = "png", dpi: int = DPI) -> bytes:
    """Return ``fig`` rendered in memory as a ``fmt`` file's bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return buf.getvalue()


def save_figure(fig: Figure, path: str | Path, *, fmt: str = "png", dpi: int = DPI) -> Path:
    """Render ``fig`` in memory and write it atomically to ``path``."""
    return atomic_write_bytes(Path(path), figure_bytes(fig, fmt=fmt, dpi=dpi))


def write_run(
    result: SimulationResult,
    folder: str | Path,
    *,
    fmt: str = "png",
    force: bool = False,
    command: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    figures: bool | str = True,
    own_run: str | None = None,
    style: str = "screen",
) -> Path:
    """Write a run folder (see the module documentation) and return its path.

    The folder appears (or replaces an existing one) only when every file is written;
    on any failure or ``KeyboardInterrupt`` nothing is left behind and an existing
    folder is untouched.

    Parameters
    ----------
    result
        The run, complete or partial (a partial run is marked as such in
        ``metrics.json``, ``run.json``, ``summary.txt`` and the figure titles).
    folder
        Where to write. Refused if it exists and is not empty, unless ``force``.
    fmt
        Figure format: ``png``, ``pdf`` or ``svg``.
    force
        Replace an existing run folder as a whole. A folder holding files that a run
        does not write is refused even so (they would be lost).
    command, overrides
        Recorded in ``run.json``.
    figures
        Which figures to write: ``"all"`` (or ``True``) the whole set, ``"summary"`` the
        overview only, ``"none"`` (or ``False``) none.
    own_run
        Replace, even without ``force``, an earlier run record of this scenario
        (see :func:`check_output_folder`).
    style
        Figure style, ``"screen"`` or ``"paper"`` (single-column figures named after the
        paper's figure numbers for its examples: ``fig2-tracking.png`` ...).

    Raises
    ------
    OutputFolderError
        If the folder cannot be used (checked before anything is written).
    OutputWriteError
        If writing fails (disk full, permission denied...); nothing is left behind.
    ValueError
        If ``fmt`` is not a known format.
    """
    if fmt not in FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    from mtnftc.scenario.files import scenario_to_toml
    from mtnftc.simulation.result import write_csv

    names = _figure_names(figures)
    from mtnftc.simulation._plot_style import get_style

    get_style(style)  # a bad style fails before anything is written
    path = check_output_folder(folder, force=force, own_run=own_run)

    def check() -> None:
        check_output_folder(path, force=force, own_run=own_run)

    with _staged_folder(path, check_again(check, "the run")) as write:
        write("scenario.toml", scenario_to_toml(result.scenario).encode("utf-8"))
        write("timeseries.csv", lambda fh: write_csv(result, fh))  # the one CSV writer
        write("metrics.json", result.metrics_json().encode("utf-8"))
        if names:
            _write_figures(result, write, fmt, names, style)
        write("summary.txt", summary_text(result).encode("utf-8"))
        info = run_info(result, command=command, overrides=overrides)
        write("run.json", (json.dumps(info, indent=2) + "\n").encode("utf-8"))  # last
    return path


Writer = Callable[[str, "bytes | Callable[[BinaryIO], None]"], None]


@contextlib.contextmanager
def _staged_folder(path: Path, check: Callable[[], object] | None = None) -> Iterator[Writer]:
    """Yield a writer of files into a temporary folder beside ``path``; then move it there.

    On leaving normally the temporary folder replaces ``path`` (one rename, or an atomic
    exchange with an existing folder). On any exception, ``KeyboardInterrupt`` included,
    it is removed, as are the parent folders this created, and ``path`` is untouched.

    ``check`` (the caller's check of ``path``, e.g. :func:`check_output_folder`) runs
    again just before the move: whatever appeared in ``path`` since the caller's first
    check (a file made while a tune ran) is then refused, never replaced.
    """
    target = _target(path)
    created = _make_parents(path, target.parent)
    stage: Path | None = None
    try:
        try:
            stage = Path(
                tempfile.mkdtemp(
                    dir=target.parent, prefix=f".{target.name}.", suffix=_STAGE_SUFFIX
                )
            )
        except OSError as exc:
            raise OutputWriteError("cannot create", path, exc) from exc

        def write(name: str, data: bytes | Callable[[BinaryIO], None], into=stage) -> None:
            try:
                with open(into / name, "xb") as fh:
                    if callable(data):
                        data(fh)
                    else:
                        fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            except OSError as exc:
                raise OutputWriteError("cannot write", path / name, exc) from exc

        yield write
        try:
            os.chmod(stage, 0o777 & ~_umask())  # mkdtemp makes 0700; give what mkdir would
        except OSError as exc:
            raise OutputWriteError("cannot write", path, exc) from exc
        _fsync_dir(stage)
        if check is not None:
            check()
        _move_into_place(stage, target, path)
        stage = None
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
            for folder in reversed(created):
                with contextlib.suppress(OSError):
                    folder.rmdir()


def _make_parents(path: Path, parent: Path) -> list[Path]:
    """Create ``parent`` and its missing ancestors; return those created, outermost first."""
    missing = [p for p in [parent, *parent.parents] if not p.exists()][::-1]
    for folder in missing:
        try:
            folder.mkdir()
        except FileExistsError:
            if not folder.is_dir():
                raise OutputWriteError(
                    "cannot create", path, NotADirectoryError(errno.ENOTDIR, f"{folder}")
                ) from None
        except OSError as exc:
            for done in reversed(missing[: missing.index(folder)]):
                with contextlib.suppress(OSError):
                    done.rmdir()
            raise OutputWriteError("cannot create", path, exc) from exc
    return missing


def _move_into_place(stage: Path, target: Path, path: Path) -> None:
    """Rename the complete ``stage`` to ``target``, replacing (then removing) an old folder."""
    if not os.path.lexists(target):
        try:
            os.rename(stage, target)
        except OSError as exc:
            raise OutputWriteError("cannot create", path, exc) from exc
        _fsync_dir(target.parent)
        return
    try:
        if _exchange(stage, target):  # atomic: the target is never missing
            old = stage
        else:
            old = Path(
                tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=_OLD_SUFFIX)
            )
            try:
                os.rename(target, old)  # onto the empty folder just made
            except BaseException:
                old.rmdir()
                raise
            try:
                os.rename(stage, target)
            except BaseException:
                os.rename(old, target)
                raise
    except OSError as exc:
        raise OutputWriteError("cannot replace", path, exc) from exc
    _fsync_dir(target.parent)
    shutil.rmtree(old, ignore_errors=True)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); return False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p]
    renameat2.argtypes += [ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False  # a file system without exchange: fall back to two renames
    raise OSError(code, os.strerror(code), str(b))


def _fsync_dir(folder: Path) -> None:
    """Flush a folder's entries to disk, where the platform allows it (best effort)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FIGURE_SETS = ("all", "summary", "none")


def _figure_names(figures: bool | str) -> tuple[str, ...]:
    """Return the figures of a set (:data:`FIGURE_SETS`, or True / False)."""
    if figures is True or figures == "all":
        from mtnftc.simulation.plotting import FIGURES

        return FIGURES
    if figures is False or figures == "none":
        return ()
    if figures == "summary":
        return ("overview",)
    raise ValueError(f"figures must be one of {', '.join(FIGURE_SETS)}, got {figures!r}")


def _write_figures(
    result: SimulationResult,
    write: Writer,
    fmt: str,
    names: Sequence[str] | None = None,
    style: str = "screen",
) -> None:
    from mtnftc.simulation._plot_style import figure_stem, get_style
    from mtnftc.simulation.plotting import FIGURES, plot_figure

    st = get_style(style)
    for name in FIGURES if names is None else names:
        with st.context():
            fig = plot_figure(result, name, style=st)
            data = figure_bytes(fig, fmt=fmt)
        fig.clear()
        write(f"{figure_stem(result.scenario.name, name, style)}.{fmt}", data)
