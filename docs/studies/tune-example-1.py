"""Before and after `mtnftc tune docs/studies/tune-example-1.toml`: the table and figures.

Run from the repository root, after the tune (docs/tuning.md):

    python docs/studies/tune-example-1.py runs/tune-example-1

It simulates the paper's gains and the tuned scenario (TUNE_DIR/best.toml, copied to
docs/studies/tune-example-1-best.toml), prints the Markdown table of docs/tuning.md and
writes docs/figures/tune-example-1/{before-after,convergence}.png.

The oscillation measures are taken over the last 20 s (30-50 s, after both faults):
the total variation of u1 per second, and the largest amplitude of the spectrum of x3
(its mean removed, a one-sided amplitude spectrum of the 0.01 s output grid) between
1 and 4 Hz, where the paper's gains put their limit cycle.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

import mtnftc

ROOT = Path(__file__).resolve().parents[2]
FIGURES = ROOT / "docs" / "figures" / "tune-example-1"
BEST = ROOT / "docs" / "studies" / "tune-example-1-best.toml"
T_TAIL = 30.0
BAND = (1.0, 4.0)


def oscillation(result) -> dict:
    """Return the total variation of u1 per second and the x3 spectral peak in BAND."""
    t = result.t
    tail = t >= T_TAIL
    u1 = result["u1"][tail]
    span = t[tail][-1] - t[tail][0]
    x3 = result["x3"][tail] - result["x3"][tail].mean()
    dt = float(np.median(np.diff(t[tail])))
    freq = np.fft.rfftfreq(x3.size, dt)
    amp = 2.0 * np.abs(np.fft.rfft(x3)) / x3.size
    band = (freq >= BAND[0]) & (freq <= BAND[1])
    k = int(np.argmax(np.where(band, amp, -1.0)))
    return {"tv_u1": float(np.abs(np.diff(u1)).sum() / span), "peak": amp[k], "f": freq[k]}


def row(name: str, result) -> str:
    """Return one Markdown table row of ``result``'s metrics and oscillation measures."""
    m = result.metrics
    o = oscillation(result)
    return (
        f"| {name} | {m['control_energy']:.4g} | {m['min_funnel_margin']:.3f} | "
        f"{m['rms_tracking_error']:.4f} | {max(m['max_abs_input']):.1f} | "
        f"{o['tv_u1']:.3g} | {o['peak']:.3g} at {o['f']:.2f} Hz |"
    )


def figure(before, after, path: Path) -> None:
    """Draw y, u and a 2 s window of x3 for both runs, side by side."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 2)
    for col, (label, r) in enumerate((("paper gains", before), ("tuned gains", after))):
        top, mid, low = axes[:, col]
        top.sharex(mid)
        top.plot(r.t, r["y_d"], color="black", lw=1.0, label="y_d")
        top.plot(r.t, r["y"], color="tab:blue", lw=0.8, label="y")
        top.set_title(f"Example 1, {label}")
        top.legend(loc="upper right", fontsize="small")
        assert np.array_equal(r["u1"], r["u2"])  # Example 1 commands both actuators alike
        mid.plot(r.t, r["u1"], lw=0.6, label="u1 = u2")
        mid.set_ylim(-70, 70)
        mid.legend(loc="upper right", fontsize="small")
        mid.set_xlabel("t [s]")
        zoom = (r.t >= 40.0) & (r.t <= 42.0)
        low.plot(r.t[zoom], r["x3"][zoom], color="tab:red", lw=0.8)
        low.set_xlabel("t [s]")
    axes[0, 0].set_ylabel("output")
    axes[1, 0].set_ylabel("command u")
    axes[2, 0].set_ylabel("x3 (40-42 s)")
    for ax in axes[2]:
        ax.set_ylim(-2.6, 2.6)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(folder: Path) -> None:
    """Copy the tune's best.toml and convergence figure, print the table, draw the figure."""
    shutil.copyfile(folder / "best.toml", BEST)
    FIGURES.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(folder / "convergence.png", FIGURES / "convergence.png")
    before = mtnftc.simulate(mtnftc.load_scenario("paper-example-1"))
    after = mtnftc.simulate(mtnftc.load_scenario(BEST))
    print(
        "| gains | control energy | min margin | rms error | peak abs u | "
        "TV of u1 [1/s] | x3 spectral peak, 1-4 Hz |"
    )
    print("|---|---|---|---|---|---|---|")
    print(row("paper: mu = [15, 8, 5]", before))
    mu = ", ".join(f"{v:.3g}" for v in after.scenario.controller.mu)
    print(row(f"tuned: mu = [{mu}]", after))
    figure(before, after, FIGURES / "before-after.png")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/tune-example-1"))
