"""``mtnftc explore``: a local web page with sliders that re-simulates a scenario live.

The page (a Bokeh server on 127.0.0.1 only) has one slider per number of the
scenario worth turning (:func:`knobs`), named by the key paths a sweep uses:

- the controller's gains: every number of ``[controller]`` (each entry of a list, such
  as ``controller.mu[0]``), initial values (``betahat0``, ``betahat_F0``: keys ending in
  ``0``) and switches excepted;
- each actuator fault's time (``actuators.faults[i].time``, 0..t_final, or to the fault's
  time if it comes later) and, for a loss
  of effectiveness, its severity ``w`` (0.05..1); the external fault's time;
- the switching dwell (``switching.dwell``, or ``min_dwell`` and ``max_dwell`` of random
  switching).

A gain's slider runs from 0 to four times the scenario's value (0..1 for a value of 0),
a dwell's from a tenth of it to four times it; every slider starts at the scenario's
value. These ranges are mtnftc's choice, not the paper's: a value the scenario's checks
refuse (``q_m`` above an ``h``, a dwell below the minimum) is reported, not run.

Every change re-simulates with the compiled engine (its driver compiled once and
cached; a run of Example 1 takes milliseconds) and redraws the output, the funnel, the
inputs, the switching signal and the claims panel. Changes that arrive while a run is
going on are folded into the next one. A value that cannot be run never stops the
server: the claims panel says what failed, and the figures keep the last run.
"""

from __future__ import annotations

import html
import math
import signal
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mtnftc.errors import ScenarioError, SimulationError
from mtnftc.simulation.interactive import (
    figure_labels,
    require_bokeh,
    result_data,
    run_figures,
)

if TYPE_CHECKING:
    from mtnftc.scenario.core import Scenario
    from mtnftc.simulation.result import SimulationResult

__all__ = ["STEPS", "ExploreServer", "Explorer", "Knob", "knobs"]

STEPS = 200  # slider positions from start to end
PANELS = ("tracking", "funnel", "inputs", "switching")
LOSS_OF_EFFECTIVENESS = (0.05, 1.0)  # the range of a loss-of-effectiveness fault's w
CSS = (
    "<style>.mtnftc-claims table{border-collapse:collapse;font-size:0.9rem}"
    ".mtnftc-claims td,.mtnftc-claims th{border:1px solid #d0d4da;padding:2px 6px;"
    "text-align:left;vertical-align:top}.mtnftc-claims .held{color:#2f7d32;font-weight:600}"
    ".mtnftc-claims .FAILED,.mtnftc-claims .failed{color:#b3261e;font-weight:600}</style>"
)


@dataclass(frozen=True)
class Knob:
    """One slider: the key path it sets, the scenario's value and the slider's range."""

    path: str
    value: float
    start: float
    end: float

    @property
    def step(self) -> float:
        """The slider's step: :data:`STEPS` positions from start to end."""
        return (self.end - self.start) / STEPS


def _gain(path: str, value: float) -> Knob:
    if value == 0:
        return Knob(path, 0.0, 0.0, 1.0)
    ends = sorted((0.0, 4.0 * value))
    return Knob(path, value, ends[0], ends[1])


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def knobs(scenario: Scenario) -> list[Knob]:
    """Return the sliders of ``scenario`` (see the module's text), in the page's order."""
    from mtnftc.scenario.text import scenario_to_dict

    data = scenario_to_dict(scenario)
    out: list[Knob] = []
    for key, value in data.get("controller", {}).items():
        if key.endswith("0"):
            continue  # an initial value, not a gain
        if _number(value):
            out.append(_gain(f"controller.{key}", float(value)))
        elif isinstance(value, list) and value and all(_number(v) for v in value):
            out += [_gain(f"controller.{key}[{i}]", float(v)) for i, v in enumerate(value)]
    t_final = float(scenario.simulation.t_final)
    for i, fault in enumerate(data.get("actuators", {}).get("faults", [])):
        if _number(fault.get("time")):
            time = float(fault["time"])
            out.append(Knob(f"actuators.faults[{i}].time", time, 0.0, max(t_final, time)))
        if fault.get("kind") == "loss_of_effectiveness" and _number(fault.get("w")):
            out.append(Knob(f"actuators.faults[{i}].w", float(fault["w"]), *LOSS_OF_EFFECTIVENESS))
    ext = data.get("plant", {}).get("external_fault")
    if isinstance(ext, dict) and _number(ext.get("time")):
        time = float(ext["time"])
        out.append(Knob("plant.external_fault.time", time, 0.0, max(t_final, time)))
    switching = data.get("switching", {})
    for key in ("dwell", "min_dwell", "max_dwell"):
        value = switching.get(key)
        if _number(value) and value > 0:
            out.append(Knob(f"switching.{key}", float(value), value / 10.0, 4.0 * value))
    return out


def _no_run(sc: Scenario) -> tuple[dict, dict]:
    """Return empty panels and events (the scenario's own values could not be run)."""
    from collections import defaultdict

    import numpy as np

    from mtnftc.simulation.interactive import event_data, panel_data

    empty = defaultdict(lambda: np.empty(0))
    return panel_data(empty, sc.n, sc.p), event_data(np.empty(0), np.empty(0))


def _variant(base: Scenario, values: Mapping[str, float]) -> Scenario:
    """Return ``base`` with each key path at its value; raise ScenarioError if refused."""
    from mtnftc.simulation.batch import _Variants

    variant = _Variants(base, {k: [v] for k, v in values.items()}, {}).build(0, 1)[0]
    if isinstance(variant, ScenarioError):
        raise variant
    return variant


class Explorer:
    """One page of the explorer: its sliders, figures and claims panel, and its runs.

    Parameters
    ----------
    base
        The scenario the sliders start from.
    engine
        The engine of every run (``compiled``: milliseconds a run).
    doc
        The Bokeh document of a browser's session (None: changes run at once, as in a
        test).
    """

    def __init__(self, base: Scenario, *, engine: str = "compiled", doc=None):
        require_bokeh()
        from bokeh.layouts import column, row
        from bokeh.models import Button, Div, Slider

        self.base, self.engine, self.doc = base, engine, doc
        self.knobs = knobs(base)
        self.sliders = {
            k.path: Slider(
                title=k.path,
                start=k.start,
                end=k.end,
                value=k.value,
                step=k.step,
                name=f"knob-{k.path}",
                format="0[.]0000",
                sizing_mode="stretch_width",
            )
            for k in self.knobs
        }
        self.runs = 0
        self._pending = False
        self.result = self._simulate(base)
        panels, events = result_data(self.result) if self.result else _no_run(base)
        pl = base.plant
        labels = figure_labels(pl.names, pl.units, pl.input_names, pl.input_units, pl.mode_names)
        self.grid = run_figures(
            panels,
            events,
            t_final=base.simulation.t_final,
            names=PANELS,
            scroll_zoom=True,
            labels=labels,
        )
        self.sources = {name: self.grid.select_one({"name": f"mtnftc-{name}"}) for name in PANELS}
        self.events = self.grid.select_one({"name": "mtnftc-events"})
        self.claims = Div(
            text=self._claims_html(self.result, None), name="claims", sizing_mode="stretch_width"
        )
        reset = Button(label="back to the scenario's values", name="reset")
        reset.on_click(self.reset)
        for slider in self.sliders.values():
            slider.on_change("value", self._changed)
        title = Div(
            text=f"<h2>{html.escape(base.name)}: explore</h2>"
            f"<p>{len(self.sliders)} sliders; every change simulates again "
            f"({html.escape(engine)} engine)</p>"
        )
        controls = column(title, *self.sliders.values(), reset, width=340)
        self.layout = row(
            controls,
            column(self.grid, self.claims, sizing_mode="stretch_width"),
            sizing_mode="stretch_width",
        )

    # -- runs ----------------------------------------------------------------------------

    def values(self) -> dict[str, float]:
        """Return the sliders' values by key path."""
        return {path: float(s.value) for path, s in self.sliders.items()}

    def _changed(self, attr, old, new) -> None:
        if self.doc is None:
            self.update()
        elif not self._pending:  # fold the changes that arrive meanwhile into one run
            self._pending = True
            self.doc.add_next_tick_callback(self.update)

    def reset(self, event=None) -> None:
        """Put every slider back at the scenario's value."""
        for knob in self.knobs:
            self.sliders[knob.path].value = knob.value

    def _simulate(self, sc: Scenario) -> SimulationResult | None:
        from mtnftc.simulation.simulate import simulate

        self.error = None
        try:
            result = simulate(sc, engine=self.engine)
            result.claims()  # the checks too: a failure here is the run's
        except (ScenarioError, SimulationError, ArithmeticError, ValueError) as exc:
            self.error = str(exc)
            return None
        except Exception as exc:  # never the server's end: the panel says what failed
            self.error = f"{type(exc).__name__}: {exc}"
            return None
        self.runs += 1
        return result

    def update(self) -> None:
        """Simulate with the sliders' values; redraw, or say in the claims panel what failed."""
        self._pending = False
        try:
            sc = _variant(self.base, self.values())
        except ScenarioError as exc:
            self.error = str(exc)
            self.claims.text = self._claims_html(None, self.error)
            return
        result = self._simulate(sc)
        if result is None:
            self.claims.text = self._claims_html(None, self.error)
            return
        self.result = result
        panels, events = result_data(result)
        for name, source in self.sources.items():
            source.data = dict(panels[name])
        self.events.data = dict(events)
        self.claims.text = self._claims_html(result, None)

    # -- the claims panel ----------------------------------------------------------------

    def _claims_html(self, result: SimulationResult | None, error: str | None) -> str:
        e = html.escape
        if result is None:
            reason = error or self.error or "no run"
            return (
                f'{CSS}<div class="mtnftc-claims"><p class="failed">not simulated: '
                f"{e(reason)}</p><p>the figures show the last run that could be made</p></div>"
            )
        m = result.metrics
        rows = "".join(
            f'<tr><td class="{"held" if held else "FAILED"}">{"held" if held else "FAILED"}'
            f"</td><td>{e(claim)}</td><td>{e(detail)}</td></tr>"
            for claim, held, detail in result.claims()
        )
        return (
            f'{CSS}<div class="mtnftc-claims"><p><b>{e(result.status)}</b> '
            f"(t = {result.t_end:g} of {m['t_final']:g} s): {e(result.message)}; "
            f"min funnel margin {m['min_funnel_margin']:.4g}, rms |gamma| "
            f"{m['rms_tracking_error']:.4g}, control energy {m['control_energy']:.4g}; "
            f"run {self.runs}</p><table><tr><th>result</th><th>claim</th><th>detail</th>"
            f"</tr>{rows}</table></div>"
        )


class ExploreServer:
    """The explorer's Bokeh server, bound to 127.0.0.1 only.

    Parameters
    ----------
    scenario
        The scenario the sliders start from.
    port
        The TCP port; 0 picks a free one (:attr:`port` says which).
    engine
        The engine of every run.

    Raises
    ------
    OSError
        If the port cannot be bound (in use, not allowed).
    """

    ADDRESS = "127.0.0.1"

    def __init__(self, scenario: Scenario, *, port: int = 0, engine: str = "compiled"):
        require_bokeh()
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import BaseServer
        from bokeh.server.tornado import BokehTornado
        from bokeh.server.util import bind_sockets
        from tornado.httpserver import HTTPServer
        from tornado.ioloop import IOLoop

        self.scenario, self.engine = scenario, engine
        sockets, self.port = bind_sockets(self.ADDRESS, port)
        origins = [f"{self.ADDRESS}:{self.port}", f"localhost:{self.port}"]
        app = Application(FunctionHandler(self._document))
        tornado = BokehTornado({"/": app}, extra_websocket_origins=origins)
        http = HTTPServer(tornado)
        http.add_sockets(sockets)
        self._sockets = sockets
        self._server = BaseServer(IOLoop.current(), tornado, http)

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.ADDRESS}:{self.port}/"

    def _document(self, doc) -> None:
        explorer = Explorer(self.scenario, engine=self.engine, doc=doc)
        doc.title = f"{self.scenario.name} - mtnftc explore"
        doc.add_root(explorer.layout)

    def serve(self, ready: Callable[[str], None] | None = None) -> None:
        """Serve until Ctrl-C (or :meth:`stop`); call ``ready(url)`` once listening.

        A Ctrl-C (SIGINT) stops the server and returns (the connections are closed),
        even where the shell started the process with SIGINT ignored (a background job
        of a script): the server is meant to be stopped so.
        """
        self._server.start()
        try:
            previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        except ValueError:  # not the main thread: the caller stops the server
            previous = None
        try:
            if ready is not None:
                ready(self.url)
            self._server.io_loop.start()
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
            if previous is not None:
                signal.signal(signal.SIGINT, previous)

    def stop(self) -> None:
        """Stop serving (once; later calls do nothing)."""
        if not getattr(self, "_stopped", False):
            self._stopped = True
            self._server.stop(wait=False)
            loop = self._server.io_loop
            if getattr(loop, "asyncio_loop", None) is None or loop.asyncio_loop.is_running():
                loop.stop()  # a loop not running is left alone (its next run is not cut short)

    @property
    def addresses(self) -> list[str]:
        """The addresses the server listens on (127.0.0.1 only)."""
        return sorted({s.getsockname()[0] for s in self._sockets})
