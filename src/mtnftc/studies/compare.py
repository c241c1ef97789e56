"""Controllers side by side on one scenario: ``mtnftc compare`` and :func:`compare`.

Each controller is the scenario with its controller changed: the paper's (as given),
its ablations, other approximators, or a variant of the user's own (``--variant``). All
run on the same plant, faults, switching, reference and funnel, and one table compares
them:

====================== ==========================================================
column                 meaning
====================== ==========================================================
status, funnel kept    how the run ended, and whether the error stayed in the funnel
stopped at [s]         when a run that did not complete stopped (it left the funnel,
                       diverged...); NaN for a completed run
min margin             the smallest funnel margin (share of the funnel's width); NaN for
                       a run that left the funnel (0 there by definition)
rms error [a, b)       the rms tracking error over each window between the faults,
                       from the settle time to t_final (faults before it join the first
                       window): the scenario's windows, the same columns for every
                       controller; NaN where a run stopped before a window's end
peak abs(u)            the largest command of any actuator
control energy         the integral of sum_j u_j^2
TV(u) per s            the total variation of the commands on the output grid, summed
                       over the actuators, per second of the run (chattering)
adaptive parameters    estimates the controller adapts (betahat_1..n, betahat; none for
                       the baselines: a PID's integral is a state, not an estimate)
basis terms            nodes of the approximators, summed over the n steps
ns per evaluation      the compiled closed-loop right-hand side (control law, adaptive
                       laws and plant), median of timed loops on this machine
====================== ==========================================================

The folder (written as a whole, staged beside it and renamed into place)::

    DIR/table.md, table.csv   the table
    DIR/compare.json          the table and what ran (``mtnftc compare --json`` prints it);
                              standard JSON: a NaN of the table is null there
    DIR/tracking.png          y of each controller, and y_d
    DIR/funnel.png            the tracking error of each controller in the funnel
    DIR/inputs.png            every actuator's command u_j of each controller, a panel each
    DIR/scenario-NAME.toml    each controller's scenario (``mtnftc run`` takes it)
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import logging
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mtnftc._base.files import json_plain
from mtnftc.control.approximators import FuzzyBasis, RBFNetwork, grid_centres
from mtnftc.control.backstepping import Controller as MTNController
from mtnftc.control.baselines import PIDController, PPCController
from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario
from mtnftc.scenario.reading import string_list
from mtnftc.studies.progress import ProgressLine

__all__ = [
    "CONTROLLERS",
    "Comparison",
    "cell",
    "check_folder",
    "compare",
    "figures",
    "healthy",
    "tuned_pid",
    "write_comparison",
]

# The built-in ppc's gains k_i = PPC_GAIN * PPC_RATIO**(i - 1): inner steps faster (its
# funnels: the defaults). Equal gains leave the loop stiff on the built-in systems (runs
# end at max_steps); this pair completes all three (docs/controllers.md).
PPC_GAIN, PPC_RATIO = 2.0, 4.0
# The built-in pid's search (mtnftc.tune on the healthy plant): bounds of kp, ki, kd.
PID_BOUNDS = {"kp": (0.1, 1000.0), "ki": (0.001, 1000.0), "kd": (0.001, 100.0)}
PID_TF = 0.01

logger = logging.getLogger("mtnftc.compare")


def _rbf(sc: Scenario) -> Scenario:
    return replace(sc, controller=replace(_mtn(sc), basis=RBFNetwork(_GRID, 1.5)))


def _fuzzy(sc: Scenario) -> Scenario:
    return replace(sc, controller=replace(_mtn(sc), basis=FuzzyBasis(_GRID, 1.5)))


_GRID = grid_centres(-6.0, 6.0, 9)


def _flag(name: str) -> Callable[[Scenario], Scenario]:
    return lambda sc: replace(sc, controller=replace(_mtn(sc), **{name: False}))


def _mtn(sc: Scenario) -> MTNController:
    if sc.controller.kind != MTNController.kind:
        raise ScenarioError(
            f"the scenario's controller is the {sc.controller.kind} baseline: the ablations "
            "and approximators change the paper's controller",
            key="controllers",
        )
    return sc.controller


def _ppc(sc: Scenario) -> Scenario:
    return replace(
        sc, controller=PPCController(k=tuple(PPC_GAIN * PPC_RATIO**i for i in range(sc.n)))
    )


def healthy(sc: Scenario) -> Scenario:
    """Return ``sc`` without its actuator faults and its external fault."""
    actuators = replace(sc.actuators, faults=())
    return replace(sc, actuators=actuators, plant=replace(sc.plant, external_fault=None))


def tuned_pid(sc: Scenario, *, seed: int = 1, maxiter: int = 25) -> PIDController:
    """Return the PID gains tuned on ``sc``'s healthy plant (:func:`healthy`).

    :func:`mtnftc.tune` (differential evolution over ``PID_BOUNDS``, log scale, seeded)
    minimises the rms tracking error with the funnel kept, ``tf = PID_TF``. Where no
    candidate keeps the funnel (a PID on the output of a chain of three or more
    integrator-like steps has no stabilising gains), the least violating one is returned,
    with a warning.
    """
    import tempfile

    from mtnftc.scenario.files import scenario_to_toml
    from mtnftc.studies.tune.study import tune

    base = replace(healthy(sc), controller=PIDController(kp=1.0, tf=PID_TF))
    with tempfile.TemporaryDirectory(prefix="mtnftc-pid-") as tmp:
        path = Path(tmp) / "healthy.toml"
        path.write_text(scenario_to_toml(base))
        spec = {
            "scenario": str(path),
            "objective": "rms_tracking_error",
            "direction": "minimize",
            "constraints": ["funnel_kept"],
            "seed": seed,
            "popsize": 8,
            "maxiter": maxiter,
            "axis": [
                {"path": f"controller.{k}", "bounds": list(b), "scale": "log"}
                for k, b in PID_BOUNDS.items()
            ],
        }
        result = tune(spec, Path(tmp) / "tune", progress=False)
    if result.status == "interrupted":
        raise KeyboardInterrupt  # half-tuned gains are no baseline: the Ctrl-C goes on
    gains = {k: float(result.best_values[f"controller.{k}"]) for k in PID_BOUNDS}
    if not result.feasible:
        warnings.warn(
            f"{sc.name}: no PID gains in the search keep the healthy plant's run in the funnel "
            f"to its end ({result.evaluations} candidates); the pid baseline is the least "
            "violating one",
            UserWarning,
            stacklevel=2,
        )
    return PIDController(**gains, tf=PID_TF)


def _pid(sc: Scenario) -> Scenario:
    return replace(sc, controller=tuned_pid(sc))


@dataclass(frozen=True)
class Controller:
    """A named change of a scenario's controller."""

    name: str
    description: str
    make: Callable[[Scenario], Scenario]


CONTROLLERS = {
    c.name: c
    for c in (
        Controller("mtn-ftc", "the scenario's controller as given (the paper's)", lambda s: s),
        Controller(
            "unaware", "fault_aware = false: healthy h', no locked sum", _flag("fault_aware")
        ),
        Controller(
            "no-vF", "without v_F (46) and its estimator (48)", _flag("external_fault_term")
        ),
        Controller(
            "no-lock", "without the locked actuators' sum in (45)", _flag("locked_compensation")
        ),
        Controller("rbf", "Gaussian RBF network, 9 centres on [-6, 6], w = 1.5", _rbf),
        Controller("fuzzy", "fuzzy basis functions, 9 centres on [-6, 6], w = 1.5", _fuzzy),
        Controller(
            "ppc",
            f"Bechlioulis-Rovithakis approximation-free PPC, k_i = {PPC_GAIN:g} x "
            f"{PPC_RATIO:g}^(i-1)",
            _ppc,
        ),
        Controller(
            "pid",
            "PID on the tracking error, gains tuned on the healthy plant (least rms error, "
            "funnel kept)",
            _pid,
        ),
    )
}
DEFAULT = tuple(CONTROLLERS)


def _custom(base: Scenario, label: str, overrides: Sequence[str]) -> Scenario:
    """Return ``base`` with ``overrides`` (``KEY=VALUE``, as ``--set``) applied.

    Setting ``controller.approximator`` drops ``controller.mtn`` and the other way round,
    so that a variant can change the approximator's kind with one override.
    """
    from mtnftc.scenario.files import apply_overrides, scenario_from_dict, scenario_to_dict

    data = scenario_to_dict(base)
    keys = [o.split("=", 1)[0].strip() for o in overrides]
    for mine, other in (("approximator", "mtn"), ("mtn", "approximator")):
        if any(k.startswith(f"controller.{mine}") for k in keys):
            data["controller"].pop(other, None)
    data = apply_overrides(data, overrides, f"--variant {label}")
    return scenario_from_dict(data, f"--variant {label}")


def _label_ok(label: str) -> bool:
    return bool(label) and all(ch.isalnum() or ch in "-_." for ch in label)


def controllers_of(
    base: Scenario, names: Sequence[str], variants: dict[str, Sequence[str]] | None
) -> dict[str, Scenario]:
    """Return label -> scenario for the named controllers and the custom variants.

    Raises
    ------
    ScenarioError
        For an unknown or repeated name, a bad label, or a variant that does not build.
    """
    if not isinstance(base, Scenario):
        got = type(base).__name__
        raise ScenarioError(f"expected a Scenario, got {got}", key="scenario", source="<api>")
    names = string_list(names, "controller names", "<api>", "controllers")
    if variants is not None and not isinstance(variants, dict):
        got = type(variants).__name__
        raise ScenarioError(
            f"expected a dict of label -> overrides, got {got}", key="variants", source="<api>"
        )
    variants = {
        label: string_list(o, "KEY=VALUE strings", "<api>", f"variants[{label!r}]")
        for label, o in (variants or {}).items()
    }
    out: dict[str, Scenario] = {}
    for name in names:
        if name not in CONTROLLERS:
            raise ScenarioError(
                f"unknown controller {name!r} (available: {', '.join(CONTROLLERS)})",
                key="controllers",
            )
        if name in out:
            raise ScenarioError(f"{name!r} is given twice", key="controllers")
        out[name] = CONTROLLERS[name].make(base)
    for label, overrides in variants.items():
        if not isinstance(label, str) or not _label_ok(label):
            raise ScenarioError(
                f"{label!r}: a label is letters, digits, '-', '_' and '.'", key="variant"
            )
        if label in out:
            raise ScenarioError(f"{label!r} is given twice", key="variant")
        out[label] = _custom(base, label, overrides)
    if not out:
        raise ScenarioError("no controllers to compare", key="controllers")
    return out


# -- the table ---------------------------------------------------------------------------


def windows(sc: Scenario) -> list[tuple[float, float]]:
    """Return the scenario's rms windows: from the settle time to ``t_final``, cut at each fault.

    They are the scenario's, not a run's: every controller's row has the same columns,
    whenever its run stopped (:func:`row_of` leaves a window it did not finish NaN).
    """
    from mtnftc.simulation.engines._packing import settle_time, windows_of

    start, end = settle_time(sc), float(sc.simulation.t_final)
    if start >= end:
        return []
    cuts = [t for t in windows_of(sc) if start < t < end]
    return list(itertools.pairwise([start, *cuts, end]))


def _rms(t: np.ndarray, g: np.ndarray, lo: float, hi: float, last: bool) -> float:
    inside = (t >= lo) & ((t <= hi) if last else (t < hi))
    return float(np.sqrt(np.mean(g[inside] ** 2))) if np.any(inside) else math.nan


def adaptive_parameters(sc: Scenario) -> int:
    """Return how many estimates the controller adapts (the paper's: betahat_1..n, betahat)."""
    return sc.controller.adapted_parameters()


def basis_terms(sc: Scenario) -> int:
    """Return the approximators' nodes summed over the n steps (step i has q_i inputs)."""
    return sc.controller.basis_terms()


def rhs_nanoseconds(sc: Scenario, count: int = 200_000, repeat: int = 5) -> float:
    """Return the compiled closed-loop right-hand side's cost, ns per evaluation (median)."""
    from mtnftc.simulation.engines import _kernels
    from mtnftc.simulation.engines._packing import pack, resolve_method
    from mtnftc.simulation.engines.closed_loop import ClosedLoop

    loaded = _kernels.load_model(sc)
    loop = ClosedLoop(sc)
    segments = loop.segments()
    p = pack(sc, *resolve_method(sc), loaded.model, segments, loop)
    s = len(segments) - 1
    rhs_loop = _kernels.driver().module.rhs_loop
    y, dy = loop.initial_state() + 0.01, np.empty((1, loop.dim))
    args = (0.5, y, p.fpar, p.gains, p.ipar, p.segs, p.act, s, p.mpar, loaded.address, dy)
    rhs_loop(10, *args)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        rhs_loop(count, *args)
        times.append(time.perf_counter() - start)
    return float(np.median(times)) / count * 1e9


def row_of(label: str, result, cost_ns: float, spans: Sequence | None = None) -> dict:
    """Return one controller's row of the table.

    ``spans`` are the rms windows (default: :func:`windows` of the run's scenario);
    :func:`compare` gives every row the base scenario's. A window the run did not reach
    to its end is NaN, and so is the min margin of a run that left the funnel (0 where it
    left, by definition): ``stopped at [s]`` says when it did.
    """
    sc, m = result.scenario, result.metrics
    t = np.asarray(result.t)
    completed = result.status == "completed"
    row = {
        "controller": label,
        "status": result.status,
        "stopped at [s]": math.nan if completed else float(result.t_end),
        "funnel kept": bool(m["funnel_kept"]),
        "min margin": (
            math.nan if result.status == "funnel_violated" else float(m["min_funnel_margin"])
        ),
    }
    spans = windows(sc) if spans is None else spans
    g = np.asarray(result["gamma"])
    for k, (lo, hi) in enumerate(spans):
        reached = completed or float(result.t_end) >= hi
        rms = _rms(t, g, lo, hi, k == len(spans) - 1) if reached else math.nan
        row[f"rms error [{lo:.4g}, {hi:.4g}) s"] = rms
    u = np.vstack([np.asarray(result[f"u{j}"]) for j in range(1, sc.p + 1)])
    duration = float(t[-1] - t[0]) if t.size > 1 else math.nan
    row["peak abs(u)"] = float(np.max(m["max_abs_input"]))
    row["control energy"] = float(m["control_energy"])
    row["TV(u) per s"] = float(np.sum(np.abs(np.diff(u, axis=1)))) / duration
    row["adaptive parameters"] = adaptive_parameters(sc)
    row["basis terms"] = basis_terms(sc)
    row["ns per evaluation"] = cost_ns
    return row


@dataclass
class Comparison:
    """The controllers' results and their table.

    Attributes
    ----------
    results
        Label -> :class:`~mtnftc.simulation.result.SimulationResult`.
    rows
        The table, one dict per controller (columns as in the module docstring).
    status
        ``"complete"``, or ``"interrupted"`` (Ctrl-C): ``results`` and ``rows`` then hold
        the controllers whose runs ended before it, the one it stopped is left out.
    """

    results: dict
    rows: list[dict]
    status: str = "complete"

    def to_pandas(self):
        """Return the table as a DataFrame indexed by controller; needs pandas."""
        from mtnftc.simulation._frames import _require

        pd = _require("pandas")
        return pd.DataFrame(self.rows).set_index("controller")

    def markdown(self) -> str:
        """Return the table as Markdown."""
        cols = list(self.rows[0])
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def json(self) -> str:
        """Return the table as standard JSON: a list of rows, NaN as null."""
        return json.dumps(json_plain(self.rows), indent=2, allow_nan=False)

    def csv(self) -> str:
        """Return the table as CSV."""
        buf = io.StringIO()
        cols = list(dict.fromkeys(c for r in self.rows for c in r))
        writer = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        return buf.getvalue()


def cell(value) -> str:
    """Return a table value for reading: 4 significant digits, ``-`` for NaN and none.

    ``table.md`` and the report page show these; ``table.csv`` and ``compare.json`` keep
    every digit.
    """
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.4g}"
    return "-" if value is None else str(value)


def compare(
    scenario: Scenario,
    controllers: Sequence[str] = DEFAULT,
    *,
    variants: dict[str, Sequence[str]] | None = None,
    engine: str = "auto",
    timing: bool = True,
    progress: bool | None = None,
) -> Comparison:
    """Run the scenario under each controller and tabulate what each achieves.

    Parameters
    ----------
    scenario
        The plant, faults, switching, reference and funnel every controller faces.
    controllers
        Names from :data:`CONTROLLERS`: ``mtn-ftc`` (the scenario's own), ``unaware``,
        ``no-vF``, ``no-lock``, ``rbf``, ``fuzzy``.
    variants
        More controllers of the user's own: label -> overrides (``KEY=VALUE``, the
        grammar of ``mtnftc run --set``), e.g. ``{"wide-rbf":
        ['controller.approximator={kind="rbf", centres={low=-8, high=8, num=11}}']}``.
    engine
        As :func:`mtnftc.simulate`.
    timing
        Measure each controller's compiled cost per evaluation (a few tenths of a second
        each); ``False`` leaves the column NaN.
    progress
        Draw a live line on stderr (default: when stderr is a terminal); otherwise the
        ``mtnftc.compare`` logger has a record per controller and at least one every
        10 s (:class:`~mtnftc.studies.progress.ProgressLine`).

    Returns
    -------
    Comparison
        After a Ctrl-C during a controller's run, ``status`` is ``"interrupted"`` and
        it holds the controllers run before it.

    Raises
    ------
    ScenarioError
        For an unknown controller, a variant that does not build, or an argument of the
        wrong kind (a string where a list is expected, a scenario that is not a
        :class:`Scenario`). A run that fails numerically is a row with its status.
    KeyboardInterrupt
        For a Ctrl-C while the controllers are built (the pid baseline's gains are
        tuned then): nothing has run.
    """
    from mtnftc.simulation.simulate import simulate

    with ProgressLine("mtnftc.compare", "compare", progress) as line:
        if "pid" in controllers:
            line.update("tuning the pid baseline's gains on the healthy plant")
        scenarios = controllers_of(scenario, controllers, variants)
        spans = windows(scenario)
        results, rows = {}, []
        try:
            for k, (label, sc) in enumerate(scenarios.items(), start=1):
                line.update(f"running {label} ({k} of {len(scenarios)})")
                result = simulate(sc, engine=engine)
                if result.status == "interrupted":  # the reference engine's Ctrl-C
                    raise KeyboardInterrupt
                cost = math.nan
                if timing and result.engine.startswith("compiled"):
                    cost = rhs_nanoseconds(sc)
                results[label] = result
                rows.append(row_of(label, result, cost, spans))
        except KeyboardInterrupt:
            return Comparison(results, rows, "interrupted")
        line.update(f"{len(rows)} controllers ran")
    return Comparison(results, rows)


# -- the figures and the folder ------------------------------------------------------------


# One look per controller: a colour and a dash pattern, and a width that falls with the
# drawing order, so that a curve drawn later over an identical one leaves it visible.
# The palette leaves out C5, the external fault's line colour.
COLOURS = tuple(f"C{k}" for k in (0, 1, 2, 3, 4, 6, 8, 9, 7))
DASHES = ("-", (0, (5, 2)), (0, (1, 1.5)), (0, (6, 2, 1, 2)))
WIDEST, NARROWEST = 2.6, 0.8


def line_style(k: int, count: int) -> dict:
    """Return the Matplotlib line style of controller ``k`` (from 0) of ``count``."""
    step = (WIDEST - NARROWEST) / max(count - 1, 1)
    return {
        "color": COLOURS[k % len(COLOURS)],
        "ls": DASHES[k % len(DASHES)],
        "lw": WIDEST - step * k,
        "zorder": 2 + k,
    }


def _fault_lines(ax, sc: Scenario) -> list:
    """Draw the scenario's fault times as the run figures do; return their legend handles."""
    from matplotlib.lines import Line2D

    from mtnftc.simulation.plotting import ACTUATOR_FAULT_STYLE, EXTERNAL_FAULT_STYLE

    t_final = sc.simulation.t_final
    act = sorted({t for t in sc.actuators.times if t < t_final})
    ext = sc.plant.external_fault
    events = []
    if act:
        times = ", ".join(f"{t:g}" for t in act)
        events.append((act, ACTUATOR_FAULT_STYLE, f"actuator fault (t = {times} s)"))
    if ext is not None and ext.time < t_final:
        events.append(([ext.time], EXTERNAL_FAULT_STYLE, f"external fault (t = {ext.time:g} s)"))
    handles = []
    for times, style, label in events:
        for t in times:
            ax.axvline(t, alpha=0.85, zorder=1, **style)
        handles.append(Line2D([], [], label=label, **style))
    return handles


def _figure(comparison: Comparison, draw, ylabels: Sequence[str], size=(8.0, 3.4)):
    """Return a figure of one panel per label, each controller drawn by ``draw(ax, i, r, style)``.

    Every panel gets the fault lines; the legend (controllers, then the faults) sits
    beside the first.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = len(ylabels)
    fig = Figure(figsize=(size[0], size[1] + 1.9 * (rows - 1)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    first = next(iter(comparison.results.values()))
    count = len(comparison.results)
    for i, (ax, ylabel) in enumerate(zip(axes, ylabels, strict=True)):
        for k, (label, r) in enumerate(comparison.results.items()):
            note = "" if r.status == "completed" else f" ({r.status} at {r.t_end:.3g} s)"
            draw(ax, i, r, {**line_style(k, count), "label": label + note})
        faults = _fault_lines(ax, first.scenario)
        ax.set_xlim(0.0, first.scenario.simulation.t_final)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    axes[0].set_title(f"{first.scenario.name}: {count} controllers")
    axes[0].legend(
        handles=[*axes[0].get_legend_handles_labels()[0], *faults],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize="small",
    )
    return fig, axes, first


def _limits(ax, series: list[np.ndarray]) -> None:
    """Keep the y axis on the completed runs' range (a diverged run would flatten it)."""
    finite = [s[np.isfinite(s)] for s in series if s.size]
    finite = [s for s in finite if s.size]
    if finite:
        lo, hi = min(s.min() for s in finite), max(s.max() for s in finite)
        pad = 0.08 * (hi - lo) if hi > lo else 1.0
        ax.set_ylim(lo - pad, hi + pad)


def figures(comparison: Comparison) -> dict:
    """Return the overlaid figures: ``tracking``, ``funnel`` and ``inputs`` (a panel per actuator).

    Each controller has its colour, dash pattern and width (:func:`line_style`); the
    scenario's fault times are drawn as the run figures draw them.
    """
    from mtnftc.simulation.engines._packing import settle_time

    done = [r for r in comparison.results.values() if r.status == "completed"]

    def tracking(ax, _, r, style):
        ax.plot(r.t, r["y"], **style)

    from mtnftc.simulation.plotting import command_label, output_unit

    unit = output_unit(next(iter(comparison.results.values())).scenario.plant)
    fig_t, axes, first = _figure(comparison, tracking, [f"output y{unit}"])
    axes[0].plot(first.t, first["y_d"], color="black", ls="--", lw=1.0, label="reference $y_d$")
    handles = axes[0].get_legend().legend_handles
    axes[0].legend(
        handles=[axes[0].lines[-1], *handles],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize="small",
    )
    _limits(axes[0], [np.asarray(r["y"]) for r in done] + [np.asarray(first["y_d"])])

    def funnel(ax, _, r, style):
        ax.plot(r.t, r["gamma"], **style)

    fig_f, axes, first = _figure(comparison, funnel, [f"tracking error gamma{unit}"])
    axes[0].fill_between(
        first.t, first["funnel_lower"], first["funnel_upper"], color="0.85", zorder=0
    )
    band = first.t >= settle_time(first.scenario)
    if np.any(band):  # zoom on the steady funnel, as the single-run funnel figure does
        hi = 1.6 * float(np.max(first["funnel_upper"][band]))
        lo = 1.6 * float(np.min(first["funnel_lower"][band]))
        axes[0].set_ylim(lo, hi)

    def inputs(ax, j, r, style):
        ax.plot(r.t, r[f"u{j + 1}"], **style)

    p = first.scenario.p
    labels = [command_label(first.scenario.plant, j) for j in range(1, p + 1)]
    fig_u, axes, _ = _figure(comparison, inputs, labels)
    for j, ax in enumerate(axes, start=1):
        _limits(ax, [np.asarray(r[f"u{j}"]) for r in done])
    return {"tracking": fig_t, "funnel": fig_f, "inputs": fig_u}


FOLDER_FILES = ("table.md", "table.csv", "compare.json", "report.html")


def _is_comparison_file(folder: Path, name: str) -> bool:
    """Return whether ``folder/name`` is a regular file of the kind a comparison writes."""
    named = (
        name in FOLDER_FILES
        or name in {f"{n}.png" for n in ("tracking", "funnel", "inputs")}
        or (name.startswith("scenario-") and name.endswith(".toml"))
    )
    return named and (folder / name).is_file()


def check_folder(folder: str | Path, force: bool = False) -> Path:
    """Check that a comparison may be written to ``folder`` (nothing is created).

    A non-empty folder is refused unless ``force`` is given and it holds an earlier
    comparison (its ``compare.json``) and nothing else (the files a comparison writes,
    and ``report.html``), which is then replaced as a whole.

    Raises
    ------
    OutputFolderError
        If ``folder`` is a file, or a non-empty folder that may not be replaced.
    """
    from mtnftc.output import OutputFolderError, check_output_folder, refuse_foreign

    path = Path(folder)
    if path.is_dir() and any(path.iterdir()):
        if not force:
            raise OutputFolderError(
                f"{path}: output folder exists and is not empty (use --force to overwrite)"
            )
        if not (path / "compare.json").is_file():
            raise OutputFolderError(
                f"{path}: --force replaces an earlier comparison, and this folder holds none "
                "(no compare.json): choose another folder"
            )
        foreign = [p.name for p in path.iterdir() if not _is_comparison_file(path, p.name)]
        refuse_foreign(path, foreign, "comparison", "a comparison's")
        return path
    return check_output_folder(path)


def write_comparison(
    comparison: Comparison, folder: str | Path, info: dict, *, force: bool = False
) -> Path:
    """Write the comparison folder (see the module docstring) as a whole.

    The folder is checked as :func:`check_folder` does (``force`` replaces an earlier
    comparison), before anything is drawn and again just before it is moved into
    place, so that nothing that appeared there meanwhile is lost.

    Raises
    ------
    OutputFolderError
        If the folder may not take the comparison (nothing is written).
    """
    from mtnftc.output import _staged_folder, check_again, figure_bytes
    from mtnftc.scenario.files import scenario_to_toml

    path = Path(folder)
    check_folder(path, force)
    figs = figures(comparison)
    summary = {**info, "status": comparison.status, "rows": comparison.rows}
    again = check_again(lambda: check_folder(path, force), "the comparison")
    with _staged_folder(path, again) as write:
        write("table.md", comparison.markdown().encode())
        write("table.csv", comparison.csv().encode())
        for name, fig in figs.items():
            write(f"{name}.png", figure_bytes(fig))
        for label, r in comparison.results.items():
            write(f"scenario-{label}.toml", scenario_to_toml(r.scenario).encode())
        text = json.dumps(json_plain(summary), indent=2, allow_nan=False)
        write("compare.json", (text + "\n").encode())
    return path
