"""The studies' commands: ``sweep``, ``sweep-plot``, ``tune``, ``falsify``, ``compare``."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import click

from mtnftc.errors import ScenarioError
from mtnftc.output import (
    OutputFolderError,
    OutputWriteError,
    check_again,
)

if TYPE_CHECKING:
    pass

from mtnftc.cli._app import (
    EXIT_CLAIM_FAILED,
    EXIT_INTERRUPTED,
    _engine_option,
    _force_option,
    _Interrupted,
    _load,
    _plain_progress,
    _print_warnings,
    _set_option,
    _unset_option,
    cli,
)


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

    from mtnftc.studies.sweep.study import load_sweep_spec, sweep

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


def _boundary(plan, path: str, out: Path, as_json: bool) -> int:
    from mtnftc.output import atomic_write_text
    from mtnftc.studies.sweep.boundary import check_boundary_file, find_boundary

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
    best.toml (the base scenario's file with the tuned keys changed, for `mtnftc run`),
    best-resolved.toml (every key), history.csv, convergence.png and summary.json. See
    docs/tuning.md. Exit status: 0 a feasible best was found, 1 no candidate met every
    constraint, 2 bad input (nothing written), 6 the folder could not be written, 130
    interrupted (the generations run are written).
    """
    import json

    from mtnftc.studies.tune.study import load_tune_spec, tune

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
    simulations, one batch call per generation; writes worst.toml (the base scenario's
    file with the searched keys changed, for `mtnftc run`), worst-resolved.toml (every
    key), its run folder and report page (worst/), robustness.csv,
    robustness.png and summary.json. See docs/falsification.md. Exit status: 0 not
    falsified, 1 falsified (a run broke the specification), 2 bad input (nothing
    written), 6 the folder could not be written, 130 interrupted (what ran is written).
    """
    import json

    from mtnftc.studies.falsify import falsify, load_falsify_spec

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

    The table (table.md, table.csv, compare.json): status and when a run stopped, funnel
    kept, min margin, rms error between the faults (the scenario's windows), peak |u|,
    control energy, total variation of u, adaptive parameters, basis terms, compiled ns
    per evaluation; table.md rounds to 4 significant digits, the CSV and JSON keep every
    digit. Figures: y, gamma in the funnel, every u_j (a panel each), a colour and dash
    per controller, the fault times marked. A controller whose run fails is a row with
    its status.
    Exit status: 0 written, 2 bad input (nothing written), 6 the folder could not be
    written, 130 interrupted (the controllers that ran are written, compare.json says
    status interrupted), 143 the same after a SIGTERM.
    """
    from mtnftc.studies.compare import check_folder, compare, write_comparison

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
        click.echo(comparison.json())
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


@cli.command("sweep-plot")
@click.argument("folder", type=click.Path(path_type=Path, file_okay=False))
@click.option(
    "--metrics",
    "metrics",
    multiple=True,
    metavar="NAME[,NAME...]",
    help="Draw these metric columns of the sweep's table (any numeric one, and peak_input) "
    "instead of the default set; repeat or separate by commas.",
)
def sweep_plot_command(folder: Path, metrics: tuple[str, ...]) -> int:
    """Draw the figures of the sweep in FOLDER (and its Sobol indices, for random draws)."""
    from mtnftc.studies.sweep.study import write_outputs

    if not (folder / "manifest.json").is_file():
        raise OutputFolderError(f"{folder}: not a sweep folder (no manifest.json)")
    names = [n.strip() for m in metrics for n in m.split(",") if n.strip()] if metrics else None
    for path in write_outputs(folder, names):
        click.echo(str(path))
    return 0
