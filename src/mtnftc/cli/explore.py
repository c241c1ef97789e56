"""``mtnftc explore``: a local web page with sliders that re-simulates a scenario live."""

from __future__ import annotations

import errno

import click

from mtnftc.cli._app import (
    EPILOG,
    _compile_notice,
    _load,
    _set_option,
    _unset_option,
    cli,
)


@cli.command("explore", epilog=EPILOG)
@click.argument("scenario")
@_set_option
@_unset_option
@click.option(
    "--port",
    type=click.IntRange(0, 65535),
    default=0,
    show_default=True,
    help="TCP port on 127.0.0.1 (0: a free one, printed).",
)
@click.option("--open", "open_page", is_flag=True, help="Open the page in the web browser.")
def explore_command(
    scenario: str, overrides: tuple[str, ...], unset: tuple[str, ...], port: int, open_page: bool
) -> int:
    """Serve a page with sliders for SCENARIO's gains, fault times and severities and dwell.

    Every slider move simulates again (the compiled engine: milliseconds a run) and
    redraws the output, the funnel, the inputs, the switching signal and the claims; a
    value the scenario refuses is said in the claims panel. The server listens on
    127.0.0.1 only and prints its address; Ctrl-C stops it. Needs the extra:
    pip install 'mtnftc[interactive]'.
    """
    from mtnftc.simulation.interactive import require_bokeh

    try:
        require_bokeh()
    except ImportError as exc:
        raise click.UsageError(str(exc)) from None
    sc = _load(scenario, overrides, unset)
    from mtnftc.studies.explore import ExploreServer

    _compile_notice(sc, "compiled")
    try:
        server = ExploreServer(sc, port=port)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if exc.errno == errno.EADDRINUSE:
            reason = "in use (choose another --port, or 0 for a free one)"
        raise click.BadParameter(f"{port}: {reason}", param_hint="--port") from None

    def ready(url: str) -> None:
        click.echo(f"mtnftc explore: {sc.name} at {url} (Ctrl-C stops)")
        if open_page:
            import webbrowser

            webbrowser.open(url)

    server.serve(ready)
    click.echo("mtnftc explore: stopped", err=True)
    return 0
