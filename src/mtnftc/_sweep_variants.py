"""The variants of a sweep plan: their ids, seeds and swept values, for any range of ids.

Variant ``v`` is repetition ``v % monte_carlo`` of point ``v // monte_carlo``. Its
seed sequence is ``numpy.random.SeedSequence(seed, spawn_key=(v,))``, the ``v``-th
child of ``SeedSequence(seed).spawn(...)``: a variant's seed and draws depend on the
master seed and on ``v`` only, never on chunks, workers or the order they ran in.

* ``product``: point ``k`` is the ``k``-th of the full product of the grid axes, the
  first axis varying slowest (as :func:`itertools.product`);
* ``zip``: the ``k``-th value of every grid axis;
* ``lhs``, ``sobol``: the ``k``-th of ``samples`` points drawn jointly over all axes
  by :class:`scipy.stats.qmc.LatinHypercube` or :class:`scipy.stats.qmc.Sobol`
  (scrambled), seeded with ``numpy.random.default_rng(seed)``.

The random axes of ``product`` and ``zip`` are drawn for each variant, in the spec's
order, from ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(v,)))``; the
variant's own seed (the ``seed`` column, and ``switching.seed`` where the scenario
switches randomly) is the first 64-bit word of that sequence's state, shifted right
by one to fit a signed 64-bit column.
"""

from __future__ import annotations

import threading
import warnings
from collections import OrderedDict

import numpy as np

from ._sweep_spec import SweepPlan

__all__ = ["variant_seed", "variants"]

_SAMPLES: OrderedDict = OrderedDict()  # plan digest -> its qmc points in [0, 1)^d
_LOCK = threading.Lock()


def variant_seed(master: int, v: int) -> int:
    """Return the seed of variant ``v`` (see the module docstring)."""
    state = np.random.SeedSequence(master, spawn_key=(v,)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def _unit_points(plan: SweepPlan) -> np.ndarray:
    with _LOCK:
        if plan.digest in _SAMPLES:
            return _SAMPLES[plan.digest]
    from scipy.stats import qmc

    d, rng = len(plan.axes), np.random.default_rng(plan.seed)
    if plan.combine == "lhs":
        points = qmc.LatinHypercube(d=d, rng=rng).random(plan.samples)
    elif plan.combine == "saltelli":
        points = _saltelli(plan)
    else:
        with warnings.catch_warnings():  # "balance properties": documented for non-2^m
            warnings.simplefilter("ignore", UserWarning)
            points = qmc.Sobol(d=d, scramble=True, rng=rng).random(plan.samples)
    with _LOCK:
        _SAMPLES[plan.digest] = points
        while len(_SAMPLES) > 4:
            _SAMPLES.popitem(last=False)
    return points


def _saltelli(plan: SweepPlan) -> np.ndarray:
    try:
        from SALib.sample import sobol
    except ImportError:
        from ._sweep_dask import SweepError

        raise SweepError(
            "combine = \"saltelli\" needs SALib: python -m pip install 'mtnftc[sweep]'"
        ) from None
    names = [a.path for a in plan.axes]
    problem = {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}
    with warnings.catch_warnings():  # "convergence properties": documented for non-2^m
        warnings.simplefilter("ignore", UserWarning)
        return sobol.sample(problem, plan.samples, calc_second_order=False, seed=plan.seed)


def _grid_values(plan: SweepPlan, point: np.ndarray) -> dict[str, list]:
    axes = plan.grid_axes
    if plan.combine in ("lhs", "sobol", "saltelli"):
        unit = _unit_points(plan)[point]
        return {a.path: [a.from_unit(u) for u in unit[:, j]] for j, a in enumerate(axes)}
    grids = [a.grid() for a in axes]
    if plan.combine == "zip":
        index = [point] * len(grids)
    else:
        index = np.unravel_index(point, [len(g) for g in grids]) if grids else []
    return {a.path: [g[i] for i in idx] for a, g, idx in zip(axes, grids, index, strict=True)}


def variants(plan: SweepPlan, lo: int, hi: int) -> dict[str, object]:
    """Return the variants ``[lo, hi)``: ``variant``, ``point``, ``repeat``, ``seed`` and values.

    Returns
    -------
    dict
        ``"variant"``, ``"point"``, ``"repeat"``, ``"seed"``: int64 arrays; ``"values"``:
        path -> list of the swept values, one per variant, in the spec's order.
    """
    ids = np.arange(lo, hi, dtype=np.int64)
    point, repeat = np.divmod(ids, plan.monte_carlo)
    grid = _grid_values(plan, point)
    random_axes = [a for a in plan.axes if a.random and a.path not in grid]
    drawn: dict[str, list] = {a.path: [] for a in random_axes}
    seeds = np.empty(ids.size, dtype=np.int64)
    for i, v in enumerate(ids.tolist()):
        seq = np.random.SeedSequence(plan.seed, spawn_key=(v,))
        seeds[i] = int(seq.generate_state(1, np.uint64)[0] >> np.uint64(1))
        if random_axes:
            rng = np.random.default_rng(seq)
            for axis in random_axes:
                drawn[axis.path].append(axis.draw(rng))
    values = {a.path: grid[a.path] if a.path in grid else drawn[a.path] for a in plan.axes}
    return {"variant": ids, "point": point, "repeat": repeat, "seed": seeds, "values": values}
