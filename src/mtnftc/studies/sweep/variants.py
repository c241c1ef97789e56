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
  (scrambled), seeded with ``numpy.random.default_rng(seed)``. Sobol points are drawn
  chunk by chunk (``fast_forward`` to the chunk's first point, then ``random``: the
  same numbers as one draw of all of them); a Latin hypercube is one joint design of
  all its points (a permutation per axis), drawn whole, which the spec bounds
  (:data:`~mtnftc.studies.sweep.spec.MAX_DESIGN_VALUES`), as it does Saltelli's design.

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

from mtnftc.studies.sweep.spec import SweepPlan

__all__ = ["variant_seed", "variants"]

_SAMPLES: OrderedDict = OrderedDict()  # plan digest -> its qmc points in [0, 1)^d
_SOBOL: OrderedDict = OrderedDict()  # plan digest -> [engine, points drawn so far]
_LOCK = threading.Lock()


def variant_seed(master: int, v: int) -> int:
    """Return the seed of variant ``v`` (see the module docstring)."""
    state = np.random.SeedSequence(master, spawn_key=(v,)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def _sobol_rows(plan: SweepPlan, first: int, last: int) -> np.ndarray:
    """Return Sobol points ``first..last - 1`` (one engine per plan, moved forward)."""
    from scipy.stats import qmc

    with _LOCK, warnings.catch_warnings():  # "balance properties": documented for non-2^m
        warnings.simplefilter("ignore", UserWarning)
        state = _SOBOL.get(plan.digest)
        if state is None or state[1] > first:  # a chunk before the last one: start again
            rng = np.random.default_rng(plan.seed)
            state = [qmc.Sobol(d=len(plan.axes), scramble=True, rng=rng), 0]
        if first > state[1]:
            state[0].fast_forward(first - state[1])
        rows = state[0].random(last - first)
        state[1] = last
        _SOBOL[plan.digest] = state
        _SOBOL.move_to_end(plan.digest)
        while len(_SOBOL) > 4:
            _SOBOL.popitem(last=False)
    return rows


def _unit_rows(plan: SweepPlan, point: np.ndarray) -> np.ndarray:
    """Return the quasi-random points of ``point`` (a chunk's points, in [0, 1)^d)."""
    if plan.combine != "sobol":
        return _unit_points(plan)[point]
    if not point.size:
        return np.empty((0, len(plan.axes)))
    first, last = int(point.min()), int(point.max()) + 1
    return _sobol_rows(plan, first, last)[point - first]


def _unit_points(plan: SweepPlan) -> np.ndarray:
    """Return the whole Latin hypercube or Saltelli design (bounded by the spec)."""
    with _LOCK:
        if plan.digest in _SAMPLES:
            return _SAMPLES[plan.digest]
    from scipy.stats import qmc

    if plan.combine == "lhs":
        rng = np.random.default_rng(plan.seed)
        points = qmc.LatinHypercube(d=len(plan.axes), rng=rng).random(plan.samples)
    else:
        points = _saltelli(plan)
    with _LOCK:
        _SAMPLES[plan.digest] = points
        while len(_SAMPLES) > 4:
            _SAMPLES.popitem(last=False)
    return points


def _saltelli(plan: SweepPlan) -> np.ndarray:
    try:
        from SALib.sample import sobol
    except ImportError:
        from mtnftc.errors import SweepError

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
        unit = _unit_rows(plan, point)
        return {a.path: [a.from_unit(u) for u in unit[:, j]] for j, a in enumerate(axes)}
    sizes = [len(a.args) if a.kind == "values" else a.args[2] for a in axes]
    if plan.combine == "zip":
        index = [point] * len(axes)
    else:
        index = np.unravel_index(point, sizes) if axes else []
    return {a.path: _grid_at(a, idx) for a, idx in zip(axes, index, strict=True)}


def _grid_at(axis, index: np.ndarray) -> list:
    """Return a grid axis's values at ``index`` (a range as one array, not a list)."""
    if axis.kind == "values":
        return [axis.args[i] for i in index.tolist()]
    start, stop, num, log = axis.args
    pts = np.geomspace(start, stop, num) if log else np.linspace(start, stop, num)
    return pts[index].tolist()  # the floats of Axis.grid()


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
