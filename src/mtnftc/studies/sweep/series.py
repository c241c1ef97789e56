"""Time series of a sweep's variants (``--save-series N``): the second dataset, ``series/``.

The batch engine's driver returns metrics only (its output grid is not kept, and the
kernel is not changed for this), so each variant asked for is run once more through
the single-run path, :func:`mtnftc.simulate` with the compiled engine, on the same
scenario as its batch row but with ``simulation.output_dt = t_final / (N - 1)``: its
output grid is then exactly the ``N`` sample times ``t_k = k * (t_final / (N - 1))``
(``t_{N-1} = t_final``). Grid points are dense-output evaluations inside the steps, so
this changes no integrator step: the samples are points of the same trajectory that the
batch row's metrics were computed on.

Layout, long format, one row per variant and sample time: ``variant``, ``t``, ``y``,
``y_d``, ``gamma`` (the tracking error), ``funnel_lower``, ``funnel_upper``, ``margin``,
``u1..up`` (controller inputs) and ``v1..vp`` (actuator outputs), under the names of
``mtnftc run``'s CSV. Where a breakpoint (a fault, a switch) falls on a sample time the
run has two samples there; the one after the jump is kept. A run that stops early (the
funnel is left, it diverges) has rows up to where it stopped; an invalid variant has
none. Long format because runs that stop early have fewer samples, and because
``df[df.variant == v]`` or a ``groupby("variant")`` is how such tables are read.
"""

from __future__ import annotations

import numpy as np

from mtnftc.scenario.core import Scenario

__all__ = ["DEFAULT_POINTS", "MAX_POINTS", "SIGNALS", "check_points", "sample", "series_columns"]

DEFAULT_POINTS = 200
MAX_POINTS = 10_000
SIGNALS = ("y", "y_d", "gamma", "funnel_lower", "funnel_upper", "margin")


def check_points(points) -> int:
    """Return ``points`` if it is an integer in 2..MAX_POINTS; raise SweepError otherwise."""
    if isinstance(points, bool) or not isinstance(points, int) or not 2 <= points <= MAX_POINTS:
        from mtnftc.errors import SweepError

        raise SweepError(
            f"save_series: expected a number of points in 2..{MAX_POINTS}, got {points!r}"
        )
    return points


def series_columns(p: int) -> list[tuple[str, str]]:
    """Return the series table's columns for at most ``p`` actuators."""
    names = [*SIGNALS, *(f"u{j}" for j in range(1, p + 1)), *(f"v{j}" for j in range(1, p + 1))]
    return [("variant", "int64"), ("t", "float64")] + [(n, "float64") for n in names]


def sample_times(t_final: float, points: int) -> np.ndarray:
    """Return the sample times: the compiled engine's grid ``k * (t_final / (points - 1))``."""
    times = np.arange(points) * (t_final / (points - 1))
    times[-1] = t_final
    return times


def sample(scenario: Scenario, points: int) -> dict[str, np.ndarray]:
    """Run ``scenario`` once (compiled) and return its series at the sample times."""
    from mtnftc.simulation.simulate import simulate

    t_final = scenario.simulation.t_final
    result = simulate(scenario.with_options(output_dt=t_final / (points - 1)), engine="compiled")
    times = sample_times(t_final, points)
    last = np.searchsorted(result.t, times, side="right") - 1  # after a jump at t_k
    keep = (last >= 0) & (result.t[np.maximum(last, 0)] == times)
    rows = last[keep]
    out = {"t": result.t[rows]}
    for name in result.names:
        out[name] = result[name][rows]
    return out


def chunk_series(variants: list, ids: np.ndarray, points: int, p: int) -> dict[str, np.ndarray]:
    """Return the series rows of a chunk's variants (a Scenario, or an error: no rows)."""
    cols = series_columns(p)
    parts: dict[str, list] = {name: [] for name, _ in cols}
    for v, scenario in zip(ids.tolist(), variants, strict=True):
        if not isinstance(scenario, Scenario):
            continue
        values = sample(scenario, points)
        count = values["t"].size
        parts["variant"].append(np.full(count, v, dtype=np.int64))
        for name, _ in cols[1:]:
            parts[name].append(values.get(name, np.full(count, np.nan)))
    return {
        name: np.concatenate(parts[name]) if parts[name] else np.empty(0, kind)
        for name, kind in ((n, np.int64 if k == "int64" else float) for n, k in cols)
    }
