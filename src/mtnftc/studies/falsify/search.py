"""The optimisers: each searches the unit cube for the lowest robustness at one budget.

Every optimiser proposes one *generation* of candidates at a time, in ``[0, 1]^d``, and
hands it to ``evaluate`` (one batch call per generation; :class:`~.run.Evaluator`),
which returns one robustness per candidate and keeps the count against the budget:

``cma``
    CMA-ES (the ``cma`` package) from the cube's centre, step 0.3, over the unbounded
    space folded into the cube by mirroring at its faces (:func:`mirrored`), with IPOP restarts
    (each restart from a uniform random point with twice the population) while budget
    remains. A plateau (a generation whose best value equals its upper quartile's) stops
    a strategy only after ``CMA_FLAT_GENERATIONS`` such generations in a row; pycma's
    own flat-fitness stops (``tolfun``, ``tolfunhist``, ``tolflatfitness``) would stop
    it after one and restart at every generation. Its first population is
    ``population`` or CMA's default ``4 + floor(3 ln d)``, whichever is larger (a
    generation is one batch call: a larger one spends a smaller share of the time in
    CMA's own update). A one-dimensional search runs in two dimensions (CMA needs two)
    and uses the first. Up to ``CMA_PURE_MAX`` coordinates the strategy is ``cma``'s
    pure-Python CMA-ES (``cma.purecma.CMAES``: the same algorithm and default
    parameters, without pycma's active covariance update), whose ask and tell cost a
    sixth of ``cma.CMAEvolutionStrategy``'s there and a new strategy a fortieth; above
    it, ``cma.CMAEvolutionStrategy``.
``de``
    SciPy's differential evolution (``best1bin``, Latin-hypercube start, ``updating =
    "deferred"``, ``vectorized``: a generation is one call), restarted with the next
    seed if it converges with budget left.
``random``, ``sobol``
    Uniform random points and a scrambled Sobol sequence, ``population`` at a time: the
    baselines.

All are seeded from the spec's seed (one stream per optimiser) and so reproducible. A
candidate whose robustness is not a number (an invalid scenario) is handed to CMA-ES and
DE as :data:`PENALTY`.
"""

from __future__ import annotations

import contextlib
import copy
import inspect
import math
import random
import warnings
from collections.abc import Callable

import numpy as np

__all__ = ["PENALTY", "optimiser_seeds", "prepare", "run_optimiser"]

PENALTY = 1e6
CMA_SIGMA0 = 0.3
# Above this many coordinates CMA-ES keeps a diagonal covariance (sep-CMA-ES, ``cma``'s
# ``CMA_diagonal``): a full one of 5,001 coordinates took 1.4 s to start and 0.7 s per
# generation, one of 501 some 5 % of the search's time, and a search of a few hundred
# runs cannot learn its 125,000 (or 12.5 million) entries.
CMA_FULL_MAX = 100
# Up to this many coordinates CMA-ES is ``cma.purecma.CMAES``, ``cma``'s own CMA-ES in pure
# Python. On two coordinates and a population of 8 a new one takes 0.06 ms and a
# generation's ask, tell and stop 0.10 ms, against 2.2 ms and 0.61 ms for
# ``cma.CMAEvolutionStrategy``; its lists cost O(d^2) a candidate, so at 10 coordinates
# a generation costs as much as the NumPy strategy's (0.66 ms against 0.68 ms) and at 20
# three and a half times as much.
CMA_PURE_MAX = 10
# purecma evaluates its ``maxfevals`` (a formula by default, ~11,000 runs at two
# coordinates); ``cma.CMAEvolutionStrategy`` has no such limit, nor has this.
_PURE_NO_LIMIT = 2**62
# A plateau stops a strategy only after this many flat generations in a row (a generation
# whose best value equals its upper quartile's, pycma's own test): pycma would stop it after
# one (``tolfun``) and restart at every generation, ~3 ms each on a 6-ms generation.
CMA_FLAT_GENERATIONS = 10
_FLAT_STOPS = frozenset({"tolfun", "tolfunhist", "tolflatfitness"})

Evaluate = Callable[[np.ndarray], np.ndarray]
_CONTROLLER = None  # threadpoolctl's, made on first use (False: not installed)


def optimiser_seeds(seed: int, names: tuple[str, ...]) -> dict[str, int]:
    """Return each optimiser's own seed: the spec's seed's child of the optimiser's name.

    An optimiser's seed depends on the spec's seed and its name only, not on which other
    optimisers run.
    """
    out = {}
    for name in names:
        key = int.from_bytes(name.encode("ascii"), "little")
        state = np.random.SeedSequence(seed, spawn_key=(key,)).generate_state(1)
        out[name] = int(state[0] & 0x7FFFFFFF) or 1
    return out


def _one_blas_thread():
    """Return a context in which BLAS runs on one thread (with threadpoolctl, if installed).

    CMA-ES's eigendecomposition of a 40 x 40 covariance took 35 ms with OpenBLAS's threads
    on a loaded two-core machine and 0.3 ms on one: BLAS threads that spin for cores
    the batch engine's threads hold.
    """
    global _CONTROLLER
    if _CONTROLLER is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _CONTROLLER = False
        else:
            _CONTROLLER = ThreadpoolController()  # finds the libraries once (0.02 s)
    if _CONTROLLER is False:
        return contextlib.nullcontext()
    return _CONTROLLER.limit(limits=1, user_api="blas")


def prepare(names: tuple[str, ...], d: int = 1, population: int = 1) -> None:
    """Ready what optimisers ``names`` need, once per process, before a search's clock starts.

    Their imports, and what each loads on first use: CMA-ES's evaluated options for a
    search of ``d`` coordinates (more than ``CMA_PURE_MAX``; fewer need ``cma.purecma``
    only) and ``population`` (:func:`_cma_options`, 8 ms), the Sobol
    engine's direction numbers (20 ms). A search's own setup (a new strategy, engine or
    solver) stays in its time.
    """
    if "cma" in names:
        dim = max(d, 2)
        if dim <= CMA_PURE_MAX:
            from cma import purecma  # noqa: F401
        else:
            _one_blas_thread()
            _cma_options(dim, _cma_population(dim, population), 1)
    if "de" in names:
        import scipy.optimize  # noqa: F401
    if "sobol" in names:
        from scipy.stats import qmc

        qmc.Sobol(d=1, scramble=False)  # loads the direction numbers (module-wide)


def _cma_population(dim: int, population: int) -> int:
    """Return CMA-ES's first population: its default ``4 + floor(3 ln dim)`` or the spec's."""
    return max(4 + int(3 * math.log(dim)), population)


_CMA_OPTIONS: dict = {}  # the options of a new CMA-ES, evaluated, by (dimension, population)


def _cma_options(dim: int, lam: int, seed: int) -> dict:
    """Return the options of a CMA-ES of ``dim`` coordinates and population ``lam``.

    ``cma`` evaluates its 100-odd default options (strings such as ``"1e-11"``) for each
    new strategy, 8 ms of an IPOP restart; given the evaluated options of a strategy of
    the same dimension and population, it starts the same strategy in 3 ms.
    """
    import cma

    key = (dim, lam)
    if key not in _CMA_OPTIONS:
        options = {"verbose": -9, "popsize": lam}
        if dim > CMA_FULL_MAX:
            options["CMA_diagonal"] = True
        with _one_blas_thread():
            es = cma.CMAEvolutionStrategy([0.5] * dim, CMA_SIGMA0, dict(options, seed=1))
        _CMA_OPTIONS[key] = dict(es.opts)
    options = {  # fresh lists and dicts (cma may change them), the same functions
        k: copy.deepcopy(v) if isinstance(v, list | dict) else v
        for k, v in _CMA_OPTIONS[key].items()
    }
    return dict(options, seed=seed)


def mirrored(x: np.ndarray) -> np.ndarray:
    """Return ``x`` folded into ``[0, 1]`` by mirroring at the bounds (period 2).

    CMA-ES searches the unbounded space and sees the objective at the mirrored point: a
    continuous map, cheaper than ``cma``'s own bound transform (a Python loop per
    candidate).
    """
    return 1.0 - np.abs(1.0 - np.mod(x, 2.0))


def _penalised(values: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(values), values, PENALTY)


def _random(evaluate: Evaluate, d: int, population: int, seed: int, remaining) -> None:
    rng = np.random.default_rng(seed)
    while remaining() > 0:
        evaluate(rng.random((min(population, remaining()), d)))


def _rng_keyword(function) -> str:
    return "rng" if "rng" in inspect.signature(function).parameters else "seed"


def _sobol(evaluate: Evaluate, d: int, population: int, seed: int, remaining) -> None:
    from scipy.stats import qmc

    engine = qmc.Sobol(
        d=d, scramble=True, **{_rng_keyword(qmc.Sobol): np.random.default_rng(seed)}
    )
    while remaining() > 0:
        with warnings.catch_warnings():  # "balance properties": any count is a valid prefix
            warnings.simplefilter("ignore", UserWarning)
            points = engine.random(min(population, remaining()))
        evaluate(points)


def _cma(evaluate: Evaluate, d: int, population: int, seed: int, remaining) -> None:
    if max(d, 2) <= CMA_PURE_MAX:
        _cma_search(evaluate, d, population, seed, remaining)
        return
    with _one_blas_thread():  # once per search: entering the limit costs ~0.1 ms
        _cma_search(evaluate, d, population, seed, remaining)


def _cma_strategy(x0: list, lam: int, seed: int):
    """Return a new CMA-ES at ``x0`` with population ``lam``, seeded (``CMA_PURE_MAX``)."""
    dim = len(x0)
    if dim <= CMA_PURE_MAX:
        from cma import purecma

        return purecma.CMAES(
            x0,
            CMA_SIGMA0,
            popsize=lam,
            maxfevals=_PURE_NO_LIMIT,
            randn=random.Random(seed).normalvariate,
        )
    import cma

    return cma.CMAEvolutionStrategy(x0, CMA_SIGMA0, _cma_options(dim, lam, seed))


def _cma_search(evaluate: Evaluate, d: int, population: int, seed: int, remaining) -> None:
    rng = np.random.default_rng(seed)
    dim = max(d, 2)
    lam = _cma_population(dim, population)
    restart = 0
    while remaining() > 0:
        x0 = np.full(dim, 0.5) if restart == 0 else rng.random(dim)
        es = _cma_strategy(x0.tolist(), lam, int(rng.integers(1, 2**31 - 1)))
        flat = 0  # flat generations in a row
        while not _cma_stopped(es, flat) and remaining() > 0:
            asked = es.ask()
            points = np.asarray(asked, dtype=float)
            k = min(len(points), remaining())
            values = evaluate(mirrored(points[:k, :d]))
            if k < len(points):
                return
            fitness = _penalised(values)
            ranked = np.sort(fitness)
            flat = flat + 1 if ranked[0] >= ranked[int(0.75 * len(ranked))] else 0
            es.tell(asked, fitness.tolist())
        lam *= 2  # IPOP: a larger population at each restart
        restart += 1


def _cma_stopped(es, flat: int) -> bool:
    """Whether CMA-ES ``es`` stops, its flat-fitness stops ignored for a short plateau."""
    reasons = set(es.stop())
    if 0 < flat <= CMA_FLAT_GENERATIONS:
        reasons -= _FLAT_STOPS
    return bool(reasons)


def _de(evaluate: Evaluate, d: int, population: int, seed: int, remaining) -> None:
    from scipy.optimize import differential_evolution

    def objective(x: np.ndarray) -> np.ndarray:
        points = np.atleast_2d(np.asarray(x, dtype=float).T)
        out = np.full(points.shape[0], PENALTY)
        k = min(points.shape[0], remaining())
        if k > 0:
            out[:k] = _penalised(evaluate(np.clip(points[:k], 0.0, 1.0)))
        return out

    restart = 0
    while remaining() > 0:
        differential_evolution(
            objective,
            [(0.0, 1.0)] * d,
            strategy="best1bin",
            maxiter=1_000_000,
            popsize=max(1, math.ceil(population / d)),
            tol=0.0,
            polish=False,
            init="latinhypercube",
            updating="deferred",
            vectorized=True,
            callback=lambda *_: remaining() <= 0,
            **{_rng_keyword(differential_evolution): seed + restart},
        )
        restart += 1


_OPTIMISERS = {"cma": _cma, "de": _de, "random": _random, "sobol": _sobol}


def run_optimiser(
    name: str,
    evaluate: Evaluate,
    d: int,
    population: int,
    seed: int,
    remaining: Callable[[], int],
) -> None:
    """Run optimiser ``name`` until ``remaining()`` reaches 0.

    ``evaluate`` takes candidates ``(k, d)`` in the unit cube and returns their
    robustness; ``remaining()`` says how many simulations the optimiser may still run
    (0 once the budget is spent, or once the specification is falsified when the search
    stops there). A ``KeyboardInterrupt`` from ``evaluate`` propagates.
    """
    _OPTIMISERS[name](evaluate, d, population, seed, remaining)
