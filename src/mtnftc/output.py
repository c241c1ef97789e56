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
<figure>.<fmt>   the figure set of :mod:`mtnftc.plotting` (``png`` by default)
================ ===========================================================

Each file is written to a temporary file beside it and renamed, so a reader (or an
interrupted run) never sees a half-written file.
"""

from __future__ import annotations

import io
import json
import math
import os
import platform
import sys
from collections.abc import Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

from ._io import atomic_write_bytes, atomic_write_text

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .result import SimulationResult

__all__ = [
    "FORMATS",
    "OutputFolderError",
    "check_output_folder",
    "run_info",
    "save_figure",
    "summary_text",
    "write_run",
]

FORMATS = ("png", "pdf", "svg")
DPI = 150
VERSIONED = ("mtnftc", "numpy", "scipy", "sympy", "matplotlib", "click", "numba")


class OutputFolderError(ValueError):
    """The output folder cannot be used (exists and is not empty, not writable...)."""


def check_output_folder(folder: str | Path, *, force: bool = False) -> Path:
    """Check that a run may be written to ``folder``, without creating anything.

    Parameters
    ----------
    folder
        The run folder. It may not exist yet.
    force
        Accept an existing non-empty folder (its files of the same names are replaced).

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
    if path.exists():
        if not path.is_dir():
            raise OutputFolderError(f"{path}: exists and is not a folder")
        if not force and any(path.iterdir()):
            raise OutputFolderError(
                f"{path}: output folder exists and is not empty (use --force to overwrite)"
            )
        _check_writable(path)
        return path
    parent = _existing_ancestor(path)
    if not parent.is_dir():
        raise OutputFolderError(f"{path}: cannot create the folder ({parent} is not a folder)")
    _check_writable(parent)
    return path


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
    from . import __version__
    from .switching import RandomSwitching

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
        f"status: PARTIAL: {result.status} at t={result.t_end:.6g} s "
        f"(of {result.scenario.simulation.t_final:g} s): {result.message}"
    )


def _stop_lines(result: SimulationResult) -> list[str]:
    """Return where a partial run stopped: the error against the funnel, the inputs."""
    values = result.event.get("values") if result.status != "completed" else None
    if not values:
        return []
    p = result.scenario.p
    inputs = ", ".join(f"{values.get(f'u{j}', float('nan')):.4g}" for j in range(1, p + 1))
    return [
        f"  at the stop: gamma {values.get('gamma', float('nan')):.6g} in "
        f"({values.get('funnel_lower', float('nan')):.6g}, "
        f"{values.get('funnel_upper', float('nan')):.6g}), u_j {inputs}"
    ]


def _settled(m: dict) -> str:
    """Return the steady-state errors, or why there are none."""
    rms, peak = m["rms_tracking_error"], m["max_abs_tracking_error"]
    if not (math.isfinite(rms) and math.isfinite(peak)):
        return "no steady-state error (the run ended before)"
    return f"rms |gamma| {rms:.4g}, max |gamma| {peak:.4g}"


def summary_text(result: SimulationResult) -> str:
    """Return a short summary of a run: what ran, key metrics, the claims check, the status."""
    m, sc = result.metrics, result.scenario
    inputs = ", ".join(f"{x:.4g}" for x in m["max_abs_input"])
    lines = [
        f"{sc.name}: n={sc.n}, p={sc.p}, s={sc.s}, t = 0..{result.t_end:.6g} s "
        f"of {m['t_final']:g} s, engine {result.engine}",
        f"  steps {m['n_steps']} (rejected {m['n_rejected']}), rhs evaluations {m['n_rhs']}",
        f"  min funnel margin {m['min_funnel_margin']:.4g}; after t = {m['settle_time']:.3g} s: "
        + _settled(m),
        f"  max |u_j| {inputs}; control energy {m['control_energy']:.4g}",
        *_stop_lines(result),
        "claims of the paper (Theorem 1):",
        *_claims_lines(result),
        _status_line(result),
    ]
    return "\n".join(lines) + "\n"


def save_figure(fig: Figure, path: str | Path, *, fmt: str = "png", dpi: int = DPI) -> Path:
    """Render ``fig`` in memory and write it atomically to ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return atomic_write_bytes(Path(path), buf.getvalue())


def write_run(
    result: SimulationResult,
    folder: str | Path,
    *,
    fmt: str = "png",
    force: bool = False,
    command: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    figures: bool = True,
) -> Path:
    """Write a run folder (see the module documentation) and return its path.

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
        Write into an existing non-empty folder, replacing the files of a run (figures
        of an earlier run in another format are removed; other files are kept).
    command, overrides
        Recorded in ``run.json``.
    figures
        Write the figures too.

    Raises
    ------
    OutputFolderError
        If the folder cannot be used (checked before anything is written).
    ValueError
        If ``fmt`` is not a known format.
    """
    if fmt not in FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    from .scenario_file import scenario_to_toml

    path = check_output_folder(folder, force=force)
    path.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path / "scenario.toml", scenario_to_toml(result.scenario))
    result.to_csv(path / "timeseries.csv")
    atomic_write_text(path / "metrics.json", result.metrics_json())
    info = run_info(result, command=command, overrides=overrides)
    atomic_write_text(path / "run.json", json.dumps(info, indent=2) + "\n")
    if figures:
        _write_figures(result, path, fmt)
    atomic_write_text(path / "summary.txt", summary_text(result))
    _remove_stale_figures(path, fmt if figures else None)
    return path


def _remove_stale_figures(folder: Path, fmt: str | None) -> None:
    """Remove figures of an earlier run (other formats) that this run did not rewrite."""
    from .plotting import FIGURES

    for name in FIGURES:
        for other in FORMATS:
            if other != fmt:
                (folder / f"{name}.{other}").unlink(missing_ok=True)


def _write_figures(result: SimulationResult, folder: Path, fmt: str) -> None:
    from .plotting import FIGURES, plot_figure

    for name in FIGURES:
        fig = plot_figure(result, name)
        save_figure(fig, folder / f"{name}.{fmt}", fmt=fmt)
        fig.clear()
