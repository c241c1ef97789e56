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
    from mtnftc.scenario.core import Scenario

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


def scenario_html(sc: Scenario) -> str:
    """Return a scenario as HTML (Jupyter): its dimensions and its TOML text."""
    from mtnftc.scenario.files import scenario_to_toml

    head = f"<b>Scenario</b> {html.escape(sc.name)} (n={sc.n}, p={sc.p}, s={sc.s})"
    return f"<div>{head}<pre>{html.escape(scenario_to_toml(sc))}</pre></div>"


def scenario_repr(sc: Scenario) -> str:
    """Return a readable multi-line summary of a scenario."""
    sw = type(sc.switching).__name__
    faults = ", ".join(
        f"{type(f).__name__}(actuator {f.actuator}, t={f.time:g})" for f in sc.actuators.faults
    )
    ext = sc.plant.external_fault
    lines = [
        f"Scenario({sc.name!r}: n={sc.n}, p={sc.p}, s={sc.s}",
        f"  reference  y_d = {sc.reference.y_d}",
        f"  faults     {faults or 'none'}"
        + (f"; external E = {ext.E} at t={ext.time:g}" if ext is not None else ""),
        f"  funnel     xi_0={sc.funnel.xi_0:g}, xi_inf={sc.funnel.xi_inf:g}, a={sc.funnel.a:g}, "
        f"s_min={sc.funnel.s_min:g}, s_max={sc.funnel.s_max:g}",
        f"  controller {_controller(sc.controller)}",
        f"  switching  {sw}",
        f"  simulation t_final={sc.simulation.t_final:g}, {sc.simulation.method})",
    ]
    return "\n".join(lines)


def _controller(c) -> str:
    """Return the controller in a line: its kind's gains (and the MTN's approximator)."""
    if c.kind == "ppc":
        return f"ppc k={list(c.k)}, rho_inf={list(c.rho_inf)}, decay={list(c.decay)}"
    if c.kind == "pid":
        return f"pid kp={c.kp:g}, ki={c.ki:g}, kd={c.kd:g}, tf={c.tf:g}"
    return f"q_m={c.q_m:g}, mu={list(c.mu)}, {_approximator(c.basis)} on {c.inputs}"


def _approximator(basis) -> str:
    """Return the approximator in a few words: ``MTN pure m=2``, ``RBF 9 centres, w=1.5``."""
    if basis.kind in ("pure", "full"):
        return f"MTN {basis.kind} m={basis.order}"
    name = "RBF" if basis.kind == "rbf" else "fuzzy"
    return f"{name} {basis.order} centres, w={basis.width:g},"
