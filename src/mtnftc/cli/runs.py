"""The commands of a scenario: `list`, `show`, `validate`, `init`, `run`, `reproduce`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import click

from mtnftc.output import (
    check_output_file,
    check_output_folder,
    summary_text,
    write_run,
)

if TYPE_CHECKING:
    from mtnftc.cli._checked import Checked
    from mtnftc.scenario.core import Scenario
    from mtnftc.simulation.result import SimulationResult

from mtnftc.cli._app import (
    DEFAULT_OUT,
    EPILOG,
    PAPER_SCENARIOS,
    WIDTHS,
    _check,
    _engine_option,
    _figures_option,
    _force_option,
    _format_option,
    _Interrupted,
    _load,
    _set_option,
    _simulate,
    _style_option,
    _unset_option,
    cli,
    exit_status,
    folder_name,
)


@cli.command("list")
def list_command() -> int:
    """List the built-in scenarios with their descriptions."""
    from mtnftc.scenario.reading import builtin_scenarios, read_scenario_dict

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
    labels = sc.mode_labels  # "heating (1)" with [plant] mode_names, else the numbers
    widths = list(WIDTHS)
    widths[2] = max([widths[2], *map(len, labels)])
    header = "#  " + "  ".join(f"{c:>{w}}" for c, w in zip(columns, widths, strict=True))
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
        mode = labels[row["mode"] - 1] if labels else row["mode"]
        lines.append(
            f"#  {row['phase']:>5}  {row['start']:>10g}  {mode:>{widths[2]}}  "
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
    from mtnftc.scenario.starter import default_starter, write_starter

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
    if len(results) == len(jobs):
        click.echo(f"one page for both runs: mtnftc report {out}")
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
