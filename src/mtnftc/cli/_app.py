"""The ``mtnftc`` group, its exit statuses and error lines, the options commands share.

The command line is a thin layer over the library (:mod:`mtnftc.cli`).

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
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import click

from mtnftc import __version__
from mtnftc.errors import ScenarioError, SimulationError
from mtnftc.output import (
    FORMATS,
    OutputFolderError,
    OutputWriteError,
)

if TYPE_CHECKING:
    from mtnftc.cli._checked import Checked
    from mtnftc.scenario.core import Scenario
    from mtnftc.simulation.result import SimulationResult

# SymPy, SciPy and numba are imported by the commands that need them (not by --help,
# list or init): the functions below stand in for the library's, which they call.


def load_scenario(*args, **kwargs) -> Scenario:
    """Call :func:`mtnftc.load_scenario` (imported on first use)."""
    from mtnftc.scenario.files import load_scenario as load

    return load(*args, **kwargs)


def simulate(*args, **kwargs) -> SimulationResult:
    """Call :func:`mtnftc.simulate` (imported on first use)."""
    from mtnftc.simulation.simulate import simulate as run

    return run(*args, **kwargs)


class _EngineChoice(click.Choice):
    """The engines of :data:`mtnftc.simulation.simulate.ENGINES`, read when first needed."""

    def __init__(self) -> None:
        super().__init__(())

    @property
    def choices(self) -> tuple[str, ...]:
        from mtnftc.simulation.simulate import ENGINES

        return ENGINES

    @choices.setter
    def choices(self, value) -> None:
        pass  # click.Choice.__init__ sets it; the engines come from mtnftc.simulation.simulate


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


def _load(*args) -> Scenario:
    """Load a scenario (:func:`load_scenario`'s arguments); print each warning on one line."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = load_scenario(*args)
    _print_warnings(caught)
    return sc


def _check(*args) -> Checked:
    """Return a scenario's record (:func:`mtnftc.cli._checked.check`); print its warnings.

    As :func:`_load` prints them; for a scenario checked before they are the recorded
    ones, and SymPy is not imported.
    """
    from mtnftc.cli._checked import check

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
    from mtnftc.errors import SampleTimeWarning
    from mtnftc.simulation.simulate import first_sample_warning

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
        from mtnftc.simulation.engines import driver_is_compiled, is_compiled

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
        from mtnftc.simulation.engines.compiled import precompile
    except (ImportError, OSError, TypeError, ValueError, NotImplementedError, ScenarioError):
        return  # no numba, an unwritable cache...: the engine itself will say
    with _compiling(f"{sc.name}: compiling {what}"):
        try:
            precompile(sc)
        except SimulationError:
            pass  # the run falls back or says why


@contextlib.contextmanager
def _compiling(label: str, *, live: bool | None = None, every: float | None = None):
    """Say ``label`` on stderr while a block compiles, then how long it took.

    The studies' progress line (:class:`mtnftc.studies.progress.ProgressLine`): on a
    terminal (or ``live``) a line redrawn with the elapsed time; elsewhere (a log, a CI
    job) a line at the start, one at least every ``every`` seconds (10 s) so that a job
    never looks stalled, and one at the end: ``mtnftc: LABEL: done in 1.2 s``.
    """
    from mtnftc.studies.progress import LOG_EVERY, ProgressLine

    live = sys.stderr.isatty() if live is None else live
    with contextlib.nullcontext() if live else _plain_progress("mtnftc.compile"):
        line = ProgressLine(
            "mtnftc.compile", label, live=live, every=LOG_EVERY if every is None else every
        )
        line.update("")  # the first record, or the live line drawn at once
        line.start()
        done = "stopped"
        try:
            yield line
            done = "done"
        finally:
            line.clock = False  # the end says its own time
            line.update(f"{done} in {line.elapsed:.1f} s")
            line.close()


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
