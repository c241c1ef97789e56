"""``mtnftc export``: a scenario's controller as stand-alone C99 or Python code."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    pass

from mtnftc.cli._app import (
    _compile_notice,
    _engine_option,
    _load,
    _print_warnings,
    _set_option,
    _unset_option,
    cli,
)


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
    from mtnftc.export import export_with_check

    sc = _load(scenario, overrides, unset)
    _compile_notice(sc, engine)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        folder, check = export_with_check(
            sc, lang, out, sample_time, prefix, force, engine or "auto"
        )
    _print_warnings(caught)
    click.echo(f"wrote {folder} ({lang}, scenario {sc.name!r})")
    verdict = "passed" if check.passed else "FAILED"
    click.echo(f"sampled check: {verdict}, {check.summary()}")
    return 0
