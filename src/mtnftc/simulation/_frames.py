"""Results as pandas and xarray objects, and as HTML in Jupyter.

pandas and xarray are optional (``pip install "mtnftc[frames]"``); each function
says so, in one line, when its library is missing.
"""

from __future__ import annotations

import html
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mtnftc.simulation.batch import BatchResult
    from mtnftc.simulation.result import SimulationResult

__all__ = [
    "INTEGER_SERIES",
    "batch_columns",
    "batch_to_pandas",
    "batch_to_xarray",
    "result_html",
    "result_to_pandas",
    "result_to_xarray",
]

# The series that count (the mode, the fault phases): integers in a DataFrame or a
# Dataset (the closed loop, the CSV file and ``result[name]`` hold them as floats).
INTEGER_SERIES = ("sigma", "phase", "known_phase")


def _require(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(
            f"this needs {module}, which is not installed: pip install 'mtnftc[frames]'"
        ) from None


def result_to_pandas(result: SimulationResult):
    """Return every series of a run as a DataFrame indexed by time ``t``, one column each.

    A breakpoint's time appears twice (the values on each side), as in the CSV file.
    """
    pd = _require("pandas")
    index = pd.Index(np.asarray(result.t), name="t")
    return pd.DataFrame({name: _series(result, name) for name in result.names}, index=index)


def _series(result: SimulationResult, name: str) -> np.ndarray:
    """Return a series as an array: :data:`INTEGER_SERIES` as integers."""
    values = np.asarray(result[name])
    if name in INTEGER_SERIES and np.isfinite(values).all():
        return values.astype(np.int64)
    return values


def result_to_xarray(result: SimulationResult):
    """Return every series of a run as an :class:`xarray.Dataset` over the coordinate ``t``.

    The scenario's name, the engine and the status are attributes of the dataset.
    """
    xr = _require("xarray")
    data = {name: ("t", _series(result, name)) for name in result.names}
    attrs = {"scenario": result.scenario.name, "engine": result.engine, "status": result.status}
    return xr.Dataset(data, coords={"t": np.asarray(result.t)}, attrs=attrs)


def batch_columns(batch: BatchResult) -> dict[str, np.ndarray]:
    """Return a batch's parameters and metrics as flat columns, one entry per variant.

    A parameter array keeps its path as its name; a metric with one value per
    actuator becomes ``max_abs_input_1``, ``max_abs_input_2``, ... and the fault times
    ``fault_time_1``, ... (one per ``[[actuators.faults]]``); the peak errors after the
    faults are flattened by :func:`~mtnftc.simulation.metrics.after_fault_columns`, the
    sweep table's columns: ``max_abs_tracking_error_after_fault_1``, ... and
    ``max_abs_tracking_error_after_external_fault``, beside ``external_fault_time``.
    """
    from mtnftc.simulation.metrics import AFTER_FAULT, after_fault_columns

    metrics = dict(batch.metrics)
    windows = metrics.pop(AFTER_FAULT, None)
    if windows is not None and "fault_time" in metrics:  # (a BatchResult made by hand may not)
        metrics.update(
            after_fault_columns(windows, metrics["fault_time"], metrics.get("external_fault_time"))
        )
    elif windows is not None:
        metrics[AFTER_FAULT] = windows
    columns: dict[str, np.ndarray] = {}
    for name, values in [*batch.params.items(), *metrics.items()]:
        array = np.asarray(values)
        if array.ndim == 2:
            for j in range(array.shape[1]):
                columns[f"{name}_{j + 1}"] = array[:, j]
        else:
            columns[name] = array
    return columns


def batch_to_pandas(batch: BatchResult):
    """Return a batch's parameters and metrics as a DataFrame, one row per variant.

    The columns of :func:`batch_columns`, in its order.
    """
    pd = _require("pandas")
    return pd.DataFrame(batch_columns(batch))


def batch_to_xarray(batch: BatchResult):
    """Return a batch's metrics as an :class:`xarray.Dataset` over the dimension ``variant``.

    Each metric column of :func:`batch_columns` is a variable over ``variant`` (0, 1,
    ...); what makes the variants differ is a coordinate on it: each parameter array,
    named by its path (``actuators.faults[0].time``), and the fault times
    (``fault_time_1``, ..., ``external_fault_time``). The engine is an attribute of the
    dataset.
    """
    xr = _require("xarray")
    columns = batch_columns(batch)
    params = {*batch.params, "external_fault_time"}
    params.update(k for k in columns if k.startswith("fault_time_"))
    coords = {"variant": np.arange(len(batch))}
    coords.update({k: ("variant", v) for k, v in columns.items() if k in params})
    data = {k: ("variant", v) for k, v in columns.items() if k not in params}
    return xr.Dataset(data, coords=coords, attrs={"engine": batch.engine})


def _rows(pairs) -> str:
    cells = "".join(
        f"<tr><th style='text-align:left'>{html.escape(str(k))}</th>"
        f"<td style='text-align:left'>{html.escape(str(v))}</td></tr>"
        for k, v in pairs
    )
    return f"<table>{cells}</table>"


def result_html(result: SimulationResult) -> str:
    """Return a run as HTML (Jupyter): the status, key metrics and the claims check."""
    from mtnftc.simulation.metrics import claims_heading

    m = result.metrics
    head = (
        f"<b>SimulationResult</b> {html.escape(result.scenario.name)}: "
        f"<b>{html.escape(result.status)}</b> at t = {result.t_end:g} s "
        f"of {m['t_final']:g} s ({html.escape(result.engine)})"
    )
    metrics = _rows(
        [
            ("min funnel margin", f"{m['min_funnel_margin']:.4g}"),
            ("rms |gamma| (settled)", f"{m['rms_tracking_error']:.4g}"),
            ("max |gamma| (settled)", f"{m['max_abs_tracking_error']:.4g}"),
            ("max |u_j|", result.scenario.plant.input_values(m["max_abs_input"])),
            ("steps (rejected)", f"{m['n_steps']} ({m['n_rejected']})"),
        ]
    )
    claims = _rows(
        (("held" if held else "FAILED") + ": " + claim, detail)
        for claim, held, detail in result.claims()
    )
    return f"<div>{head}{metrics}<p>{html.escape(claims_heading(result))}:</p>{claims}</div>"
