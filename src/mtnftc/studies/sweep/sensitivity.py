"""Global sensitivity of a sweep's metrics to its axes: Sobol indices computed with SALib.

* ``combine = "saltelli"``: the points are Saltelli's design (``SALib.sample.sobol``,
  ``samples`` base points, ``samples * (d + 2)`` points for ``d`` axes), and
  :func:`SALib.analyze.sobol.analyze` gives the first-order (``S1``) and total (``ST``)
  Sobol indices with their 95 % confidence half-widths;
* random draws (random axes, ``lhs``, ``sobol``): :func:`SALib.analyze.rbd_fast.analyze`
  estimates the first-order indices (``S1``) from the given points.

Each axis is taken on the unit interval it is drawn from (its quantile), so a
log-uniform or normal axis is analysed as drawn. A metric that is not finite in every
variant (a run that diverged) is analysed over the finite ones (``rbd_fast``) or
skipped with a note (``saltelli``, whose design needs every point).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["METRICS", "sensitivity", "sensitivity_applies"]

METRICS = (
    "min_funnel_margin",
    "rms_tracking_error",
    "max_abs_tracking_error",
    "control_energy",
    "funnel_kept",
)


def _salib():
    try:
        import SALib  # noqa: F401
    except ImportError:
        from mtnftc.errors import SweepError

        raise SweepError(
            "Sobol indices need SALib: python -m pip install 'mtnftc[sweep]'"
        ) from None


def sensitivity_applies(plan: dict) -> bool:
    """Whether the sweep's points are random draws or a Saltelli design."""
    if plan["combine"] in ("lhs", "sobol", "saltelli"):
        return True
    return bool(plan["axes"]) and all(a["kind"] not in ("values", "range") for a in plan["axes"])


def _unit(df, plan: dict) -> np.ndarray:
    """Each variant's axes as quantiles in [0, 1] (what the sample was drawn on)."""
    from mtnftc.studies.sweep.axes import Axis

    cols = []
    for a in plan["axes"]:
        axis = Axis(a["path"], a["kind"], tuple(a["args"]))
        cols.append(axis.to_unit(df[a["path"]].to_numpy()))
    return np.column_stack(cols)


def sensitivity(df, plan: dict, metrics=METRICS, seed: int = 0):
    """Return a DataFrame of Sobol indices: one row per (metric, axis).

    Columns: ``metric``, ``axis``, ``S1``, ``S1_conf``, ``ST``, ``ST_conf`` (NaN for
    ``rbd_fast``, which gives first-order indices only), ``method``, ``n``.
    """
    import pandas as pd

    _salib()
    names = [a["path"] for a in plan["axes"]]
    problem = {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}
    df = df.sort_values("variant")
    rows = []
    for metric in metrics:
        y = df[metric].to_numpy(float)
        if plan["combine"] == "saltelli":
            from SALib.analyze import sobol

            y = y.reshape(-1, plan["monte_carlo"]).mean(axis=1)  # mean over repetitions
            if not np.all(np.isfinite(y)) or np.ptp(y) == 0:
                continue
            res = sobol.analyze(problem, y, calc_second_order=False, seed=seed)
            rows += _index_rows(metric, names, res, "sobol", y.size)
            continue
        from SALib.analyze import rbd_fast

        ok = np.isfinite(y)
        if ok.sum() < 2 * len(names) + 10 or np.ptp(y[ok]) == 0:
            continue
        res = rbd_fast.analyze(problem, _unit(df, plan)[ok], y[ok], seed=seed)
        rows += _index_rows(metric, names, res, "rbd_fast", int(ok.sum()))
    cols = ["metric", "axis", "S1", "S1_conf", "ST", "ST_conf", "method", "n"]
    return pd.DataFrame(rows, columns=cols)


def write_sensitivity(folder: str | Path) -> Path | None:
    """Write ``folder/sensitivity.csv`` when the sweep's points are draws; return its path."""
    from mtnftc._base.files import atomic_write_text
    from mtnftc.studies.sweep.store import read_manifest, read_sweep

    folder = Path(folder)
    manifest = read_manifest(folder)
    plan = manifest["plan"]
    if not sensitivity_applies(plan) or manifest.get("status") not in ("complete", None):
        return None
    df = read_sweep(folder, [*(a["path"] for a in plan["axes"]), *METRICS])
    if len(df) != manifest["variants"]:
        return None
    table = sensitivity(df, plan, seed=plan["seed"])
    atomic_write_text(folder / "sensitivity.csv", table.to_csv(index=False, float_format="%.6g"))
    return folder / "sensitivity.csv"


def _index_rows(metric: str, names: list, res, method: str, count: int) -> list[tuple]:
    """Rows (metric, axis, S1, S1_conf, ST, ST_conf, method, n) of one SALib analysis."""
    total = res["ST"] if "ST" in res else [np.nan] * len(names)
    total_conf = res["ST_conf"] if "ST_conf" in res else [np.nan] * len(names)
    return [
        (metric, name, res["S1"][j], res["S1_conf"][j], total[j], total_conf[j], method, count)
        for j, name in enumerate(names)
    ]
