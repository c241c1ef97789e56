"""Property tests: the funnel transform, random small closed loops, fuzzed scenario files."""

from __future__ import annotations

import copy
import datetime
import math
import sys

import numpy as np
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from mtnftc import (
    ActuatorFaults,
    Controller,
    Funnel,
    LockInPlace,
    LossOfEffectiveness,
    Mode,
    PeriodicSwitching,
    Plant,
    RandomSwitching,
    Reference,
    Scenario,
    ScenarioError,
    ScheduledSwitching,
    SimulationOptions,
    apply_overrides,
    builtin_scenarios,
    scenario_from_dict,
    simulate,
)
from mtnftc.simulation.engines._trajectory import STATUSES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

BASE = tomllib.loads(builtin_scenarios()["paper-example-1"].read_text(encoding="utf-8"))
pos = st.floats(min_value=0.05, max_value=5.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    xi_inf=st.floats(0.01, 2.0),
    extra=st.floats(0.01, 5.0),
    a=st.floats(0.01, 5.0),
    s_min=st.floats(0.05, 3.0),
    s_max=st.floats(0.05, 3.0),
    t=st.floats(0.0, 30.0),
    frac=st.floats(0.001, 0.999),
)
def test_funnel_round_trip(xi_inf, extra, a, s_min, s_max, t, frac):
    f = Funnel(xi_0=xi_inf + extra, xi_inf=xi_inf, a=a, s_min=s_min, s_max=s_max)
    xi = f.xi(t)
    gamma = (-s_min + frac * (s_min + s_max)) * xi
    zeta = f.zeta(gamma, t)
    assert np.isfinite(zeta)
    assert math.isclose(f.gamma_of_zeta(zeta, t), gamma, rel_tol=1e-9, abs_tol=1e-12 * xi)
    assert f.eta(gamma, t) > 0
    margin = f.margin(gamma, t)
    assert 0 < margin <= 0.5 + 1e-12
    assert math.isclose(margin, min(frac, 1 - frac), rel_tol=1e-7, abs_tol=1e-12)
    assert math.isclose(f.z1(0.0, t), 0.0, abs_tol=1e-12)


# -- random small closed loops ----------------------------------------------------------


@st.composite
def polynomial(draw, names):
    """A small polynomial with l(0) = 0 over ``names``."""
    terms = []
    for _ in range(draw(st.integers(0, 2))):
        coef = draw(st.sampled_from([-0.3, -0.1, 0.05, 0.1, 0.2]))
        factors = draw(st.lists(st.sampled_from(names), min_size=1, max_size=2))
        terms.append(f"{coef}*" + "*".join(factors))
    return " + ".join(terms) or "0"


@st.composite
def small_scenario(draw):
    n = draw(st.integers(2, 4))
    p = draw(st.integers(1, 3))
    s = draw(st.integers(1, 3))
    names = [f"x{i}" for i in range(1, n + 1)]
    modes = []
    for _ in range(s):
        h = [
            draw(st.sampled_from(["1", "1.2", "0.9 + 0.1*cos(x1)", "1 + 0.1*x1**2"]))
            for _ in range(n - 1)
        ]
        l_ = [draw(polynomial(names[: i + 1])) for i in range(n)]
        hbar = draw(st.lists(st.floats(0.5, 2.0), min_size=p, max_size=p))
        modes.append(Mode(h=h, l=l_, hbar=hbar))
    faults = []
    locked = set()
    for _ in range(draw(st.integers(0, 3))):
        j = draw(st.integers(1, p))
        time = draw(st.floats(0.0, 2.0))
        if draw(st.booleans()) and len(locked | {j}) < p:
            locked.add(j)
            faults.append(LockInPlace(j, time, draw(st.floats(-1.0, 1.0))))
        else:
            faults.append(LossOfEffectiveness(j, time, draw(st.floats(0.2, 1.0))))
    # a fault that un-locks an actuator does not matter: at most p - 1 are ever locked
    kind = draw(st.sampled_from(["periodic", "schedule", "random"]))
    if kind == "periodic":
        seq = draw(st.lists(st.integers(1, s), min_size=1, max_size=4))
        switching = PeriodicSwitching(dwell=draw(st.floats(0.1, 1.0)), sequence=seq)
    elif kind == "schedule":
        gaps = draw(st.lists(st.floats(0.05, 1.0), max_size=3))
        times = [0.0, *np.cumsum(gaps).tolist()]
        modes_ = [draw(st.integers(1, s)) for _ in times]
        switching = ScheduledSwitching(times=times, modes=modes_)
    else:
        lo = draw(st.floats(0.05, 0.5))
        switching = RandomSwitching(
            min_dwell=lo,
            max_dwell=lo + draw(st.floats(0.0, 1.0)),
            seed=draw(st.integers(0, 2**32)),
            s=s,
        )
    ref = draw(st.sampled_from(["0.5*sin(t)", "0.2*cos(2*t) - 0.2", "0.1*t", "0"]))
    x0 = [draw(st.floats(-0.3, 0.3))] + [draw(st.floats(-0.5, 0.5)) for _ in range(n - 1)]
    basis_kind = draw(st.sampled_from(["pure", "full"]))
    from mtnftc import MTNBasis

    return Scenario(
        name="random",
        plant=Plant(modes=modes, x0=x0),
        actuators=ActuatorFaults(
            rho=draw(st.lists(st.floats(0.5, 1.5), min_size=p, max_size=p)), faults=faults
        ),
        reference=Reference(ref),
        funnel=Funnel(
            xi_0=draw(st.floats(1.0, 2.0)),
            xi_inf=0.2,
            a=draw(st.floats(0.2, 2.0)),
            s_min=draw(st.floats(0.5, 1.5)),
            s_max=draw(st.floats(0.5, 1.5)),
        ),
        controller=Controller(
            q_m=draw(st.floats(0.5, 1.0)),
            mu=draw(st.lists(st.floats(0.5, 5.0), min_size=n, max_size=n)),
            c=1.0,
            Lambda=1.0,
            basis=MTNBasis(basis_kind, draw(st.integers(1, 3))),
            inputs=draw(st.sampled_from(["errors", "states", "errors+reference"])),
            fault_aware=draw(st.booleans()),
        ),
        switching=switching,
        simulation=SimulationOptions(
            t_final=draw(st.floats(0.2, 2.0)), max_steps=3000, divergence_bound=1e6
        ),
    )


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,  # the same 60 draws on every run: the suite's time does not vary
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(data=st.data())
def test_random_scenarios_end_with_a_status(data):
    try:
        sc = data.draw(small_scenario())
    except ScenarioError as exc:
        # only the initial error may fall outside the randomly drawn funnel
        assume("outside the funnel" not in str(exc))
        raise
    res = simulate(sc, engine="reference")
    event(res.status)
    assert res.status in STATUSES
    assert res.status != "interrupted"
    assert 0.0 < res.t_end <= sc.simulation.t_final + 1e-12
    if res.status == "completed":
        assert math.isclose(res.t_end, sc.simulation.t_final)
        assert res.metrics["funnel_kept"] == bool(np.all(res["margin"] > 0))
    else:
        assert res.message


# -- fuzzed scenario files --------------------------------------------------------------


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


PATHS = [p for p in _paths(BASE) if p]

toml_scalar = st.one_of(
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from(["x1", "x1**2", "sin(t)", "__import__('os')", "1/0", "x9", "", "0", "-1"]),
    st.booleans(),
    st.just(datetime.date(1979, 5, 27)),
    st.just(datetime.time(7, 32)),
)
toml_value = st.recursive(
    toml_scalar,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)


@st.composite
def mutated(draw):
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
        node = data
        try:
            for part in path[:-1]:
                node = node[part]
            last = path[-1]
            node[last]
        except (KeyError, IndexError, TypeError):
            continue
        action = draw(st.sampled_from(["replace", "delete", "add", "nudge"]))
        if action == "replace":
            node[last] = draw(toml_value)
        elif action == "delete":
            del node[last]
        elif action == "add" and isinstance(node, dict):
            node[draw(st.text(min_size=1, max_size=8))] = draw(toml_value)
        elif (
            action == "nudge"
            and isinstance(node[last], (int, float))
            and not isinstance(node[last], bool)
        ):
            node[last] = node[last] * draw(st.sampled_from([-1, 0, 0.5, 2, 1e6]))
    return data


def _check(data):
    try:
        sc = scenario_from_dict(data, "fuzz.toml")
    except ScenarioError as exc:
        message = str(exc)
        event("rejected")
        assert message.startswith("fuzz.toml")
        assert "\n" not in message and "\r" not in message
    else:
        event("accepted")
        assert isinstance(sc, Scenario)


@settings(
    max_examples=800,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(mutated())
def test_fuzzed_files(data):
    _check(data)


def _key(path):
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    key=st.one_of(st.sampled_from([_key(path) for path in PATHS]), st.text(max_size=20)),
    value=st.one_of(
        st.text(max_size=20),
        st.sampled_from(["nan", "inf", "[1, 2]", "{a = 1}", "true", "1e999", "-0", "'x'"]),
    ),
)
def test_fuzzed_overrides(key, value):
    try:
        data = apply_overrides(BASE, [f"{key}={value}"], "fuzz.toml")
    except ScenarioError as exc:
        assert "\n" not in str(exc)
        return
    _check(data)


# -- fuzzed file text -------------------------------------------------------------------

BASE_BYTES = builtin_scenarios()["paper-example-1"].read_bytes()
SNIPPETS = [
    b'"',
    b"[",
    b"]",
    b"=",
    b"\n",
    b"nan",
    b"1e999",
    b"-",
    b"x",
    b"**99",
    b"{",
    b".",
    b"0",
    b"\xff",
    b"\x00",
    b"'''",
    b"#",
]


@st.composite
def mutated_text(draw):
    data = bytearray(BASE_BYTES)
    for _ in range(draw(st.integers(1, 4))):
        pos = draw(st.integers(0, len(data) - 1))
        op = draw(st.sampled_from(["byte", "cut", "insert"]))
        if op == "byte":
            data[pos] = draw(st.integers(0, 255))
        elif op == "cut":
            del data[pos : pos + draw(st.integers(1, 20))]
        else:
            data[pos:pos] = draw(st.sampled_from(SNIPPETS))
    return bytes(data)


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(mutated_text())
def test_fuzzed_file_text(text):
    import tempfile
    from pathlib import Path

    from mtnftc import load_scenario

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.toml"
        path.write_bytes(text)
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:
            event("rejected")
            assert "\n" not in str(exc) and str(exc).startswith(str(path))
        else:
            event("accepted")
            assert isinstance(sc, Scenario)
