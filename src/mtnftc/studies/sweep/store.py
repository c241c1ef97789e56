"""A sweep's output folder: a Parquet dataset written chunk by chunk, and its manifest.

::

    DIR/spec.toml                   the spec as given
    DIR/scenario.toml               the base scenario, resolved (``set`` applied)
    DIR/manifest.json               plan, columns, progress and status of the sweep
    DIR/results/part-000000.parquet one file per finished chunk
    DIR/series/part-000000.parquet  its time series (``--save-series``), written first

Each file is written to a hidden temporary file beside it and renamed into place, so
the folder always holds whole chunks only: ``pandas.read_parquet(DIR / "results")``
reads what is finished (hidden files are skipped) however the sweep was stopped, and
``--resume`` redoes only the chunks that have no part file. A chunk's series part is
written before its results part, so a chunk with a results part has both.

A part file damaged afterwards (a truncated copy, a full disk, a file from another
sweep) is found by :func:`part_problem`: its footer must read, its row count and its
variant ids must be the chunk's. ``--resume`` runs such a chunk again, keeping the
damaged file beside it as ``.part-NNNNNN.parquet.damaged`` (hidden, so readers skip it);
:func:`mtnftc.read_sweep` refuses it with one line naming the file.
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtnftc._base.files import atomic_write_bytes, atomic_write_text
from mtnftc.errors import SweepError, one_line
from mtnftc.output import OutputFolderError, OutputWriteError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_toml
from mtnftc.studies.sweep.spec import SweepPlan

__all__ = [
    "FORMAT",
    "SweepFolder",
    "arrow_schema",
    "chunk_bounds",
    "ids_problem",
    "part_index",
    "part_problem",
    "read_manifest",
]

FORMAT = "mtnftc-sweep/1"
_PART = re.compile(r"part-(\d{6,})\.parquet")
DAMAGED = ".damaged"  # suffix of a damaged part set aside on resume
logger = logging.getLogger("mtnftc.sweep")


def read_manifest(folder: str | Path) -> dict:
    """Return the manifest of the sweep folder ``folder``.

    Raises
    ------
    SweepError
        One line naming the folder: no manifest, not JSON, or not a sweep's manifest.
    """
    path = Path(folder) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError(f"{one_line(folder)}: not a sweep folder (no manifest.json)") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        reason = one_line(getattr(exc, "strerror", None) or exc, 120)
        raise SweepError(f"{one_line(path)}: not a readable sweep manifest ({reason})") from None
    keys = ("columns", "variants", "chunk_size", "plan")
    if not isinstance(manifest, dict) or any(k not in manifest for k in keys):
        raise SweepError(f"{one_line(path)}: not a sweep manifest (keys {', '.join(keys)})")
    for key, least in (("variants", 0), ("chunk_size", 1)):
        value = manifest[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise SweepError(
                f"{one_line(path)}: not a sweep manifest ({key} is {one_line(repr(value))}, "
                f"not an integer >= {least})"
            )
    return manifest


def part_index(path: Path) -> int | None:
    """Return the chunk index of a part file's name (``part-000012.parquet``), else None."""
    match = _PART.fullmatch(path.name)
    return int(match.group(1)) if match else None


def chunk_bounds(index: int, chunk: int, total: int) -> tuple[int, int] | None:
    """Return the variants ``[lo, hi)`` of chunk ``index``; None if the sweep has no such chunk."""
    lo = index * chunk
    return (lo, min(lo + chunk, total)) if 0 <= lo < total else None


def part_problem(path: Path, bounds: tuple[int, int] | None, *, series: bool = False):
    """Return why the part file ``path`` is not chunk ``bounds``'s, or None if it is.

    Its footer must read, and its ``variant`` column must be the chunk's ids in order
    (a results part: one row each; a series part: the chunk's ids, rows of a variant
    together). Only the footer and that column are read.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if bounds is None:
        return "not a chunk of this sweep (its number is past the last chunk)"
    lo, hi = bounds
    try:
        meta = pq.read_metadata(path)
        if not series and meta.num_rows != hi - lo:
            return f"{meta.num_rows} rows where its chunk has {hi - lo}"
        ids = pq.read_table(path, columns=["variant"], use_threads=False)["variant"]
        ids = ids.to_numpy()
    except (pa.ArrowException, OSError, KeyError, ValueError) as exc:
        return f"unreadable: {one_line(exc, 160)}"
    return ids_problem(ids, bounds, series=series)


def ids_problem(ids: np.ndarray, bounds: tuple[int, int], *, series: bool = False):
    """Return why the variant ids of a part are not chunk ``bounds``'s, or None if they are."""
    lo, hi = bounds
    if series:
        wrong = ids.size and (ids.min() < lo or ids.max() >= hi or np.any(np.diff(ids) < 0))
    else:
        wrong = not np.array_equal(ids, np.arange(lo, hi))
    return f"its variant ids are not those of its chunk ({lo}..{hi - 1})" if wrong else None


def arrow_schema(cols: list[tuple[str, str]]):
    """Return the pyarrow schema of the result columns (JSON columns are strings)."""
    import pyarrow as pa

    types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}
    return pa.schema([(name, types.get(kind, pa.string())) for name, kind in cols])


class SweepFolder:
    """The output folder of one sweep."""

    def __init__(self, path: str | Path, plan: SweepPlan, cols: list[tuple[str, str]]):
        self.path, self.plan, self.cols = Path(path), plan, cols
        self.results = self.path / "results"
        self.series = self.path / "series"
        self.schema = arrow_schema(cols)
        self.series_points: int | None = None
        self.series_cols: list[tuple[str, str]] = []
        self._old: dict = {}
        self.damaged: list[tuple[Path, str]] = []  # found by check(): set aside by start()

    def use_series(self, requested: int | None, cols: list[tuple[str, str]], done: set) -> None:
        """Set the series to save: as asked, or on resume as the sweep in the folder saves.

        Raises
        ------
        OutputFolderError
            If the sweep in the folder saves other series (or none, with chunks done).
        """
        old = (self._old.get("series") or {}).get("points")
        if self._old and requested is not None and old not in (None, requested):
            raise OutputFolderError(
                f"{self.path}: this sweep saves series of {old} points: resume it with "
                f"--save-series {old} or without the option"
            )
        if self._old and requested is not None and old is None and done:
            raise OutputFolderError(
                f"{self.path}: this sweep was started without --save-series and its finished "
                "chunks have no series: resume it without the option, or use another folder"
            )
        self.series_points = requested if requested is not None else old
        self.series_cols = cols if self.series_points is not None else []

    def check(self, resume: bool) -> set[int]:
        """Check the folder may take this sweep (nothing written); return the chunks done."""
        path = self.path
        if path.exists() and not path.is_dir():
            raise OutputFolderError(f"{path}: exists and is not a folder")
        if not path.exists() or not any(path.iterdir()):
            return set()
        manifest = path / "manifest.json"
        if not resume:
            raise OutputFolderError(
                f"{path}: output folder exists and is not empty (use --resume to continue "
                "the sweep it holds, or another folder)"
            )
        try:
            if not manifest.is_file():  # a FIFO would block the read: no hang, a refusal
                raise ValueError(manifest)
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            reason = "not a sweep folder (no readable manifest.json)"
            raise OutputFolderError(f"{path}: {reason}") from None
        if old.get("format") != FORMAT or old.get("digest") != self.plan.digest:
            raise OutputFolderError(
                f"{path}: holds another sweep (its spec, base scenario or chunk size differ "
                "from this one): resume it with its own spec.toml, or use another folder"
            )
        self._old = old
        done = self.done_chunks()
        if (old.get("series") or {}).get("points") is not None:
            done &= self.done_chunks(self.series)
        return done

    def done_chunks(self, folder: Path | None = None) -> set[int]:
        """Return the chunks that have a sound part file (in ``results/``, or in ``folder``).

        A part that :func:`part_problem` finds damaged is not done: it is noted in
        :attr:`damaged`, and :meth:`start` sets it aside so that its chunk runs again.
        """
        folder = self.results if folder is None else folder
        if not folder.is_dir():
            return set()
        done = set()
        for path in sorted(folder.iterdir()):
            index = part_index(path)
            if index is None:
                continue
            bounds = chunk_bounds(index, self.plan.chunk, self.plan.total)
            problem = part_problem(path, bounds, series=folder == self.series)
            if problem is None:
                done.add(index)
            else:
                self.damaged.append((path, problem))
        return done

    def start(self, resume: bool) -> None:
        """Create the folder, write the spec, the base scenario and the manifest."""
        try:
            folders = [self.results] + ([self.series] if self.series_points else [])
            for folder in folders:
                folder.mkdir(parents=True, exist_ok=True)
                for stale in folder.glob(".part-*.tmp"):  # left by a killed writer
                    stale.unlink(missing_ok=True)
            for path, problem in self.damaged:
                aside = path.with_name(f".{path.name}{DAMAGED}")
                os.replace(path, aside)
                where = path.relative_to(self.path)
                logger.warning(
                    "sweep: %s is damaged (%s): its chunk runs again (the file is kept as %s)",
                    where,
                    problem,
                    aside.name,
                )
            self.damaged.clear()
            if not resume or not (self.path / "spec.toml").exists():
                atomic_write_text(self.path / "spec.toml", self.plan.text or _spec_note())
                base = scenario_to_toml(scenario_from_dict(self.plan.scenario))
                atomic_write_text(self.path / "scenario.toml", base)
        except OSError as exc:
            raise OutputWriteError("cannot write", self.path, exc) from None

    def write_part(self, index: int, columns: dict, series: dict | None = None) -> None:
        """Write one chunk's rows as ``results/part-NNNNNN.parquet``, atomically.

        With ``series``, its rows go to ``series/part-NNNNNN.parquet`` first.
        """
        if series is not None:
            self._write(self.series, index, series, arrow_schema(self.series_cols))
        self._write(self.results, index, columns, self.schema)

    def _write(self, folder: Path, index: int, columns: dict, schema) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({n: columns[n] for n in schema.names}, schema=schema)
        buffer = io.BytesIO()
        pq.write_table(table, buffer, compression="zstd")
        target = folder / f"part-{index:06d}.parquet"
        try:
            atomic_write_bytes(target, buffer.getvalue())
        except OSError as exc:
            raise OutputWriteError("cannot write", target, exc) from None

    def write_manifest(self, **state) -> dict:
        """Write ``manifest.json``: the plan, the columns and ``state`` (status, counts...)."""
        manifest = {
            "format": FORMAT,
            "mtnftc_version": _version(),
            "digest": self.plan.digest,
            "variants": self.plan.total,
            "chunks": self.plan.n_chunks,
            "chunk_size": self.plan.chunk,
            "columns": [{"name": n, "type": k} for n, k in self.cols],
            "series": None if self.series_points is None else {"points": self.series_points},
            "series_columns": [{"name": n, "type": k} for n, k in self.series_cols],
            "plan": self.plan.describe(),
            "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "host": os.uname().nodename if hasattr(os, "uname") else "",
            **state,
        }
        text = json.dumps(manifest, indent=2, default=repr) + "\n"
        try:
            atomic_write_text(self.path / "manifest.json", text)
        except OSError as exc:
            raise OutputWriteError("cannot write", self.path / "manifest.json", exc) from None
        return manifest


def _version() -> str:
    from mtnftc._version import __version__

    return __version__


def _spec_note() -> str:
    return "# this sweep was started from Python; manifest.json holds its plan\n"


@dataclass
class SweepResult:
    """What a sweep did, and its table.

    Attributes
    ----------
    folder
        The output folder.
    status
        ``"complete"`` or ``"interrupted"``.
    total, done, skipped
        Variants in the sweep, finished (in all sessions), and found finished on resume.
    statuses
        Run status -> number of variants, over this session's chunks.
    elapsed, rate
        Seconds of this session, and variants per second it ran.
    where
        Where it ran: ``"threads"`` or the Dask cluster.
    seeds
        Which switching seeds the variants ran with (:attr:`SweepPlan.seeds`).
    """

    folder: Path
    status: str
    total: int
    done: int
    skipped: int
    statuses: dict = field(default_factory=dict)
    elapsed: float = 0.0
    rate: float = 0.0
    where: str = "threads"
    seeds: str = ""

    def to_pandas(self, columns: list[str] | None = None):
        """Return the finished rows as a DataFrame, sorted by variant (see :func:`read_sweep`)."""
        return read_sweep(self.folder, columns)

    def series(self, columns: list[str] | None = None):
        """Return the saved time series (``save_series``), sorted by variant and time."""
        return read_sweep(self.folder, columns, series=True)

    def summary(self) -> dict:
        """Return the summary as plain data (``mtnftc sweep --json``)."""
        return {
            "folder": str(self.folder),
            "status": self.status,
            "variants": self.total,
            "done": self.done,
            "skipped": self.skipped,
            "statuses": dict(self.statuses),
            "elapsed_s": round(self.elapsed, 3),
            "variants_per_s": round(self.rate, 2),
            "ran_on": self.where,
            "seeds": self.seeds,
        }


def read_sweep(folder: str | Path, columns: list[str] | None = None, *, series: bool = False):
    """Return the finished rows of a sweep folder as a pandas DataFrame, sorted by variant.

    Parameters
    ----------
    folder
        The sweep folder.
    columns
        Read only these columns (and ``variant``): a table of a million variants needs
        a few MB per numeric column, and far more for all of them with the messages.
    series
        Read the time series dataset (``--save-series``) instead: one row per variant and
        sample time, sorted by variant and time.

    Raises
    ------
    SweepError
        For a folder without a readable manifest, a column the table does not have,
        series a sweep did not save, or a damaged part file (named, with the reason:
        ``mtnftc sweep SPEC --out FOLDER --resume`` runs its chunk again).
    TypeError
        If ``columns`` is a string rather than a list of names.
    """
    import pyarrow as pa

    if isinstance(columns, str):
        raise TypeError(f"read_sweep: columns must be a list of names, got the string {columns!r}")
    folder = Path(folder)
    manifest = read_manifest(folder)
    key, where = ("series_columns", "series") if series else ("columns", "results")
    if series and not manifest.get("series"):
        raise SweepError(f"{folder}: this sweep saved no time series (run it with --save-series)")
    cols = [(c["name"], c["type"]) for c in manifest[key]]
    names = None
    if columns is not None:
        known = {n for n, _ in cols}
        unknown = [c for c in columns if c not in known]
        if unknown:
            raise SweepError(f"{folder}: the {where} table has no column {unknown[0]!r}")
        names = ["variant", *dict.fromkeys(c for c in columns if c != "variant")]
    schema = arrow_schema(cols)
    if names is not None:
        schema = pa.schema([schema.field(n) for n in names])
    # file by file: pyarrow's dataset scanner holds several times the data in its buffers
    parts = sorted((folder / where).glob("part-*.parquet"))
    if series:  # the chunks that are finished: a series part is written before its results
        parts = [p for p in parts if (folder / "results" / p.name).is_file()]
    bounds = [
        chunk_bounds(part_index(p), manifest["chunk_size"], manifest["variants"])
        if part_index(p) is not None
        else None
        for p in parts
    ]
    frame = _frame(parts, schema, bounds, series)
    if frame["variant"].is_monotonic_increasing:  # chunks in order: no sorted copy needed
        return frame
    # stable: a variant's series rows stay in time order
    return frame.sort_values("variant", kind="stable", ignore_index=True)


def _damaged(path: Path, reason: str) -> SweepError:
    folder = one_line(path.parent.parent)
    return SweepError(
        f"{one_line(path)}: damaged part file ({reason}): resume the sweep to run its chunk "
        f"again (mtnftc sweep {folder}/spec.toml --out {folder} --resume)"
    )


def _frame(parts: list[Path], schema, bounds: list, series: bool):
    """Read the part files into one DataFrame, filling arrays allocated once.

    The row counts come from the files' footers first, so the columns are allocated at
    their final size and each file is decoded into them and dropped: memory is the data
    plus one file (pyarrow's dataset scanner, or a list of per-file tables joined, keeps
    several times the data). Each file must be its chunk's (:func:`part_problem`'s
    rules, checked on the footer and on the variant column as it is read).
    """
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    counts = []
    for path, span in zip(parts, bounds, strict=True):
        if span is None:
            raise _damaged(path, "not a chunk of this sweep")
        try:
            counts.append(pq.read_metadata(path).num_rows)
        except (pa.ArrowException, OSError) as exc:
            raise _damaged(path, f"unreadable: {one_line(exc, 160)}") from None
        if not series and counts[-1] != span[1] - span[0]:
            raise _damaged(path, f"{counts[-1]} rows where its chunk has {span[1] - span[0]}")
    total = sum(counts)
    data = {f.name: np.empty(total, dtype=f.type.to_pandas_dtype()) for f in schema}
    start = 0
    for path, count, (lo, hi) in zip(parts, counts, bounds, strict=True):
        try:
            table = pq.read_table(path, columns=schema.names, schema=schema, use_threads=False)
            for name, column in data.items():
                column[start : start + count] = table.column(name).to_numpy(zero_copy_only=False)
        except (pa.ArrowException, OSError, KeyError, ValueError) as exc:
            raise _damaged(path, f"unreadable: {one_line(exc, 160)}") from None
        problem = ids_problem(data["variant"][start : start + count], (lo, hi), series=series)
        if problem:
            raise _damaged(path, problem)
        start += count
    return pd.DataFrame(data, copy=False)
