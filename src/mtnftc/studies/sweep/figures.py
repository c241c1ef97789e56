"""Figures of a sweep's table: metrics against one axis, heatmaps over two, distributions.

Which figures a sweep gets follows from its axes (:func:`figure_kinds`):

* one numeric grid axis: each metric against it (the mean over repetitions, their
  range as a band), the values where every variant kept the funnel shaded;
* two numeric grid axes: heatmaps of the minimum funnel margin, the rms tracking error
  and the peak input, with the line where the funnel is lost drawn (the 0.5 level of
  the fraction of variants that kept it);
* three or more numeric axes (grids or draws): a scatter matrix of the axes, every
  variant a point coloured by its minimum funnel margin, the variants that lost the
  funnel marked with a red cross, and on the diagonal the margin against each axis;
* random draws (random axes, Latin hypercube, Sobol, Saltelli, or repetitions):
  histograms and empirical CDFs of the metrics, with the funnel-kept rate.

The metrics drawn are :data:`LINE_METRICS` (against one axis) and :data:`MAP_METRICS`
(heatmaps, distributions) unless asked for by name (``metrics=``, ``mtnftc sweep-plot
--metrics``): any numeric column of the sweep's table but its ids and axes
(:func:`metric_names`), and ``peak_input``.

Every function returns a :class:`matplotlib.figure.Figure` on the Agg canvas;
:func:`write_sweep_figures` saves them as PNG files in ``DIR/figures``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

__all__ = [
    "check_metrics",
    "colour_scale",
    "distributions_figure",
    "figure_kinds",
    "heatmaps_figure",
    "kept_spans",
    "metric_names",
    "metrics_figure",
    "write_sweep_figures",
]

LINE_METRICS = (
    "min_funnel_margin",
    "rms_tracking_error",
    "max_abs_tracking_error",
    "peak_input",
    "control_energy",
)
MAP_METRICS = ("min_funnel_margin", "rms_tracking_error", "peak_input")
NOT_METRICS = ("variant", "point", "repeat", "seed")  # numeric columns that are ids
KEPT_COLOUR = "#2ca02c"
CONSTANT_SPREAD = 1e-6  # relative spread below which a heatmap is drawn as one value


def _figure(rows: int, cols: int, size: tuple[float, float]):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes.ravel()


def with_peak_input(df):
    """Return ``df`` with ``peak_input``: the largest ``max_abs_input_j`` of each row."""
    inputs = [c for c in df.columns if c.startswith("max_abs_input_")]
    df = df.copy()
    df["peak_input"] = df[inputs].max(axis=1) if inputs else np.nan
    return df


def _numeric_grid_axes(plan: dict) -> list[str]:
    if plan["combine"] not in ("product", "zip"):
        return []
    return [
        a["path"]
        for a in plan["axes"]
        if a["kind"] == "range"
        or (a["kind"] == "values" and all(_is_number(v) for v in a["args"]))
    ]


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def numeric_axes(plan: dict) -> list[str]:
    """Return the axes whose values are numbers: numeric grids and numeric draws."""
    out = []
    for a in plan["axes"]:
        if a["kind"] == "choice" or (a["kind"] == "values"):
            if all(_is_number(v) for v in a["args"]):
                out.append(a["path"])
        else:  # range, uniform, loguniform, normal, integers
            out.append(a["path"])
    return out


def figure_kinds(plan: dict) -> list[str]:
    """Return the figures a plan gets: metrics, heatmaps, scatter (matrix), distributions."""
    grid = _numeric_grid_axes(plan)
    kinds = []
    if len(grid) == 1:
        kinds.append("metrics")
    elif len(grid) == 2:
        kinds.append("heatmaps")
    if len(numeric_axes(plan)) >= 3:
        kinds.append("scatter")
    random = any(a["kind"] not in ("values", "range") for a in plan["axes"])
    if random or plan["monte_carlo"] > 1 or plan["combine"] not in ("product", "zip"):
        kinds.append("distributions")
    return kinds


def kept_spans(x: np.ndarray, kept: np.ndarray) -> list[tuple[float, float]]:
    """Return the intervals of sorted ``x`` where ``kept`` holds, edges halfway to neighbours.

    A run of kept values from ``x[i]`` to ``x[j]`` spans from halfway between ``x[i-1]``
    and ``x[i]`` (``x[0]`` itself at the start) to halfway between ``x[j]`` and ``x[j+1]``.
    """
    x, kept = np.asarray(x, float), np.asarray(kept, bool)
    mids = np.concatenate([[x[0]], (x[1:] + x[:-1]) / 2, [x[-1]]])
    spans, start = [], None
    for i, k in enumerate(kept.tolist()):
        if k and start is None:
            start = i
        if not k and start is not None:
            spans.append((float(mids[start]), float(mids[i])))
            start = None
    if start is not None:
        spans.append((float(mids[start]), float(mids[-1])))
    return spans


def metrics_figure(df, axis: str, metrics: tuple[str, ...] = LINE_METRICS):
    """Each of ``metrics`` against ``axis``; shaded where every variant kept the funnel."""
    df = with_peak_input(df)
    groups = df.groupby(axis, sort=True)
    x = np.asarray(sorted(groups.groups), float)
    kept = groups["funnel_kept"].all().to_numpy()
    fig, axes = _figure(len(metrics), 1, (7.0, 1.9 * max(len(metrics), 2)))
    for ax, name in zip(axes, metrics, strict=True):
        for lo, hi in kept_spans(x, kept):
            ax.axvspan(lo, hi, color=KEPT_COLOUR, alpha=0.15, lw=0)
        ax.plot(x, groups[name].mean().to_numpy(), marker=".", color="C0")
        if groups.size().max() > 1:
            ax.fill_between(x, groups[name].min(), groups[name].max(), color="C0", alpha=0.2)
        ax.set_ylabel(name.replace("_", " "), fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"shaded: funnel kept by every variant ({kept.mean():.0%} of the values)")
    axes[-1].set_xlabel(axis)
    return fig


def _edges(v: np.ndarray) -> np.ndarray:
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mids = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mids[0]], mids, [2 * v[-1] - mids[-1]]])


def grid_of(df, x: str, y: str, name: str):
    """Return ``(xs, ys, Z)``: the mean of ``name``; ``Z[i, j]`` is at ``xs[j], ys[i]``."""
    table = df.pivot_table(name, index=y, columns=x, aggfunc="mean", dropna=False)
    return table.columns.to_numpy(float), table.index.to_numpy(float), table.to_numpy(float)


def colour_scale(z: np.ndarray) -> tuple[object, str]:
    """Return ``(norm, note)`` for a heatmap of ``z``.

    Log colours when the positive values span more than 100x (the peak inputs of lost
    runs). A map whose spread is below ``CONSTANT_SPREAD`` of its size (the integrator's
    default relative tolerance: the spread is integration noise, not data) gets one flat
    colour and the note ``" = value everywhere (spread s)"`` for its title, where colour
    limits of its own would paint that noise across the whole scale; a spread below 1 %
    is stated in the note (``" (spread 0.04 %)"``), since the colours stretch it.
    """
    from matplotlib.colors import LogNorm, Normalize

    finite = z[np.isfinite(z)]
    spread = float(np.ptp(finite)) if finite.size else 0.0
    if finite.size and spread <= CONSTANT_SPREAD * np.abs(finite).max():
        centre = float(np.mean(finite))
        half = max(0.01 * abs(centre), 1e-12)
        note = f" = {centre:.4g} everywhere (spread {spread:.1g})"
        return Normalize(centre - half, centre + half), note
    positive = finite[finite > 0]
    if positive.size and positive.max() > 100 * positive.min():
        return LogNorm(positive.min(), positive.max()), ""
    size = np.abs(finite).max() if finite.size else 0.0
    if spread < 0.01 * size:  # the colours stretch a small spread: say how small
        return None, f" (spread {100 * spread / size:.2g} %)"
    return None, ""


def _map_title(kept) -> str:
    rate, n = float(kept.mean()), len(kept)
    if rate == 1.0:
        return f"funnel kept in every variant (all {n})"
    if rate == 0.0:
        return f"funnel lost in every variant (all {n}); x: lost"
    return f"black line: funnel lost beyond it; x: lost (funnel kept in {rate:.0%} of variants)"


def heatmaps_figure(df, x: str, y: str, metrics: tuple[str, ...] = MAP_METRICS):
    """Heatmaps of ``metrics`` over ``x`` and ``y``; the black line is where the funnel is lost."""
    from matplotlib.colors import LogNorm
    from matplotlib.ticker import ScalarFormatter

    df = with_peak_input(df).assign(_kept=lambda d: d["funnel_kept"].astype(float))
    xs, ys, kept = grid_of(df, x, y, "_kept")
    fig, axes = _figure(1, len(metrics), (4.6 * max(len(metrics), 2), 4.0))
    for ax, name in zip(axes, metrics, strict=True):
        _, _, z = grid_of(df, x, y, name)
        norm, note = colour_scale(z)
        mesh = ax.pcolormesh(_edges(xs), _edges(ys), z, shading="flat", cmap="viridis", norm=norm)
        bar = fig.colorbar(mesh, ax=ax, shrink=0.85)
        if not isinstance(norm, LogNorm):  # full tick values, never "1e-10 + 0.35"
            bar.formatter = ScalarFormatter(useOffset=False)
            bar.update_ticks()
        if xs.size > 1 and ys.size > 1 and np.nanmin(kept) < 0.5 < np.nanmax(kept):
            ax.contour(xs, ys, kept, levels=[0.5], colors="k", linewidths=2)
        lost = kept < 0.5
        if lost.any():
            gx, gy = np.meshgrid(xs, ys)
            ax.plot(gx[lost], gy[lost], "x", color="w", ms=4, alpha=0.8)
        ax.set_title(name.replace("_", " ") + note, fontsize=10)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    fig.suptitle(_map_title(df["funnel_kept"]))
    return fig


SCATTER_AXES = 6  # at most this many axes in the scatter matrix (the first ones)


def scatter_figure(df, paths: list[str]):
    """Return a scatter matrix of the axes ``paths``, coloured by the minimum funnel margin.

    Off the diagonal, axis ``j`` against axis ``i``, a point per variant; on the
    diagonal, the margin against axis ``i``. Variants that lost the funnel are red crosses.
    """
    paths = paths[:SCATTER_AXES]
    k = len(paths)
    margin = df["min_funnel_margin"].to_numpy(float)
    lost = ~df["funnel_kept"].to_numpy(bool)
    finite = margin[np.isfinite(margin)]
    lo, hi = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    fig, axes = _figure(k, k, (2.6 * k + 1.2, 2.4 * k))
    mesh = None
    for i, yname in enumerate(paths):
        for j, xname in enumerate(paths):
            ax = axes[i * k + j]
            x = df[xname].to_numpy(float)
            y = margin if i == j else df[yname].to_numpy(float)
            if i == j:
                ax.plot(x[~lost], y[~lost], ".", color=KEPT_COLOUR, ms=3, alpha=0.6)
            else:
                mesh = ax.scatter(
                    x[~lost], y[~lost], c=margin[~lost], s=6, cmap="viridis", vmin=lo, vmax=hi
                )
            ax.plot(x[lost], y[lost], "x", color="C3", ms=4)
            if i == k - 1:
                ax.set_xlabel(xname, fontsize=8)
            if i == j:
                ax.set_ylabel("min margin", fontsize=8)
            elif j == (1 if i == 0 else 0):  # the row's first panel that shows axis i
                ax.set_ylabel(yname, fontsize=8)
            ax.tick_params(labelsize=7)
    if mesh is not None:
        fig.colorbar(mesh, ax=axes, shrink=0.6, label="min funnel margin")
    fig.suptitle(f"{len(df)} variants; funnel lost in {int(lost.sum())} (red crosses)")
    return fig


def ecdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the empirical CDF of the finite ``values``: sorted values and ``(i + 1) / n``."""
    v = np.sort(np.asarray(values, float)[np.isfinite(values)])
    return v, np.arange(1, v.size + 1) / max(v.size, 1)


def _bins(finite: np.ndarray):
    """Return histogram bin edges for ``finite``: 30 over its span, or one around a constant.

    One bin of width 1 around a constant (NumPy's default) has no width past 2^53, where
    ``x + 0.5 == x``: the bin is then as wide as a part in 10^9 of the value.
    """
    if not finite.size:
        return 1
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo > 1e-12 * max(1.0, abs(lo), abs(hi)):
        return np.histogram_bin_edges(finite, bins=30)
    half = max(0.5, 1e-9 * max(abs(lo), abs(hi)))
    return np.array([lo - half, hi + half])


def distributions_figure(df, metrics: tuple[str, ...] = MAP_METRICS):
    """Histograms and empirical CDFs of ``metrics``, split by whether the funnel was kept.

    The histograms count variants: their count axes have integer ticks only.
    """
    from matplotlib.ticker import MaxNLocator

    df = with_peak_input(df)
    kept = df["funnel_kept"].to_numpy(bool)
    m = len(metrics)
    fig, axes = _figure(2, m, (4.4 * max(m, 2), 6.0))
    for j, name in enumerate(metrics):
        values = df[name].to_numpy(float)
        finite = values[np.isfinite(values)]
        bins = _bins(finite)
        for mask, label, colour in ((kept, "kept", KEPT_COLOUR), (~kept, "lost", "C3")):
            part = values[mask & np.isfinite(values)]
            if part.size:
                axes[j].hist(part, bins=bins, color=colour, alpha=0.6, label=label)
        xs, cdf = ecdf(values)
        axes[m + j].step(xs, cdf, where="post", color="C0")
        axes[j].set_title(name.replace("_", " "), fontsize=10)
        axes[j].yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: never 17.5
        axes[m + j].set_xlabel(name.replace("_", " "))
        axes[m + j].set_ylim(0, 1)
        axes[m + j].grid(alpha=0.3)
        for ax in (axes[j], axes[m + j]):  # long tick labels must not touch
            ax.xaxis.set_major_locator(MaxNLocator(5))
    axes[0].legend(title="funnel", fontsize=8)
    axes[0].set_ylabel("variants")
    axes[m].set_ylabel("empirical CDF")
    fig.suptitle(f"{len(df)} variants; funnel kept in {kept.mean():.1%}")
    return fig


def metric_names(manifest: dict) -> list[str]:
    """Return the metrics a sweep's table can draw: its numeric columns but ids and axes.

    ``peak_input`` (the largest ``max_abs_input_j``) is one of them when the table has those.
    """
    axes = {a["path"] for a in manifest["plan"]["axes"]}
    out = [
        c["name"]
        for c in manifest["columns"]
        if c["type"] in ("float64", "int64") and c["name"] not in (*NOT_METRICS, *axes)
    ]
    if any(n.startswith("max_abs_input_") for n in out):
        out.append("peak_input")
    return out


def check_metrics(metrics, manifest: dict) -> tuple[str, ...]:
    """Return ``metrics`` (names) as a tuple; a name not in :func:`metric_names` is an error.

    Raises
    ------
    SweepError
        ``--metrics: no metric 'NAME' in the sweep's table; valid: ...``, one line.
    """
    from mtnftc.errors import SweepError

    valid = metric_names(manifest)
    names = tuple(metrics)
    if not names:
        raise SweepError(f"--metrics: no metric named; valid: {', '.join(valid)}")
    for name in names:
        if name not in valid:
            raise SweepError(
                f"--metrics: no metric {name!r} in the sweep's table; valid: {', '.join(valid)}"
            )
    return tuple(dict.fromkeys(names))


def write_sweep_figures(folder: str | Path, metrics=None) -> list[Path]:
    """Draw the figures of the sweep in ``folder``; save them in ``folder/figures``; list them.

    ``metrics``: the metric columns to draw (:func:`metric_names`); ``None`` for
    :data:`LINE_METRICS` against one axis and :data:`MAP_METRICS` in heatmaps and
    distributions.
    """
    from mtnftc._base.files import atomic_write_bytes
    from mtnftc.output import figure_bytes
    from mtnftc.studies.sweep.store import read_manifest, read_sweep

    folder = Path(folder)
    manifest = read_manifest(folder)
    plan = manifest["plan"]
    chosen = None if metrics is None else check_metrics(metrics, manifest)
    line, maps = (LINE_METRICS, MAP_METRICS) if chosen is None else (chosen, chosen)
    drawn = {*line, *maps, "funnel_kept", "min_funnel_margin", *(a["path"] for a in plan["axes"])}
    # only the columns drawn: memory stays small however many variants the sweep has
    names = [c["name"] for c in manifest["columns"]]
    df = read_sweep(folder, [n for n in names if n in drawn or n.startswith("max_abs_input_")])
    if df.empty:
        return []
    grid = _numeric_grid_axes(plan)
    out = folder / "figures"
    out.mkdir(exist_ok=True)
    written = []
    for kind in figure_kinds(plan):
        # A metric that is NaN throughout (no steady state before t_final) is drawn empty,
        # without NumPy's "mean of empty slice" warnings on the terminal.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if kind == "metrics":
                fig = metrics_figure(df, grid[0], line)
            elif kind == "heatmaps":
                fig = heatmaps_figure(df, grid[0], grid[1], maps)
            elif kind == "scatter":
                fig = scatter_figure(df, numeric_axes(plan))
            else:
                fig = distributions_figure(df, maps)
        atomic_write_bytes(out / f"{kind}.png", figure_bytes(fig, dpi=110))
        written.append(out / f"{kind}.png")
    return written
