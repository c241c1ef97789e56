"""Running a sweep's chunks on a Dask cluster (``dask.distributed``).

The client (this process) keeps a bounded number of chunks in flight, two per worker,
and writes each chunk's rows as it comes back, so memory stays flat whatever the
number of variants. A chunk whose worker dies is run again elsewhere (``retries``).
Each worker runs one chunk at a time with all its threads; it builds each group's
scenario once and loads each compiled structure from the engine's on-disk cache
(compiling it once per machine).
"""

from __future__ import annotations

import itertools
import uuid
from collections.abc import Callable, Iterable

from mtnftc.errors import SweepError
from mtnftc.studies.sweep.chunks import finish_chunk, prepare_chunk, series_chunk
from mtnftc.studies.sweep.spec import SweepPlan

__all__ = ["CONNECT_TIMEOUT", "RETRIES", "SweepError", "open_cluster", "run_on_dask"]

CONNECT_TIMEOUT = "20s"
RETRIES = 2
PER_WORKER = 2  # chunks in flight per worker


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SweepError(
            "--workers and --scheduler need dask.distributed: python -m pip install "
            "'mtnftc[sweep]'"
        ) from None
    return distributed


def open_cluster(workers: int | None = None, scheduler: str | None = None):
    """Return ``(client, cluster)``: a client of ``scheduler``, or of a new LocalCluster.

    The LocalCluster has ``workers`` processes of one thread each (``cluster`` is None
    for a scheduler given by address).
    """
    distributed = _distributed()
    if scheduler is not None:
        try:
            return distributed.Client(scheduler, timeout=CONNECT_TIMEOUT), None
        except (OSError, TimeoutError, ValueError) as exc:
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise SweepError(
                f"cannot connect to the Dask scheduler {scheduler}: {reason}"
            ) from None
    cluster = distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return distributed.Client(cluster), cluster


def _task(plan: SweepPlan, index: int, points: int | None) -> tuple[dict, dict | None]:
    """Run one chunk on a worker, with the worker's threads; return its rows and series."""
    from distributed import get_worker

    try:
        threads = get_worker().state.nthreads
    except (AttributeError, ValueError):
        threads = None
    chunk = prepare_chunk(plan, index)
    series = None if points is None else series_chunk(plan, chunk, points)
    return finish_chunk(chunk, threads), series


def run_on_dask(
    client,
    plan: SweepPlan,
    todo: Iterable[int],
    on_chunk: Callable[[int, dict, dict | None], None],
    points: int | None = None,
) -> None:
    """Run the chunks ``todo`` on ``client``'s cluster; call ``on_chunk(i, columns, series)``.

    ``series`` is None unless ``points`` (the ``--save-series`` sample count) is given.

    ``on_chunk`` runs in this process, in the order the chunks finish. On any error or
    Ctrl-C the chunks still running are cancelled and the exception propagates.
    """
    distributed = _distributed()
    shared = client.scatter(plan, broadcast=True, hash=False)
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    token = uuid.uuid4().hex[:8]
    pending = iter(todo)
    index_of: dict = {}
    done = distributed.as_completed()

    def submit(i: int) -> None:
        future = client.submit(
            _task,
            shared,
            i,
            points,
            key=f"mtnftc-sweep-{plan.digest}-{token}-{i}",
            retries=RETRIES,
        )
        index_of[future] = i
        done.add(future)

    for i in itertools.islice(pending, PER_WORKER * workers):
        submit(i)
    try:
        for future in done:
            i = index_of.pop(future)
            columns, series = future.result()
            future.release()
            on_chunk(i, columns, series)
            following = next(pending, None)
            if following is not None:
                submit(following)
    finally:
        if index_of:
            client.cancel(list(index_of))
