"""Measure the MTN settings the paper leaves open, on both paper examples.

For each example, each MTN input choice (``controller.mtn.inputs``), each basis
(pure powers, full multinomial) and order 1-3, run the reference engine over the
full horizon and print one Markdown table row: status, smallest funnel margin,
steady-state tracking error, peak actuator command, control energy, peak
adaptive estimate, steps and wall time.

Usage::

    python benchmarks/mtn_choices.py [--out docs/mtn-choices.md]
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import mtnftc
from mtnftc.control.backstepping import INPUTS

HEADER = (
    "| example | inputs | basis | m | status | min margin | rms error | max error "
    "| max abs u | energy | max betahat | steps | wall s |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def row(example: str, inputs: str, basis: str, order: int) -> str:
    overrides = [
        f'controller.mtn.inputs="{inputs}"',
        f'controller.mtn.basis="{basis}"',
        f"controller.mtn.order={order}",
    ]
    sc = mtnftc.load_scenario(example, overrides)
    start = time.perf_counter()
    res = mtnftc.simulate(sc, engine="reference")
    wall = time.perf_counter() - start
    m = res.metrics
    return (
        f"| {example[-1]} | {inputs} | {basis} | {order} | {res.status} "
        f"| {m['min_funnel_margin']:.3f} | {m['rms_tracking_error']:.2e} "
        f"| {m['max_abs_tracking_error']:.2e} | {max(m['max_abs_input']):.3g} "
        f"| {m['control_energy']:.3g} | {m['max_betahat']:.3g} | {m['n_steps']} | {wall:.1f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    parser.add_argument("--orders", default="1,2,3", help="comma-separated MTN orders")
    args = parser.parse_args()
    orders = [int(x) for x in args.orders.split(",")]
    lines = [HEADER]
    print(HEADER, flush=True)
    for example, inputs, basis, order in itertools.product(
        ("paper-example-1", "paper-example-2"), INPUTS, ("pure", "full"), orders
    ):
        line = row(example, inputs, basis, order)
        print(line, flush=True)
        lines.append(line)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
