"""The ``mtnftc`` command line: a thin layer over the library.

Every command loads and checks its scenario (and output folder) before it writes
anything; bad input ends with one line ``mtnftc: error: <message>`` on stderr and
exit status 2. A run folder that cannot be written once the run is done (disk full,
permission denied...) ends with one line naming the file and the reason, e.g.
``mtnftc: error: cannot write runs/x/metrics.json: No space left on device``, and exit
status 6; the folder is then left as it was. See :data:`EPILOG` for the exit statuses.
"""

from __future__ import annotations

import contextlib
import re
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ._version import __version__
from .errors import ScenarioError, SimulationError
from .output import (
    FORMATS,
    OutputFolderError,
    OutputWriteError,
    check_again,
    check_output_file,
    check_output_folder,
    summary_text,
    write_run,
)

if TYPE_CHECKING:
    from ._checked import Checked
    from .result import SimulationResult
    from .scenario import Scenario

# SymPy, SciPy and numba are imported by the commands that need them (not by --help,
# list or init): the functions below stand in for the library's, which they call.


def load_scenario(*args, **kwargs) -> Scenario:
    """Call :func:`mtnftc.load_scenario` (imported on first use)."""
    from .scenario_file import load_scenario as load

    return load(*args, **kwargs)


def simulate(*args, **kwargs) -> SimulationResult:
    """Call :func:`mtnftc.simulate` (imported on first use)."""
    from .simulate import simulate as run

    return run(*args, **kwargs)


class _EngineChoice(click.Choice):
    """The engines of :data:`mtnftc.simulate.ENGINES`, read when first needed."""

    def __init__(self) -> None:
        super().__init__(())

    @property
    def choices(self) -> tuple[str, ...]:
        from .simulate import ENGINES

        return ENGINES

    @choices.setter
    def choices(self, value) -> None:
        pass  # click.Choice.__init__ sets it; the engines come from mtnftc.simulate


__all__ = ["EXIT_STATUS", "cli", "exit_status", "folder_name", "main"]

DEFAULT_OUT = Path("mtnftc-output")
WIDTHS = (5, 10, 4, 10, 10)  # of the derived table
PAPER_SCENARIOS = ("paper-example-1", "paper-example-2")
EXIT_CLAIM_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_WRITE_FAILED = 6
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143  # 128 + SIGTERM
EXIT_STATUS = {
    "completed": 0,
    "funnel_violated": 3,
    "diverged": 4,
    "solver_failed": 5,
    "zeno": 7,
    "interrupted": EXIT_INTERRUPTED,
}

EPILOG = """\b
Exit status:
  0    every run completed and every claim of the paper held
  1    a run completed but a claim of the paper failed
  2    bad input (scenario file, --set, option, output folder): nothing written
  3    a run left the funnel (funnel_violated): partial results written
  4    a run diverged: partial results written
  5    the integrator failed (solver_failed): partial results written
  6    the run folder could not be written (disk full, permission...): the
       folder is left as it was (one line names the file and the reason)
  7    the state-dependent switching chattered (zeno): partial results written
  130  interrupted (Ctrl-C): what was computed is written, marked interrupted
       (Ctrl-C while writing: the folder is left as it was)
  143  terminated (SIGTERM): as a Ctrl-C, what was computed is written
With several runs (reproduce), 130 wins, then the first of 3/4/5/7, then 1.
"""


class _Interrupted(Exception):
    """Ctrl-C outside the engine: nothing (or not everything) could be written."""


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a Ctrl-C is: what a Ctrl-C keeps and writes, SIGTERM does too."""


@contextlib.contextmanager
def _sigterm_as_ctrl_c(received: list[int]):
    """While the block runs, make SIGTERM a Ctrl-C (noted in ``received``).

    A Ctrl-C ends every command cleanly (partial results written, marked interrupted,
    exit 130); a SIGTERM (``kill``, a batch scheduler's time limit) would end it
    where it stands, with nothing written. Only the main thread can take signals.
    """

    def terminated(signum, frame):
        received.append(signum)
        raise _Terminated

    try:
        previous = signal.signal(signal.SIGTERM, terminated)
    except (ValueError, OSError):  # not the main thread (a test runner's worker...)
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _warning_line(message: object) -> str:
    """Return a warning as the one line the command line prints."""
    text = " ".join(str(message).split()).removeprefix("mtnftc: ")
    return f"mtnftc: warning: {text}"


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Print a warning that no command caught as one line (not Python's two)."""
    click.echo(_warning_line(message), err=True)


def _error(message: str) -> None:
    """Print one error line on stderr."""
    text = " ".join(str(message).split())
    click.echo(f"mtnftc: error: {text}", err=True)


class _Group(click.Group):
    """A group that maps every failure to one stderr line and an exit status."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra,
    ):
        """Run the command line; exit with (or, if not standalone, return) its status."""
        argv = list(sys.argv[1:] if args is None else args)
        extra.setdefault("obj", {"argv": argv})
        received: list[int] = []
        with _sigterm_as_ctrl_c(received), warnings.catch_warnings():
            warnings.showwarning = _show_warning
            code = _guarded(
                lambda: super(_Group, self).main(
                    argv, prog_name or "mtnftc", complete_var, standalone_mode=False, **extra
                )
            )
        if received and code in (0, EXIT_CLAIM_FAILED, EXIT_INTERRUPTED):
            code = EXIT_TERMINATED
        if standalone_mode:
            sys.exit(code)
        return code


def _guarded(invoke: Callable[[], object]) -> int:
    """Run the command line; return its exit status, printing one line on failure."""
    no_args = getattr(click.exceptions, "NoArgsIsHelpError", ())
    try:
        value = invoke()
    except no_args as exc:  # bare ``mtnftc``: the help, as click does
        click.echo(exc.ctx.get_help())
        return 0
    except click.ClickException as exc:
        ctx = getattr(exc, "ctx", None)
        hint = f" (try '{ctx.command_path} --help')" if ctx is not None else ""
        _error(exc.format_message() + hint)
        return EXIT_BAD_INPUT
    except (ScenarioError, OutputFolderError, SimulationError) as exc:
        _error(str(exc))
        return EXIT_BAD_INPUT
    except _Interrupted as exc:
        click.echo(f"mtnftc: interrupted {exc}", err=True)
        return EXIT_INTERRUPTED
    except click.Abort:
        click.echo("mtnftc: interrupted", err=True)
        return EXIT_INTERRUPTED
    except OutputWriteError as exc:  # after the run: disk full, permission denied...
        _error(str(exc))
        return EXIT_WRITE_FAILED
    except OSError as exc:  # a file that cannot be read
        _error(_os_error_text(exc))
        return EXIT_BAD_INPUT
    return value if isinstance(value, int) else 0


def _os_error_text(exc: OSError) -> str:
    """Return ``FILE: reason`` for an OS error (not Python's ``[Errno N] ...``)."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    return f"{exc.filename}: {reason}" if exc.filename is not None else reason


def folder_name(name: str) -> str:
    """Return a scenario name made safe as one folder name (no separators, no ``..``)."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip(".")
    return safe or "scenario"


def exit_status(results: Sequence[SimulationResult]) -> int:
    """Return the exit status of a sequence of runs (see :data:`EPILOG`)."""
    codes = []
    for result in results:
        code = EXIT_STATUS.get(result.status, EXIT_CLAIM_FAILED)
        if code == 0 and not all(held for _, held, _ in result.claims()):
            code = EXIT_CLAIM_FAILED
        codes.append(code)
    if EXIT_INTERRUPTED in codes:
        return EXIT_INTERRUPTED
    failed = [c for c in codes if c not in (0, EXIT_CLAIM_FAILED)]
    return failed[0] if failed else max(codes, default=0)


# -- shared options ------------------------------------------------------------------------

_set_option = click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override one scenario value (TOML syntax; repeatable), e.g. "
    "--set simulation.t_final=10 --set controller.mu=[15,8,5].",
)
_unset_option = click.option(
    "--unset",
    "unset",
    multiple=True,
    metavar="KEY",
    help="Remove one key or table, so that its default applies (repeatable; applied "
    "before --set), e.g. --unset plant.external_fault --unset simulation.max_step.",
)
_force_option = click.option(
    "--force", is_flag=True, help="Write into an existing non-empty output folder."
)
_format_option = click.option(
    "--format",
    "fmt",
    type=click.Choice(FORMATS),
    default="png",
    show_default=True,
    help="Figure file format.",
)

_figures_option = click.option(
    "--figures",
    type=click.Choice(("all", "summary", "none")),
    default="all",
    show_default=True,
    help="Which figures to write: every figure, the overview only, or none "
    "(the fastest: the data, metrics and claims only).",
)
_style_option = click.option(
    "--style",
    type=click.Choice(("screen", "paper")),
    default="screen",
    show_default=True,
    help="Figure style: screen, or paper (single-column 3.5 in, print font sizes, the "
    "paper's figure numbers in the file names: fig2-tracking.png ...).",
)
_engine_option = click.option(
    "--engine",
    type=_EngineChoice(),
    default=None,
    help="Integration engine [default: chosen by mtnftc.simulate].",
)


@click.group(cls=_Group, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", "-V", prog_name="mtnftc")
def cli() -> None:
    """Adaptive fault-tolerant prescribed-performance control of switched systems (MTN).

    SCENARIO is a built-in name (see `mtnftc list`) or the path of a TOML scenario file.
    """


# -- commands ------------------------------------------------------------------------------


@cli.command("list")
def list_command() -> int:
    """List the built-in scenarios with their descriptions."""
    from ._reading import builtin_scenarios, read_scenario_dict

    names = sorted(builtin_scenarios())
    width = max((len(n) for n in names), default=0)
    for name in names:
        description = read_scenario_dict(name)[0].get("description", "")  # no SymPy needed
        click.echo(f"{name:<{width}}  {description}".rstrip())
    return 0


@cli.command()
@click.argument("scenario")
@_set_option
@_unset_option
def show(scenario: str, overrides: tuple[str, ...], unset: tuple[str, ...]) -> int:
    """Print the resolved SCENARIO as TOML, its derived h'_{n,k} and breakpoints.

    The derived values are printed as TOML comments, so the output loads back. An input
    shown or validated before is answered from its record in the cache folder.
    """
    checked = _check(scenario, overrides, unset)
    click.echo(checked.toml, nl=False)
    click.echo("\n".join(derived_lines(checked)))
    return 0


def derived_lines(sc: Checked) -> list[str]:
    """Return the table of h'_{n,k} and locked sums (8) and the breakpoints, as comments."""
    columns = ("phase", "from t [s]", "mode", "h'_{n,k}", "locked sum")
    header = "#  " + "  ".join(f"{c:>{w}}" for c, w in zip(columns, WIDTHS, strict=True))
    lines = [
        "",
        "# ---- derived (not read back) ----",
        "# h'_{n,k} = sum over unlocked j of w_j hbar_{n_j,k} rho_j, and the locked-actuator",
        "# sum over locked j of hbar_{n_j,k} vbar_j (8) (plus hbar_{n_j,k} b_j over biased j),",
        "# for every fault phase and mode, at the phase's start (a ramp moves h' linearly; a",
        "# stuck actuator's value is known at run time, so it is not in the sum):",
        header,
    ]
    for row in sc.derived:
        lines.append(
            f"#  {row['phase']:>5}  {row['start']:>10g}  {row['mode']:>4}  "
            f"{row['h_prime']:>10.6g}  {row['locked_sum']:>10.6g}"
        )
    points = ", ".join(f"{t:g}" for t in sc.breakpoints) or "none"
    lines.append(f"# breakpoints in (0, t_final = {sc.t_final:g} s) [s]: {points}")
    return lines


@cli.command()
@click.argument("scenario")
@_set_option
@_unset_option
def validate(scenario: str, overrides: tuple[str, ...], unset: tuple[str, ...]) -> int:
    """Check SCENARIO (with any --set and --unset) without simulating it.

    An input validated or shown before (the same dict, source and mtnftc files) is
    answered from its record in the cache folder, without SymPy.
    """
    sc = _check(scenario, overrides, unset)
    click.echo(f"OK: {sc.name} (n={sc.n}, p={sc.p}, s={sc.s})")
    return 0


@cli.command()
@click.argument("file", type=click.Path(path_type=Path))
@click.option(
    "--like",
    metavar="SCENARIO",
    default=None,
    help="Start from this scenario (a built-in name or a file) [default: a small "
    "2-state system with two actuator faults and an external fault].",
)
@click.option("--force", is_flag=True, help="Overwrite FILE if it exists.")
def init(file: Path, like: str | None, force: bool) -> int:
    """Write a commented starter scenario to FILE: every key, its meaning and default.

    The file loads as written (`mtnftc validate FILE`); edit it, then `mtnftc run FILE`.
    """
    from .starter import default_starter, write_starter

    check_output_file(file, replace=force)  # a folder, FIFO or device is never replaced
    sc = default_starter() if like is None else _load(like)
    write_starter(file, sc, like=like)
    click.echo(f"wrote {file} (scenario {sc.name!r}): check it with `mtnftc validate {file}`")
    return 0


@cli.command(epilog=EPILOG)
@click.argument("scenario")
@click.option(
    "--out",
    "-o",
    type=click.Path(path_type=Path),
    default=None,
    help=f"Run folder [default: {DEFAULT_OUT}/<scenario name>].",
)
@_set_option
@_unset_option
@_force_option
@_format_option
@_figures_option
@_style_option
@_engine_option
@click.pass_obj
def run(
    obj: dict,
    scenario: str,
    out: Path | None,
    overrides: tuple[str, ...],
    unset: tuple[str, ...],
    force: bool,
    fmt: str,
    figures: str,
    style: str,
    engine: str | None,
) -> int:
    """Simulate SCENARIO and write its run folder (data, metrics, figures, summary)."""
    sc = _load(scenario, overrides, unset)
    folder = out if out is not None else DEFAULT_OUT / folder_name(sc.name)
    check_output_folder(folder, force=force)
    result = _simulate_and_write(
        sc,
        folder,
        obj,
        overrides,
        force=force,
        fmt=fmt,
        engine=engine,
        figures=figures,
        style=style,
    )
    return exit_status([result])


@cli.command(epilog=EPILOG)
@click.option(
    "--out",
    "-o",
    type=click.Path(path_type=Path),
    default=DEFAULT_OUT,
    show_default=True,
    help="Parent folder: each example goes to OUT/<scenario name>.",
)
@_force_option
@_format_option
@_style_option
@_engine_option
@click.pass_obj
def reproduce(obj: dict, out: Path, force: bool, fmt: str, style: str, engine: str | None) -> int:
    """Run the paper's two examples (paper-example-1 and paper-example-2).

    A folder that holds an earlier run of the same example (its run.json, no other
    files) is replaced without --force; any other non-empty folder is refused.
    """
    jobs = [(_load(name), out / folder_name(name)) for name in PAPER_SCENARIOS]
    for sc, folder in jobs:
        check_output_folder(folder, force=force, own_run=sc.name)
    results = []
    for sc, folder in jobs:
        result = _simulate_and_write(
            sc, folder, obj, (), force=force, fmt=fmt, engine=engine, own_run=sc.name, style=style
        )
        results.append(result)
        if result.status == "interrupted":
            break
    return exit_status(results)


def _simulate_and_write(
    sc: Scenario,
    folder: Path,
    obj: dict,
    overrides: Sequence[str],
    *,
    force: bool,
    fmt: str,
    engine: str | None,
    own_run: str | None = None,
    figures: str = "all",
    style: str = "screen",
) -> SimulationResult:
    """Simulate, write the run folder, print the summary; return the result."""
    result = _simulate(sc, engine)
    command = ["mtnftc", *obj.get("argv", [])] if obj else None
    try:
        write_run(
            result,
            folder,
            fmt=fmt,
            force=force,
            command=command,
            overrides=overrides,
            own_run=own_run,
            figures=figures,
            style=style,
        )
    except KeyboardInterrupt:
        raise _Interrupted(
            f"while writing {folder}: nothing written (the folder is left as it was)"
        ) from None
    click.echo(summary_text(result), nl=False)
    click.echo(f"output: {folder}\n")
    return result


def _load(*args) -> Scenario:
    """Load a scenario (:func:`load_scenario`'s arguments); print each warning on one line."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = load_scenario(*args)
    _print_warnings(caught)
    return sc


def _check(*args) -> Checked:
    """Return a scenario's record (:func:`mtnftc._checked.check`); print its warnings.

    As :func:`_load` prints them; for a scenario checked before they are the recorded
    ones, and SymPy is not imported.
    """
    from ._checked import check

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        checked = check(*args)
    _print_warnings([*(str(w.message) for w in caught), *checked.warnings])
    return checked


def _print_warnings(caught: Sequence[warnings.WarningMessage | str]) -> None:
    for line in dict.fromkeys(_warning_line(getattr(w, "message", w)) for w in caught):
        click.echo(line, err=True)


def _simulate(sc: Scenario, engine: str | None) -> SimulationResult:
    """Simulate (passing ``engine`` only if given); print each warning once, on one line."""
    from .errors import SampleTimeWarning
    from .simulate import first_sample_warning

    kwargs = {} if engine is None else {"engine": engine}
    ahead = first_sample_warning(sc)  # said before the run, not after it
    if ahead is not None:
        _print_warnings([ahead])
    _compile_notice(sc, engine)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warnings.simplefilter("ignore", SampleTimeWarning)
            result = simulate(sc, **kwargs)
    except KeyboardInterrupt:
        message = f"{sc.name}: before the run produced any result (nothing written)"
        raise _Interrupted(message) from None
    _print_warnings(caught)
    return result


def _compile_notice(sc: Scenario, engine: str | None) -> None:
    """Compile what the run needs first, never silently: a live line with the elapsed time."""
    if engine == "reference":
        return
    try:
        from .engines._kernels import driver_is_compiled, is_compiled

        if is_compiled(sc):
            return
        what = (
            "the scenario's model"
            if driver_is_compiled()
            else (
                "the engine's driver (once: the package carries none for this numba and"
                " driver source; about 2 minutes on 2 cores)"
                " and the model"
            )
        )
        from .engines.compiled import precompile
    except (ImportError, OSError, TypeError, ValueError, NotImplementedError, ScenarioError):
        return  # no numba, an unwritable cache...: the engine itself will say
    with _Ticker(f"mtnftc: {sc.name}: compiling {what}"):
        try:
            precompile(sc)
        except SimulationError:
            pass  # the run falls back or says why


class _Ticker:
    """Show ``label`` with the elapsed seconds on stderr while a block runs.

    On a terminal the line is redrawn every 0.2 s; elsewhere one line before and one
    after, so logs stay readable.
    """

    def __init__(self, label: str):
        self.label = label
        self.tty = sys.stderr.isatty()
        self._stop = threading.Event()

    def _tick(self) -> None:
        while not self._stop.wait(0.2):
            click.echo(
                f"\r{self.label}... {time.perf_counter() - self.start:.1f} s", nl=False, err=True
            )

    def __enter__(self):
        self.start = time.perf_counter()
        if self.tty:
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()
        else:
            click.echo(f"{self.label}...", err=True)
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self.tty:
            self._thread.join()
        done = "stopped" if exc[0] else "done"
        prefix = "\r" if self.tty else ""
        click.echo(
            f"{prefix}{self.label}: {done} in {time.perf_counter() - self.start:.1f} s", err=True
        )


@cli.command("compile")
@click.argument("scenario")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a key.")
def compile_command(scenario: str, overrides: tuple[str, ...]) -> int:
    """Compile SCENARIO's structure ahead of a run (the cache keeps it for later runs)."""
    from .engines.compiled import precompile

    sc = load_scenario(scenario, overrides)
    with _Ticker(f"mtnftc: {sc.name}: compiling"):
        info = precompile(sc)
    state = "compiled" if info["compiled"] else "already compiled"
    click.echo(f"{sc.name}: {state} ({info['model']}, {info['seconds']:.2f} s)")
    return 0


@cli.group("cache", invoke_without_command=False)
def cache_group() -> None:
    """Show or clear the compiled-code cache ($MTNFTC_CACHE_DIR)."""


@cache_group.command("info")
def cache_info_command() -> int:
    """Show the cache folder, its entries and their size."""
    from .engines._cache import cache_info

    info = cache_info()
    click.echo(f"folder: {info['folder']}")
    for kind in ("driver", "models", "scenarios"):
        entry = info[kind]
        click.echo(f"{kind}: {entry['entries']} entries, {entry['bytes'] / 2**20:.1f} MiB")
    click.echo(f"limit for models: {info['limit_bytes'] / 2**20:.0f} MiB ($MTNFTC_CACHE_MB)")
    return 0


@cache_group.command("clear")
@click.option("--all", "everything", is_flag=True, help="Remove the driver too.")
def cache_clear_command(everything: bool) -> int:
    """Remove the compiled models and scenario records (and with --all the driver)."""
    from .engines._cache import cache_clear

    freed = cache_clear(driver=everything)
    click.echo(f"removed {freed / 2**20:.1f} MiB")
    return 0


@cli.command("report", epilog=EPILOG)
@click.argument("folder", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "-o",
    type=click.Path(path_type=Path),
    default=None,
    help="HTML file to write [default: FOLDER/report.html]. An existing file is replaced "
    "only if it is a report mtnftc wrote; anything else is refused.",
)
def report_command(folder: Path, out: Path | None) -> int:
    """Write one self-contained HTML page for a run folder, a sweep folder or a folder of runs.

    Figures embedded, metrics and claims tables (a sweep: its status counts, metric
    ranges, sensitivity and boundary tables), the resolved scenario: usable offline and
    on a phone. Nothing is simulated again. An existing --out is replaced only if it is
    an earlier report (there is no --force: any other file is the user's data).
    """
    from .report import write_report

    path = write_report(folder, out)
    click.echo(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


@cli.command("sweep")
@click.argument("spec", type=click.Path(path_type=Path))
@click.option("--out", "-o", type=click.Path(path_type=Path), required=True, help="Sweep folder.")
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Run on a new local Dask cluster of N single-thread worker processes.",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Run on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786).",
)
@click.option("--resume", is_flag=True, help="Continue the sweep in --out: keep finished chunks.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
@click.option(
    "--boundary",
    metavar="PATH",
    default=None,
    help="Instead of the sweep, bisect axis PATH for where the funnel is first lost, "
    "for each value of the other axes (writes --out/boundary.csv).",
)
@click.option(
    "--save-series",
    "save_series",
    type=click.IntRange(2, 10_000),
    is_flag=False,
    flag_value=200,
    default=None,
    metavar="[N]",
    help="Also save each variant's series at N uniform times (default 200) in --out/series.",
)
def sweep_command(
    spec: Path,
    out: Path,
    workers: int | None,
    scheduler: str | None,
    resume: bool,
    as_json: bool,
    boundary: str | None,
    save_series: int | None,
) -> int:
    """Run the sweep or Monte-Carlo study of SPEC (TOML) into a Parquet dataset in --out.

    By default on every core of this machine; see docs/sweeps.md for the spec and for
    starting a Dask cluster. Exit status: 0 every variant ran (whatever its run status),
    2 bad input (nothing written), 6 a file could not be written, 130 interrupted
    (finished chunks are kept: --resume continues).
    """
    import json

    from .sweep import load_sweep_spec, sweep

    if workers is not None and scheduler is not None:
        raise click.UsageError("give --workers or --scheduler, not both")
    plan = load_sweep_spec(spec)
    if boundary is not None:
        return _boundary(plan, boundary, out, as_json)
    with _plain_progress("mtnftc.sweep"):
        result = sweep(
            plan, out, workers=workers, scheduler=scheduler, resume=resume, save_series=save_series
        )
    if as_json:
        click.echo(json.dumps(result.summary(), indent=2))
    else:
        counts = ", ".join(f"{n} {s}" for s, n in sorted(result.statuses.items())) or "none run"
        click.echo(f"{result.status}: {result.done}/{result.total} variants ({counts}) in {out}")
        click.echo(result.seeds)
    return EXIT_INTERRUPTED if result.status == "interrupted" else 0


@contextlib.contextmanager
def _plain_progress(logger: str):
    """Off a terminal, print the ``logger``'s progress records as plain lines on stderr.

    On a terminal the command draws its own live line, and nothing is added.
    """
    import logging

    log = logging.getLogger(logger)
    handler = None
    if not sys.stderr.isatty():
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("mtnftc: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        if handler is not None:
            log.removeHandler(handler)


def _boundary(plan, path: str, out: Path, as_json: bool) -> int:
    from ._io import atomic_write_text
    from ._sweep_boundary import check_boundary_file, find_boundary

    target = out / "boundary.csv"
    check_boundary_file(out)  # before the search: nothing but its own table is replaced
    table = find_boundary(plan, path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(target, table.to_csv(index=False, float_format="%.9g"))
    except OSError as exc:
        raise OutputWriteError("cannot write", target, exc) from None
    if as_json:
        click.echo(table.to_json(orient="records"))
    else:
        invalid = int((table["status"] == "invalid").sum())
        note = f" ({invalid} brackets meet invalid values: see status)" if invalid else ""
        click.echo(
            f"{int(table['found'].sum())}/{len(table)} boundaries found{note}: {out}/boundary.csv"
        )
    return 0


@cli.command("tune")
@click.argument("spec", type=click.Path(path_type=Path))
@click.option("--out", "-o", type=click.Path(path_type=Path), required=True, help="Tune folder.")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Override the spec's seed.")
@click.option(
    "--maxiter", type=click.IntRange(min=0), default=None, help="Override the generations."
)
@click.option(
    "--popsize", type=click.IntRange(min=1), default=None, help="Override SciPy's popsize."
)
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
def tune_command(
    spec: Path,
    out: Path,
    seed: int | None,
    maxiter: int | None,
    popsize: int | None,
    as_json: bool,
) -> int:
    """Search SPEC's bounds (TOML) for the best objective under its constraints, into --out.

    Differential evolution over the batch engine, one batch call per generation; writes
    best.toml (a scenario file for `mtnftc run`), history.csv, convergence.png and
    summary.json. See docs/tuning.md. Exit status: 0 a feasible best was found, 1 no
    candidate met every constraint, 2 bad input (nothing written), 6 the folder could
    not be written, 130 interrupted (the generations run are written).
    """
    import json

    from .tune import load_tune_spec, tune

    plan = load_tune_spec(spec)
    with _plain_progress("mtnftc.tune"):
        result = tune(plan, out, seed=seed, maxiter=maxiter, popsize=popsize)
    if as_json:
        click.echo(json.dumps(result.summary(), indent=2))
    else:
        click.echo(_tune_line(result, out))
    if result.status == "interrupted":
        return EXIT_INTERRUPTED
    return 0 if result.feasible else EXIT_CLAIM_FAILED


def _tune_line(result, out: Path) -> str:
    """Return the line that ends ``mtnftc tune``: what it found, and where ``best.toml`` is."""
    if not result.best_values:  # interrupted before a candidate finished: no best.toml
        return f"{result.status}: no candidate finished; {out} holds the history only"
    values = ", ".join(f"{p} = {v:.6g}" for p, v in result.best_values.items())
    state = "feasible" if result.feasible else "infeasible"
    where = f"{out}/best.toml"
    if result.best_invalid:
        where += f" (the base scenario: the best values make none, {result.best_invalid})"
    return (
        f"{result.status}: best {result.objective} {result.best_objective:.6g} ({state}) "
        f"at {values}; {result.evaluations} runs in {result.generations + 1} generations: "
        f"{where}"
    )


@cli.command("falsify")
@click.argument("spec", type=click.Path(path_type=Path))
@click.option(
    "--out", "-o", type=click.Path(path_type=Path), required=True, help="Falsification folder."
)
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Override the spec's seed.")
@click.option(
    "--budget",
    type=click.IntRange(min=1),
    default=None,
    help="Override the simulations per optimiser.",
)
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
def falsify_command(
    spec: Path, out: Path, seed: int | None, budget: int | None, as_json: bool
) -> int:
    """Search SPEC's bounds (TOML) for the run closest to breaking its specification.

    Each optimiser (CMA-ES, differential evolution, random, Sobol) runs at one budget of
    simulations, one batch call per generation; writes worst.toml (a scenario file for
    `mtnftc run`), its run folder and report page (worst/), robustness.csv,
    robustness.png and summary.json. See docs/falsification.md. Exit status: 0 not
    falsified, 1 falsified (a run broke the specification), 2 bad input (nothing
    written), 6 the folder could not be written, 130 interrupted (what ran is written).
    """
    import json

    from .studies.falsify import falsify, load_falsify_spec

    plan = load_falsify_spec(spec)
    with _plain_progress("mtnftc.falsify"):
        result = falsify(plan, out, seed=seed, budget=budget)
    if as_json:
        click.echo(json.dumps(result.summary(), indent=2))
    else:
        click.echo(_falsify_line(result, out))
    if result.status == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_CLAIM_FAILED if result.falsified else 0


def _falsify_line(result, out: Path) -> str:
    """Return the line that ends ``mtnftc falsify``: the verdict and where the worst case is."""
    runs = sum(v["simulations"] for v in result.optimisers.values())
    if not result.rows or result.worst_point is None:
        return f"{result.status}: no simulation finished; {out} holds the summary only"
    verdict = "FALSIFIED" if result.falsified else "not falsified"
    firsts = [
        f"{name} at {v['simulations_to_falsify']}"
        for name, v in result.optimisers.items()
        if v["simulations_to_falsify"]
    ]
    how = f" (first run below 0: {', '.join(firsts)})" if firsts else ""
    return (
        f"{result.status}: {verdict}{how}; worst robustness {result.worst_robustness:.6g} "
        f"({result.worst_status}, by {result.worst_optimiser}) in {runs} simulations: "
        f"{out}/worst.toml"
    )


@cli.command("compare")
@click.argument("scenario")
@click.option("--out", "-o", type=click.Path(path_type=Path), required=True, help="Folder.")
@click.option(
    "--controllers",
    default=",".join(("mtn-ftc", "unaware", "no-vF", "no-lock", "rbf", "fuzzy", "ppc", "pid")),
    show_default=True,
    help="Controllers to compare, comma-separated (docs/controllers.md).",
)
@click.option(
    "--variant",
    "variants",
    multiple=True,
    metavar="LABEL:KEY=VALUE",
    help="A controller of your own: the scenario with KEY=VALUE (as --set); repeatable.",
)
@_set_option
@_unset_option
@_force_option
@_engine_option
@click.option("--json", "as_json", is_flag=True, help="Print the table as JSON on stdout.")
def compare_command(
    scenario: str,
    out: Path,
    controllers: str,
    variants: tuple[str, ...],
    overrides: tuple[str, ...],
    unset: tuple[str, ...],
    force: bool,
    engine: str | None,
    as_json: bool,
) -> int:
    """Run SCENARIO under each controller; write a table and overlaid figures to --out.

    The table (table.md, table.csv, compare.json): funnel kept, min margin, rms error
    between the faults, peak |u|, control energy, total variation of u, adaptive
    parameters, basis terms, compiled ns per evaluation. Figures: y, gamma in the funnel,
    u_1, one colour per controller. A controller whose run fails is a row with its status.
    Exit status: 0 written, 2 bad input (nothing written), 6 the folder could not be
    written, 130 interrupted (the controllers that ran are written, compare.json says
    status interrupted), 143 the same after a SIGTERM.
    """
    import json

    from .compare import check_folder, compare, write_comparison

    sc = _load(scenario, overrides, unset)
    names = [c.strip() for c in controllers.split(",") if c.strip()]
    custom: dict[str, list[str]] = {}
    for item in variants:
        label, sep, override = item.partition(":")
        if not sep or "=" not in override:
            raise ScenarioError(f"{item!r}: expected LABEL:KEY=VALUE", key="--variant")
        custom.setdefault(label.strip(), []).append(override)
    check_folder(out, force=force)
    kwargs = {} if engine is None else {"engine": engine}
    with warnings.catch_warnings(record=True) as caught, _plain_progress("mtnftc.compare"):
        warnings.simplefilter("always")
        try:
            comparison = compare(sc, names, variants=custom, **kwargs)
        except KeyboardInterrupt:  # while the pid baseline was tuned: nothing ran
            raise _Interrupted("before any controller ran (nothing written)") from None
    _print_warnings(caught)
    interrupted = comparison.status == "interrupted"
    if interrupted and not comparison.rows:
        raise _Interrupted("before any controller's run ended (nothing written)")
    info = {"scenario": sc.name, "controllers": [*names, *custom], "variants": custom}
    check_again(lambda: check_folder(out, force=force), "the comparison")()
    try:
        write_comparison(comparison, out, info, force=force)
    except KeyboardInterrupt:
        raise _Interrupted(
            f"while writing {out}: nothing written (the folder is left as it was)"
        ) from None
    if as_json:
        click.echo(json.dumps(comparison.rows, indent=2, default=float))
    else:
        click.echo(comparison.markdown(), nl=False)
        click.echo(f"wrote {out}: table.md, table.csv, tracking.png, funnel.png, inputs.png")
    if interrupted:
        ran = ", ".join(r["controller"] for r in comparison.rows)
        click.echo(
            f"mtnftc: interrupted: {len(comparison.rows)} of {len(info['controllers'])} "
            f"controllers ran ({ran}), written to {out} (status interrupted)",
            err=True,
        )
        return EXIT_INTERRUPTED
    return 0


@cli.command("export")
@click.argument("scenario")
@click.option(
    "--lang", type=click.Choice(("c", "python")), required=True, help="C99 or pure Python."
)
@click.option("--out", "-o", type=click.Path(path_type=Path), required=True, help="Folder.")
@click.option(
    "--sample-time",
    type=float,
    default=None,
    metavar="T",
    help="Sample time of the estimates' update in step [default: "
    "implementation.sample_time, else simulation.output_dt].",
)
@click.option(
    "--prefix",
    default=None,
    metavar="NAME",
    help="File names and C prefix [default: the scenario's name as an identifier].",
)
@_set_option
@_unset_option
@click.option(
    "--force",
    is_flag=True,
    help="Replace an existing export folder, and export even if the sampled check fails.",
)
@_engine_option
def export_command(
    scenario: str,
    lang: str,
    out: Path,
    sample_time: float | None,
    prefix: str | None,
    overrides: tuple[str, ...],
    unset: tuple[str, ...],
    force: bool,
    engine: str | None,
) -> int:
    """Write SCENARIO's controller as dependency-free C99 or Python code into --out.

    C: NAME.h, NAME.c, NAME_example.c and a Makefile (a static library and a tiny
    example program); Python: NAME.py (only math). Both offer init, step (the commands,
    then the estimates' zero-order-hold update over the sample time) and control (the
    continuous-time law). Before writing, the scenario is simulated sampled at the
    export's sample time; if that run fails the export is refused (exit 2) unless
    --force. See docs/export.md. Exit status: 0 written, 2 bad input or a failed
    sampled check (nothing written), 6 the folder could not be written.
    """
    from .export import _export

    sc = _load(scenario, overrides, unset)
    _compile_notice(sc, engine)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        folder, check = _export(sc, lang, out, sample_time, prefix, force, engine or "auto")
    _print_warnings(caught)
    click.echo(f"wrote {folder} ({lang}, scenario {sc.name!r})")
    verdict = "passed" if check.passed else "FAILED"
    click.echo(f"sampled check: {verdict}, {check.summary()}")
    return 0


@cli.command("sweep-plot")
@click.argument("folder", type=click.Path(path_type=Path, file_okay=False))
def sweep_plot_command(folder: Path) -> int:
    """Draw the figures of the sweep in FOLDER (and its Sobol indices, for random draws)."""
    from .sweep import write_outputs

    if not (folder / "manifest.json").is_file():
        raise OutputFolderError(f"{folder}: not a sweep folder (no manifest.json)")
    for path in write_outputs(folder):
        click.echo(str(path))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default: ``sys.argv[1:]``); return the exit status."""
    return cli.main(argv, prog_name="mtnftc", standalone_mode=False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
