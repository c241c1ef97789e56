"""Export a scenario's controller as stand-alone code: :func:`export`.

The controller of (14), (20), (28), (36), (45)-(49) is taken out of the simulator as
dependency-free source: C99 (``NAME.h``, ``NAME.c``, a ``Makefile`` and a tiny example
program) or one pure-Python module (``NAME.py``, only :mod:`math`). Both offer

``init``
    the initial estimates ``betahat_1..n(0)`` and ``betahat_F(0)``;
``control(t, x, betahat, betahat_F, mode, phase)``
    the continuous-time law: the commands ``u_j = rho_j v0`` (6) and the estimates'
    derivatives (49), (48), without any update;
``step(t, x_measured, mode, fault_phase, state)``
    the commands at ``t``, then the estimates advanced over one sample time ``T`` by the
    exact zero-order-hold solution of (48), (49) with the forcing held over the sample:
    ``b(k+1) = e^{-Lambda T} b(k) + (1 - e^{-Lambda T}) / Lambda * z^2 S^T S / (2 c^2)``;
``set_stuck(state, slot, value)``
    only with stuck faults: the value a stuck actuator is locked at, which the host tells
    the controller (``control`` then takes the slots' values too).

Everything the law needs is generated from the validated scenario: the funnel, the
gains, the MTN basis, inputs and order, ``y_d`` and its derivatives (SymPy's code
printers on the parsed expressions, never the user's text), the controller's ``h'`` and
locked sum (8) per mode and fault phase (what it knows: ``fault_aware``), and ``rho``.
A gradual loss of effectiveness makes ``h'`` a function of ``t`` (:class:`Ramps`); a
stuck actuator's value is the host's to tell (:attr:`ControllerData.stuck_slot`). Without
either, the export is the constant tables alone.
Before writing, the scenario is simulated sampled at the export's sample time
(:func:`sampled_check`); a run that fails refuses the export unless ``force``.
The output folder is written as :func:`mtnftc.output.write_run` writes a run: staged
beside the target and renamed into place once complete. See docs/export.md.
"""

from __future__ import annotations

import json
import keyword
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

from mtnftc.errors import ScenarioError
from mtnftc.export.data import ControllerData, Ramps, controller_data
from mtnftc.output import (
    OutputFolderError,
    _check_writable,
    _existing_ancestor,
    _staged_folder,
    _target,
    refuse_foreign,
)
from mtnftc.scenario.core import Scenario

__all__ = [
    "LANGUAGES",
    "ControllerData",
    "Ramps",
    "SampledCheck",
    "controller_data",
    "export",
    "export_files",
    "export_with_check",
    "sampled_check",
]

LANGUAGES = ("c", "python")
MAX_PREFIX = 40
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# C99's keywords (6.4.1), and names that would shadow the headers or module the code includes.
_C_RESERVED = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while _Bool _Complex _Imaginary "
    "main math stdio errno".split()
)


@dataclass(frozen=True)
class SampledCheck:
    """The verdict of the sampled simulation :func:`export` runs before it writes.

    The scenario with ``implementation.sample_time`` set to the export's ``T`` (its
    other implementation settings kept), simulated to ``t_final``: the closed loop
    the exported ``step`` makes with the plant, sampled every ``T``.

    Attributes
    ----------
    sample_time
        ``T``.
    status, message
        The run's (:class:`~mtnftc.simulation.result.SimulationResult`), or ``"not_run"`` and why
        the sampled scenario could not be built (``implementation`` settings that do not
        fit ``T``, more samples than ``simulation.max_steps``).
    t_end
        Where the run stopped (``None`` if it did not run).
    engine
        The engine that ran it.
    """

    sample_time: float
    status: str
    message: str
    t_end: float | None = None
    engine: str = ""

    @property
    def passed(self) -> bool:
        """Whether the sampled run reached ``t_final`` (inside the funnel, bounded)."""
        return self.status == "completed"

    def summary(self) -> str:
        """Return the verdict on one line."""
        stopped = not (self.t_end is None or self.passed or "t = " in self.message)
        where = f" at t = {self.t_end:.4g} s" if stopped else ""
        return (
            f"the sampled simulation at T = {self.sample_time:g} s: {self.status}{where} "
            f"({self.message})"
        )

    def to_json(self) -> dict:
        """Return the verdict as ``export.json`` records it."""
        return {
            "sample_time": self.sample_time,
            "passed": self.passed,
            "status": self.status,
            "message": self.message,
            "t_end": self.t_end,
            "engine": self.engine,
        }


def sampled_check(sc: Scenario, sample_time: float, *, engine: str = "auto") -> SampledCheck:
    """Simulate ``sc`` sampled every ``sample_time`` seconds; return the verdict.

    Raises
    ------
    KeyboardInterrupt
        If the run was interrupted (it has no verdict).
    """
    from dataclasses import replace

    from mtnftc.simulation.simulate import simulate

    T = float(sample_time)
    try:
        sampled = replace(sc, implementation=replace(sc.implementation, sample_time=T))
    except ScenarioError as exc:
        return SampledCheck(T, "not_run", f"the sampled scenario is refused: {exc}")
    result = simulate(sampled, engine=engine)
    if result.status == "interrupted":
        raise KeyboardInterrupt
    return SampledCheck(T, result.status, result.message, float(result.t_end), result.engine)


def default_prefix(name: str) -> str:
    """Return a C and Python identifier made from a scenario name (``paper_example_1``)."""
    text = re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_").lower()[:MAX_PREFIX]
    if not text or text[0].isdigit() or _reserved(text):
        text = f"mtn_{text}"[:MAX_PREFIX].rstrip("_")
    return text


def check_prefix(prefix: object) -> str:
    """Return ``prefix`` if it names a C and a Python identifier, else raise.

    A prefix is ASCII letters, digits and ``_``, not starting with a digit, at most
    :data:`MAX_PREFIX` characters, neither a C99 nor a Python keyword, not the name of
    a standard-library module (``sys.stdlib_module_names``: ``json.py`` beside a
    program shadows ``json``) and not starting with ``_`` (names the C standard
    reserves start with ``_`` and a capital or ``__``). One rule for both languages,
    so that a prefix serves either.
    """
    if not isinstance(prefix, str):
        raise ScenarioError(f"expected a string, got {type(prefix).__name__}", key="prefix")
    shown = repr(prefix) if len(prefix) <= 60 else repr(prefix[:57] + "...")
    if not _IDENTIFIER.match(prefix):
        raise ScenarioError(
            f"{shown} is not a C identifier (letters, digits and _, not starting with a digit)",
            key="prefix",
        )
    if prefix.startswith("_"):
        raise ScenarioError(f"{shown} starts with _ (reserved in C)", key="prefix")
    if len(prefix) > MAX_PREFIX:
        raise ScenarioError(f"has {len(prefix)} characters, at most {MAX_PREFIX}", key="prefix")
    if prefix in _C_RESERVED or keyword.iskeyword(prefix):
        raise ScenarioError(
            f"{shown} is reserved (a C or Python keyword, or a header the code includes)",
            key="prefix",
        )
    if prefix in sys.stdlib_module_names:
        raise ScenarioError(
            f"{shown} names a module of Python's standard library: {prefix}.py would "
            f"shadow it for every program beside it that imports {prefix}",
            key="prefix",
        )
    return prefix


def _reserved(name: str) -> bool:
    """Whether ``name`` is refused by :func:`check_prefix` although an identifier."""
    return name in _C_RESERVED or keyword.iskeyword(name) or name in sys.stdlib_module_names


def export_files(data: ControllerData, lang: str, prefix: str) -> dict[str, str]:
    """Return the files of an export, name -> text (nothing is written)."""
    if lang == "c":
        from mtnftc.export.c import c_files

        return c_files(data, prefix)
    if lang == "python":
        from mtnftc.export.python import python_files

        return python_files(data, prefix)
    raise ScenarioError(f"must be one of {', '.join(LANGUAGES)}, got {lang!r}", key="lang")


def _owned_names(prefix: str) -> set[str]:
    """Names an export (either language) or its Makefile may leave in the folder."""
    return {
        f"{prefix}.h",
        f"{prefix}.c",
        f"{prefix}.py",
        f"{prefix}_example.c",
        "Makefile",
        "export.json",
        "scenario.toml",
        f"{prefix}.o",
        f"{prefix}_example.o",
        f"lib{prefix}.a",
        f"{prefix}_example",
        "__pycache__",
    }


def check_export_folder(folder: str | Path, prefix: str, *, force: bool = False) -> Path:
    """Check that an export may be written to ``folder``, creating nothing.

    As :func:`mtnftc.output.check_output_folder` checks a run folder: a new or empty
    folder is fine; an existing non-empty one needs ``force``, and then may hold only
    the files an export of ``prefix`` writes (and its Makefile builds), all replaced.

    Raises
    ------
    OutputFolderError
        If the folder cannot be used.
    """
    path = Path(folder)
    if path.is_symlink() and not path.exists():
        raise OutputFolderError(
            f"{path}: is a symbolic link to {os.readlink(path)}, which does not exist"
        )
    if not path.exists():
        parent = _existing_ancestor(path)
        if not parent.is_dir():
            raise OutputFolderError(f"{path}: cannot create the folder ({parent} is not a folder)")
        _check_writable(parent)
        return path
    if not path.is_dir():
        raise OutputFolderError(f"{path}: exists and is not a folder")
    entries = sorted(p.name for p in path.iterdir())
    if entries and not force:
        raise OutputFolderError(
            f"{path}: output folder exists and is not empty (use --force to overwrite)"
        )
    foreign = [name for name in entries if name not in _owned_names(prefix)]
    refuse_foreign(path, foreign, "export", f"an export's of prefix {prefix!r}")
    _check_writable(path)
    _check_writable(_target(path).parent)
    return path


def export(
    scenario: Scenario | str | Path,
    lang: str,
    out: str | Path,
    *,
    sample_time: float | None = None,
    prefix: str | None = None,
    force: bool = False,
    engine: str = "auto",
) -> Path:
    """Write the controller of ``scenario`` as stand-alone C99 or Python code into ``out``.

    Before anything is written, the scenario is simulated with
    ``implementation.sample_time`` set to the export's sample time
    (:func:`sampled_check`): the loop the exported ``step`` makes. Its verdict is in
    ``export.json`` (``sampled_check``); a run that does not reach ``t_final`` (it
    leaves the funnel, diverges, ...) refuses the export unless ``force``.

    Parameters
    ----------
    scenario
        A :class:`~mtnftc.scenario.core.Scenario`, or a built-in name or file to load.
    lang
        ``"c"`` (``NAME.h``, ``NAME.c``, ``NAME_example.c``, ``Makefile``) or
        ``"python"`` (``NAME.py``, only :mod:`math`). Both folders also hold
        ``scenario.toml`` (the resolved scenario) and ``export.json`` (provenance).
    out
        The folder; refused if it exists and is not empty, unless ``force``.
    sample_time
        ``T`` of the estimates' zero-order-hold update [default: the scenario's
        ``implementation.sample_time``, else its ``simulation.output_dt``], recorded in
        the code.
    prefix
        The name of the files and the prefix of every public C name [default: the
        scenario's name made an identifier, e.g. ``paper_example_1``].
    force
        Replace an existing export folder as a whole, and export even when the sampled
        check fails (with a :class:`UserWarning`).
    engine
        The engine of the sampled check (:func:`mtnftc.simulate`'s).

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    ScenarioError
        For a bad ``lang``, ``prefix`` or ``sample_time`` (or scenario file); with key
        ``sample_time`` when the sampled check fails and not ``force``.
    OutputFolderError
        If the folder cannot be used (checked before anything is written).
    OutputWriteError
        If writing fails; nothing is left behind.

    Examples
    --------
    >>> import mtnftc
    >>> mtnftc.export("paper-example-1", "c", "ctrl-ex1")  # doctest: +SKIP
    PosixPath('ctrl-ex1')
    """
    return export_with_check(scenario, lang, out, sample_time, prefix, force, engine)[0]


def export_with_check(
    scenario, lang, out, sample_time=None, prefix=None, force=False, engine="auto"
) -> tuple[Path, SampledCheck]:
    """Do :func:`export`; return the folder and the sampled check's verdict."""
    from mtnftc._version import __version__
    from mtnftc.scenario.files import load_scenario, scenario_to_toml

    if lang not in LANGUAGES:
        raise ScenarioError(f"must be one of {', '.join(LANGUAGES)}, got {lang!r}", key="lang")
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    prefix = check_prefix(default_prefix(sc.name) if prefix is None else prefix)
    data = controller_data(sc, sample_time)
    path = check_export_folder(out, prefix, force=force)
    files = export_files(data, lang, prefix)
    check = sampled_check(sc, data.sample_time, engine=engine)
    if not check.passed:
        if not force:
            raise ScenarioError(
                f"{check.summary()}: the exported controller fails at this sample time; "
                "choose another sample time or other gains, or pass force (--force) to "
                "export it anyway",
                key="sample_time",
            )
        warnings.warn(f"{sc.name}: exported although {check.summary()}", UserWarning, stacklevel=3)
    info = {
        "mtnftc_version": __version__,
        "scenario": sc.name,
        "lang": lang,
        "prefix": prefix,
        "sample_time": data.sample_time,
        "sampled_check": check.to_json(),
        "files": sorted(files),
    }
    files["scenario.toml"] = scenario_to_toml(sc)
    files["export.json"] = json.dumps(info, indent=2) + "\n"
    with _staged_folder(path) as write:
        for name, text in files.items():
            write(name, text.encode("utf-8"))
    return path, check
