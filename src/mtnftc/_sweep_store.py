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
"""

from __future__ import annotations

import io
import json
import os
import re
import time
from pathlib import Path

from ._io import atomic_write_bytes, atomic_write_text
from ._sweep_spec import SweepPlan
from .output import OutputFolderError, OutputWriteError
from .scenario_file import scenario_from_dict, scenario_to_toml

__all__ = ["FORMAT", "SweepFolder", "arrow_schema"]

FORMAT = "mtnftc-sweep/1"
_PART = re.compile(r"part-(\d{6,})\.parquet")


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
        """Return the chunks that have a part file (in ``results/``, or in ``folder``)."""
        folder = self.results if folder is None else folder
        if not folder.is_dir():
            return set()
        found = (_PART.fullmatch(p.name) for p in folder.iterdir())
        return {int(m.group(1)) for m in found if m}

    def start(self, resume: bool) -> None:
        """Create the folder, write the spec, the base scenario and the manifest."""
        try:
            folders = [self.results] + ([self.series] if self.series_points else [])
            for folder in folders:
                folder.mkdir(parents=True, exist_ok=True)
                for stale in folder.glob(".part-*.tmp"):  # left by a killed writer
                    stale.unlink(missing_ok=True)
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
    from . import __version__

    return __version__


def _spec_note() -> str:
    return "# this sweep was started from Python; manifest.json holds its plan\n"
