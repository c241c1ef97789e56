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

__all__ = ["batch_to_pandas", "result_html", "result_to_pandas", "result_to_xarray"]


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
    return pd.DataFrame({name: np.asarray(result[name]) for name in result.names}, index=index)


def result_to_xarray(result: SimulationResult):
    """Return every series of a run as an :class:`xarray.Dataset` over the coordinate ``t``.

    The scenario's name, the engine and the status are attributes of the dataset.
    """
    xr = _require("xarray")
    data = {name: ("t", np.asarray(result[name])) for name in result.names}
    attrs = {"scenario": result.scenario.name, "engine": result.engine, "status": result.status}
    return xr.Dataset(data, coords={"t": np.asarray(result.t)}, attrs=attrs)


def batch_to_pandas(batch: BatchResult):
    """Return a batch's parameters and metrics as a DataFrame, one row per variant.

    A metric with one value per actuator becomes flat columns ``max_abs_input_1``,
    ``max_abs_input_2``, ...; a parameter array keeps its path as its column name.
    """
    pd = _require("pandas")
    columns: dict[str, np.ndarray] = {}
    for name, values in [*batch.params.items(), *batch.metrics.items()]:
        array = np.asarray(values)
        if array.ndim == 2:
            for j in range(array.shape[1]):
                columns[f"{name}_{j + 1}"] = array[:, j]
        else:
            columns[name] = array
    return pd.DataFrame(columns)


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
            ("max |u_j|", ", ".join(f"{x:.4g}" for x in m["max_abs_input"])),
            ("steps (rejected)", f"{m['n_steps']} ({m['n_rejected']})"),
        ]
    )
    claims = _rows(
        (("held" if held else "FAILED") + ": " + claim, detail)
        for claim, held, detail in result.claims()
    )
    return f"<div>{head}{metrics}<p>{html.escape(claims_heading(result))}:</p>{claims}</div>"
