"""``mtnftc report``: one self-contained HTML page for a run, sweep or folder of runs."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    pass

from mtnftc.cli._app import (
    EPILOG,
    cli,
)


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
@click.option(
    "--interactive",
    is_flag=True,
    help="Add zoomable, hoverable figures (Bokeh, its JavaScript inlined: the page stays "
    "one file that works offline; about 1.3 MB more). A comparison's are simulated again "
    "from its scenario files. Needs the extra: pip install 'mtnftc[interactive]'.",
)
def report_command(folder: Path, out: Path | None, interactive: bool) -> int:
    """Write one self-contained HTML page for a run folder, a sweep folder or a folder of runs.

    Figures embedded, metrics and claims tables (a sweep: its status counts, metric
    ranges, sensitivity and boundary tables), the resolved scenario: usable offline and
    on a phone. Nothing is simulated again. An existing --out is replaced only if it is
    an earlier report (there is no --force: any other file is the user's data).
    """
    from mtnftc.studies.report import write_report

    if interactive:
        from mtnftc.simulation.interactive import require_bokeh

        try:
            require_bokeh()
        except ImportError as exc:
            raise click.UsageError(f"--interactive: {exc}") from None
    path = write_report(folder, out, interactive=interactive)
    click.echo(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0
