"""The compiled engine's commands: ``compile`` and ``cache info`` / ``cache clear``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    pass

from mtnftc.cli._app import (
    _compiling,
    cli,
    load_scenario,
)


@cli.command("compile")
@click.argument("scenario")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a key.")
def compile_command(scenario: str, overrides: tuple[str, ...]) -> int:
    """Compile SCENARIO's structure ahead of a run (the cache keeps it for later runs)."""
    from mtnftc.simulation.engines.compiled import precompile

    sc = load_scenario(scenario, overrides)
    with _compiling(f"{sc.name}: compiling"):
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
    from mtnftc.simulation.engines import cache_info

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
    from mtnftc.simulation.engines import cache_clear

    freed = cache_clear(driver=everything)
    click.echo(f"removed {freed / 2**20:.1f} MiB")
    return 0
