"""Sweeps and Monte-Carlo studies: many variants of a scenario, run in chunks, stored as Parquet.

:func:`sweep` reads a sweep spec (``docs/sweeps.md``), checks every key path against
the scenario before anything runs, and runs the variants in chunks through
:func:`mtnftc.simulate_many`: on every core of this machine (threads), or on a Dask
cluster (``workers=N`` starts a LocalCluster, ``scheduler="tcp://host:8786"`` uses a
running one). Each finished chunk is written to the output folder at once (see
:mod:`mtnftc.studies.sweep.store`), so a sweep stopped by Ctrl-C, a kill or a crash leaves
a valid partial dataset that ``resume=True`` continues; the final table is the same
however the sweep was run.

Examples
--------
>>> import mtnftc
>>> res = mtnftc.sweep("fault-time.toml", "runs/fault-time")  # doctest: +SKIP
>>> df = res.to_pandas()                                       # doctest: +SKIP
>>> df.groupby("actuators.faults[0].time")["funnel_kept"].mean()  # doctest: +SKIP
"""

from __future__ import annotations

from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mtnftc.errors import SweepError, one_line
from mtnftc.studies.sweep.chunks import (
    Interrupted,
    actuators,
    columns,
    finish_chunk,
    prepare_chunk,
    series_chunk,
)
from mtnftc.studies.sweep.cluster import open_cluster, run_on_dask
from mtnftc.studies.sweep.progress import Progress, logger
from mtnftc.studies.sweep.series import check_points, series_columns
from mtnftc.studies.sweep.spec import SweepPlan, load_sweep_spec, plan_from_dict
from mtnftc.studies.sweep.store import (
    SweepFolder,
    SweepResult,
    read_sweep,
)

__all__ = ["SweepError", "SweepPlan", "SweepResult", "load_sweep_spec", "read_sweep", "sweep"]


def _pyarrow() -> None:
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise SweepError(
            "mtnftc sweep writes Parquet and needs pyarrow: python -m pip install 'mtnftc[sweep]'"
        ) from None


def _plan(spec) -> SweepPlan:
    if isinstance(spec, SweepPlan):
        return spec
    if isinstance(spec, dict):
        return plan_from_dict(spec, "<api>", Path.cwd())
    return load_sweep_spec(spec)


def sweep(
    spec: str | Path | dict | SweepPlan,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    threads: int | None = None,
    progress: bool | None = None,
    figures: bool = True,
    save_series: int | None = None,
) -> SweepResult:
    """Run a sweep and write its Parquet dataset into ``out``.

    Parameters
    ----------
    spec
        A sweep spec file, its parsed content (a dict; a relative scenario path is
        taken from the working folder), or a :class:`SweepPlan`.
    out
        The output folder: new or empty, or (with ``resume``) one this spec started.
    workers
        Run on a new Dask LocalCluster of this many single-thread worker processes.
    scheduler
        Run on the Dask cluster whose scheduler is at this address (``tcp://host:8786``).
    resume
        Continue the sweep in ``out``: the chunks already written are kept.
    threads
        Threads of the batch engine when running here (default: every core).
    progress
        Draw a live progress line on stderr (default: when stderr is a terminal).
    figures
        When the sweep completes, draw its figures into ``out/figures`` and, if its points
        are random draws or a Saltelli design, write ``out/sensitivity.csv`` (Sobol indices).
    save_series
        Also save every variant's time series at this many uniform sample times from 0
        to ``t_final`` (2..10000), as the dataset ``out/series`` (see
        :mod:`mtnftc.studies.sweep.series`); read it with ``read_sweep(out, series=True)``. On
        resume, the default is what the sweep in ``out`` was started with.

    Returns
    -------
    SweepResult
        ``status`` is ``"interrupted"`` after Ctrl-C (the chunks written are kept).

    Raises
    ------
    ScenarioError
        For a bad spec or key path (nothing is written).
    OutputFolderError
        If ``out`` cannot take this sweep (nothing is written).
    SweepError
        For a bad argument (``workers``, ``threads``...), a missing optional dependency
        or an unreachable Dask scheduler (nothing is written).

    Any other error that ends the session leaves the manifest with ``status = "failed"``
    and the error's text (the chunks written are kept: ``resume`` continues).
    """
    _arguments(workers, scheduler, threads, save_series)
    _pyarrow()
    plan = _plan(spec)
    folder = SweepFolder(out, plan, columns(plan))
    done = folder.check(resume)
    folder.use_series(save_series, series_columns(actuators(plan)), done)
    points = folder.series_points
    client = cluster = None
    if workers is not None or scheduler is not None:
        client, cluster = open_cluster(workers, scheduler)
    where = "threads" if client is None else (scheduler or f"LocalCluster({workers} workers)")
    skipped = sum(plan.bounds(i)[1] - plan.bounds(i)[0] for i in done)
    todo = [i for i in range(plan.n_chunks) if i not in done]
    tracker = Progress(plan.total, skipped, progress)
    statuses: Counter = Counter()
    try:
        folder.start(resume)
        folder.write_manifest(status="running", done=skipped, ran_on=where, seeds=plan.seeds)
        logger.info(
            "sweep: %d variants in %d chunks, %d to run",
            plan.total,
            plan.n_chunks,
            plan.total - skipped,
        )

        def keep(i: int, cols: dict, series: dict | None) -> None:
            folder.write_part(i, cols, series)
            statuses.update(cols["status"].tolist())
            tracker.update(len(cols["variant"]))

        try:
            status = _execute(plan, todo, keep, client, threads, points)
        except Exception as exc:  # the manifest must not say "running" for ever
            _record_failure(folder, tracker.done, where, exc)
            raise
    finally:
        tracker.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    result = SweepResult(
        Path(out),
        status,
        plan.total,
        tracker.done,
        skipped,
        dict(statuses),
        tracker.elapsed,
        tracker.rate,
        where,
        plan.seeds,
    )
    folder.write_manifest(
        status=status,
        done=tracker.done,
        ran_on=where,
        seeds=plan.seeds,
        last_session=result.summary(),
    )
    logger.info("sweep %s: %s", status, tracker.line())
    if figures and status == "complete":
        write_outputs(out)
    return result


def _positive_int(value, name: str) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise SweepError(f"{name} must be a positive integer, got {value!r}")


def _arguments(workers, scheduler, threads, save_series) -> None:
    """Check :func:`sweep`'s arguments before anything is read or written."""
    if workers is not None and scheduler is not None:
        raise SweepError("give workers or scheduler, not both")
    _positive_int(workers, "workers")
    _positive_int(threads, "threads")
    if scheduler is not None and not isinstance(scheduler, str):
        raise SweepError(f"scheduler must be an address string, got {scheduler!r}")
    if save_series is not None:
        check_points(save_series)


def _record_failure(folder: SweepFolder, done: int, where: str, exc: Exception) -> None:
    """Mark the manifest ``failed`` with the reason (if it can still be written)."""
    try:
        folder.write_manifest(
            status="failed", done=done, ran_on=where, seeds=folder.plan.seeds, error=one_line(exc)
        )
    except OSError:
        pass  # the error being raised says why (a full disk, most likely)


def write_outputs(folder: str | Path, metrics=None) -> list[Path]:
    """Draw the figures of a finished sweep, and its Sobol indices where they apply; list them.

    ``metrics``: the metrics the figures draw (``None``: the default set; see
    :func:`mtnftc.studies.sweep.figures.write_sweep_figures`).
    """
    from mtnftc.studies.sweep.figures import write_sweep_figures
    from mtnftc.studies.sweep.sensitivity import write_sensitivity

    written = write_sweep_figures(folder, metrics)
    table = write_sensitivity(folder)
    return written + ([table] if table is not None else [])


def _execute(plan: SweepPlan, todo: list[int], keep, client, threads, points) -> str:
    """Run the chunks; return ``"complete"`` or ``"interrupted"`` (Ctrl-C between chunks)."""
    try:
        if client is not None:
            run_on_dask(client, plan, todo, keep, points)
        else:
            _run_here(plan, todo, keep, threads, points)
    except (Interrupted, KeyboardInterrupt):
        return "interrupted"
    return "complete"


def _prepared(plan: SweepPlan, index: int, points: int | None) -> tuple:
    chunk = prepare_chunk(plan, index)
    return chunk, (None if points is None else series_chunk(plan, chunk, points))


def _run_here(plan: SweepPlan, todo: list[int], keep, threads, points: int | None) -> None:
    """Run the chunks in this process, building each next chunk while the engine runs one.

    The compiled driver releases the GIL, so a helper thread's Python work (building
    and packing the next chunk's variants, and running them one by one for their series)
    fills the cores the driver leaves idle while this thread runs, then turns the
    metrics into rows and writes them.
    """
    if not todo:
        return
    pool = ThreadPoolExecutor(1, thread_name_prefix="mtnftc-sweep-prepare")
    try:
        following = pool.submit(_prepared, plan, todo[0], points)
        for k, i in enumerate(todo):
            chunk, series = following.result()
            if k + 1 < len(todo):
                following = pool.submit(_prepared, plan, todo[k + 1], points)
            keep(i, finish_chunk(chunk, threads), series)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
