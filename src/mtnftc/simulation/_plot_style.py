"""Figure styles: ``screen`` (the default) and ``paper`` (single-column, print font sizes).

A style is data: figure sizes, Matplotlib rc settings applied while a figure is drawn and
saved, and whether titles and legends go inside the axes. The ``paper`` style also names
the files after the paper's figure numbers (Example 1: Figs. 2-7, Example 2: Figs. 8-13).

Signals are drawn in the colours of :data:`SIGNAL_COLOURS` (Matplotlib's ``tab10``, set as
the colour cycle of both styles, so that ``"C0"``..``"C9"`` name them) and black (the
reference); the event lines (switching instants, fault times, a run's end) in those of
:data:`EVENT_COLOURS`, which no signal uses: each is at least
:data:`EVENT_COLOUR_DISTANCE` (CIELAB) from every signal colour.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

__all__ = [
    "EVENT_COLOURS",
    "PAPER_FIGURE_NUMBERS",
    "SIGNAL_COLOURS",
    "STYLES",
    "FigureStyle",
    "figure_stem",
    "get_style",
]

# The signals' colours, in cycle order: "C0" is the first (Matplotlib's tab10).
SIGNAL_COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
REFERENCE_COLOUR = "#000000"  # y_d
# The event lines' colours: none is a signal's (burlywood, navy, dark violet, magenta).
EVENT_COLOURS = {
    "switching": "#deb887",
    "actuator_fault": "#000080",
    "external_fault": "#9400d3",
    "stop": "#ff00ff",
}
EVENT_COLOUR_DISTANCE = 30.0  # the smallest CIELAB distance of an event to a signal colour


@dataclass(frozen=True)
class FigureStyle:
    """How figures look: sizes in inches, rc settings, where legends go."""

    name: str
    single_size: tuple[float, float]
    overview_size: tuple[float, float]
    rc: dict[str, object] = field(default_factory=dict)
    legend_outside: bool = True
    titles: bool = True

    @contextmanager
    def context(self) -> Iterator[None]:
        """Apply the rc settings while drawing (and saving) a figure."""
        import matplotlib
        from cycler import cycler

        rc = {"axes.prop_cycle": cycler(color=list(SIGNAL_COLOURS)), **self.rc}
        with matplotlib.rc_context(rc):
            yield


# IEEE/Elsevier single column: 3.5 in wide; 8 pt text, 7 pt ticks, 6 pt legends.
PAPER_RC = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 6,
    "lines.linewidth": 1.0,
    "axes.linewidth": 0.6,
    "savefig.dpi": 300,
}

STYLES = {
    "screen": FigureStyle("screen", (8.0, 4.5), (13.0, 11.0), {"legend.fontsize": 8}),
    "paper": FigureStyle(
        "paper", (3.5, 2.4), (7.16, 6.5), PAPER_RC, legend_outside=False, titles=False
    ),
}

# The paper's figure numbers: each example shows the same six figures in this order.
PAPER_FIGURE_NUMBERS = {"paper-example-1": 2, "paper-example-2": 8}
NUMBERED = ("tracking", "funnel", "inputs", "v_F", "states", "switching")


def get_style(style: str | FigureStyle) -> FigureStyle:
    """Return the style named ``style`` (one of :data:`STYLES`), or ``style`` itself."""
    if isinstance(style, FigureStyle):
        return style
    try:
        return STYLES[style]
    except KeyError:
        raise ValueError(f"style must be one of {', '.join(STYLES)}, got {style!r}") from None


def figure_stem(scenario: str, name: str, style: str = "screen") -> str:
    """Return the file name (without suffix) of figure ``name``.

    In the ``paper`` style a figure of one of the paper's examples is prefixed by its
    number in the paper (``fig2-tracking`` ... ``fig13-switching``); else ``name``.
    """
    first = PAPER_FIGURE_NUMBERS.get(scenario)
    if style != "paper" or first is None or name not in NUMBERED:
        return name
    return f"fig{first + NUMBERED.index(name)}-{name}"
