"""Reliability II (issue 12): inputs that hung, blew up or came back different.

Every case here either loads or fails with one ScenarioError line, quickly; the
examples that used to hang run in a subprocess with a hard timeout, so that a
regression fails the suite instead of hanging it.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mtnftc
from mtnftc import (
    Reference,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from mtnftc._base.expr import parse_expression
from mtnftc.cli import main
from mtnftc.scenario.files import (
    MAX_NESTING,
    apply_overrides,
    read_scenario_dict,
)
from mtnftc.scenario.text import _toml_string, _toml_table
from mtnftc.system.reference_signal import MAX_DERIVATIVE_NODES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

BASE = tomllib.loads(builtin_scenarios()["paper-example-1"].read_text(encoding="utf-8"))
SRC = str(Path(mtnftc.__file__).resolve().parents[1])  # the tree under test, for subprocesses


class _TooSlow(BaseException):  # not an Exception: no library handler may swallow it
    pass


@contextlib.contextmanager
def time_limit(seconds: float):
    """Interrupt the block (raising _TooSlow) after ``seconds`` of wall time."""

    def alarm(signum, frame):
        raise _TooSlow(f"took longer than {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _outcome(data: dict, seconds: float = 10.0) -> str:
    """Build the scenario: return "ok" or the one-line error; fail on anything else."""
    start = time.perf_counter()
    with time_limit(seconds), warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may leak from validation
        # ... but Assumption 1 below q_m at x(0) is a warning by design (one line)
        warnings.filterwarnings("ignore", message=r"controller\.q_m: .*Assumption 1")
        try:
            scenario_from_dict(data)
            result = "ok"
        except ScenarioError as exc:
            result = str(exc)
    assert time.perf_counter() - start < seconds
    assert "\n" not in result and "\r" not in result
    return result


def _with(**changes) -> dict:
    data = copy.deepcopy(BASE)
    for path, value in changes.items():
        node = data
        *head, last = path.split("__")
        for part in head:
            node = node[int(part)] if part.isdigit() else node[part]
        node[int(last) if last.isdigit() else last] = value
    return data


# -- 2: constants that hung SymPy's evaluation ----------------------------------------------

HANGS = [
    "reference.y_d=exp(exp(exp(50)))**2*t",
    "reference.y_d=t**exp(exp(exp(50)))",
    "plant.modes[0].h[0]=exp(exp(exp(50+x1)))",
    "plant.modes[0].h[0]=1 + sin(pi*exp(exp(50+x1)))",
    "plant.modes[0].l[0]=x1*exp(exp(exp(50)))",
    "plant.external_fault.E=x1**exp(exp(exp(9)))",
    "reference.y_d=sin(exp(exp(exp(50+t))))",
    "reference.y_d=exp(exp(exp(t+5)))",
    # exact rationals powered twice: 64**4 times the digits of the base
    "reference.y_d=((((999999999999999/999999999999998)**64)**64)**64)**64*t",
]

_CHILD = """
import json, sys, time
from mtnftc import ScenarioError, load_scenario
for item in json.loads(sys.argv[1]):
    start = time.perf_counter()
    try:
        load_scenario("paper-example-1", [item])
        out = "ok"
    except ScenarioError as exc:
        out = str(exc)
    print(json.dumps([item, out, time.perf_counter() - start]), flush=True)
"""


def test_huge_constants_fail_fast_in_a_subprocess():
    """Each used to run for minutes: now one line each, in well under a second."""
    env = {"PYTHONPATH": SRC, "PATH": "/usr/bin:/bin"}
    try:
        done = subprocess.run(
            [sys.executable, "-W", "error::RuntimeWarning", "-c", _CHILD, json.dumps(HANGS)],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )
    except subprocess.TimeoutExpired as exc:  # pragma: no cover - the regression
        pytest.fail(f"hung; got so far: {exc.stdout!r}")
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stderr == ""
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert [r[0] for r in rows] == HANGS
    for item, out, seconds in rows:
        assert out != "ok", item
        assert seconds < 5.0, (item, seconds)
        key = item.split("=")[0]
        assert f": {key}: " in out, out


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("exp(exp(exp(50)))**2*t", "exp(exp(50)) is not finite"),
        ("t**exp(exp(exp(50)))", "exp(exp(50)) is not finite"),
        ("t**log(0)", "log(0) is not a finite real number"),
        ("t**sqrt(-1)", "sqrt(-1) is not a finite real number"),
        ("sqrt(-1)**2*t", "sqrt(-1)"),
        ("((2**64)**64)*t", "too large"),
        ("t**(1/log(1))", "division by zero"),
        ("t*atan(1/0)", "division by zero"),
    ],
)
def test_constants_refused_while_parsing(text, word):
    with time_limit(5.0), pytest.raises(ScenarioError) as info:
        parse_expression(text, ["t"])
    assert word in str(info.value)


# -- 5: any expression of the grammar: a scenario, or one ScenarioError ----------------------

_LEAVES = st.one_of(
    st.sampled_from(["0", "1", "2", "-1", "-2", "0.5", "1e3", "1e-3", "64", "65", "pi", "E"]),
    st.integers(-(10**16), 10**16).map(str),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
)
_FUNCS = ["sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "sinh", "cosh", "atan", "abs"]


def _grammar(variable: str):
    leaves = st.one_of(_LEAVES, st.just(variable))

    def extend(inner):
        return st.one_of(
            st.tuples(inner, st.sampled_from(["+", "-", "*", "/", "**"]), inner).map(
                lambda p: f"({p[0]}){p[1]}({p[2]})"
            ),
            st.tuples(st.sampled_from(_FUNCS), inner).map(lambda p: f"{p[0]}({p[1]})"),
            inner.map(lambda e: f"-({e})"),
        )

    return st.recursive(leaves, extend, max_leaves=12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_grammar("t"))
def test_any_reference_loads_or_fails_on_one_line(text):
    _outcome(_with(reference__y_d=text))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_grammar("x1"), _grammar("x1"))
def test_any_plant_function_loads_or_fails_on_one_line(h, l_):
    _outcome(_with(plant__modes__0__h__0=h, plant__modes__1__l__0=f"x1*({l_})"))


# -- 3: derivatives of y_d that grow without bound -------------------------------------------


def _nested(depth: int) -> str:
    text = "t"
    for i in range(depth):
        text = f"{'sin' if i % 2 else 'exp'}({text})"
    return text


def _eight_states() -> dict:
    data = copy.deepcopy(BASE)
    n = 8
    for mode in data["plant"]["modes"]:
        mode["h"] = ["1"] * (n - 1)
        mode["l"] = [f"0.1*x{i}" for i in range(1, n + 1)]
    data["plant"]["x0"] = [0.01] * n
    del data["plant"]["external_fault"]
    for key in ("mu", "c", "Lambda", "betahat0"):
        data["controller"][key] = [1.0] * n
    data["reference"]["y_d"] = "0.1*" + _nested(12)
    return data


def test_growing_derivatives_are_refused_by_validate(tmp_path, capsys):
    """n = 8 and y_d nesting sin/exp 12 deep: minutes of SymPy before; one line now."""
    data = _eight_states()
    out = _outcome(data, seconds=30.0)
    assert "reference.y_d" in out and f"more than {MAX_DERIVATIVE_NODES} nodes" in out
    path = tmp_path / "deep.toml"
    path.write_text(scenario_to_toml_from_dict(data), encoding="utf-8")
    start = time.perf_counter()
    with time_limit(30.0):
        assert main(["validate", str(path)]) == 2
    assert time.perf_counter() - start < 30.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "reference.y_d" in err


def scenario_to_toml_from_dict(data: dict) -> str:
    """The dict as TOML text (the writer's own table writer, no Scenario needed)."""
    lines: list[str] = []
    _toml_table(data, "", lines)
    return "\n".join(lines) + "\n"


def test_derivatives_are_bounded_in_the_api_too():
    ref = Reference(_nested(12))
    with time_limit(30.0), pytest.raises(ScenarioError) as info:
        ref.derivatives(8)
    assert info.value.key == "y_d"
    small = Reference("0.5*(sin(0.5*t) + sin(0.25*t))")
    assert len(small.derivatives(8)) == 9
    exact = sp.diff(small.y_d, sp.Symbol("t", real=True), 2)
    assert sp.expand(small.expression(2) - exact) == 0


def test_smooth_references_of_eight_states_still_load():
    data = _eight_states()
    for y_d in ("exp(-0.1*t)*sin(t) + 0.5*cos(2*t)*sin(0.3*t)", "0.1*tanh(t)", "sin(sin(t))"):
        data["reference"]["y_d"] = y_d
        assert _outcome(data) == "ok"


# -- 14: no warnings, one line, and derivatives that are not functions ----------------------


@pytest.mark.parametrize(
    ("y_d", "word"),
    [
        (
            "0.1*abs(sin(t))",
            "2nd derivative of y_d, which the controller needs, is not a function",
        ),
        ("0.1*abs(t - 1)", "DiracDelta"),
        ("exp(exp(exp(t+5)))", "y_d(0) is not finite"),
        ("exp(exp(t+6.6))", "y_d(0) is not finite"),
        ("1/(t - 0)", "y_d(0) is not finite"),
        ("log(t)", "y_d(0) is not finite"),
    ],
)
def test_reference_refusals_are_one_line_without_warnings(y_d, word):
    out = _outcome(_with(reference__y_d=y_d))
    assert out.startswith("<api>: reference.y_d: ") and word in out, out


def test_reference_evaluate_is_quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        value = Reference("exp(exp(t))").evaluate([0.0, 1000.0])
    assert math.isinf(value[1])


# -- 6: nesting that exhausted tomllib's recursion --------------------------------------------


@pytest.mark.parametrize("opening", ["[", "{a = "])
def test_deep_file_is_one_line(opening, tmp_path):
    closing = "]" if opening == "[" else "}"
    text = builtin_scenarios()["paper-example-1"].read_text(encoding="utf-8")
    path = tmp_path / "deep.toml"
    path.write_text(f"deep = {opening * 5000}1{closing * 5000}\n" + text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert f"nested deeper than {MAX_NESTING} levels" in str(info.value)


@pytest.mark.parametrize(
    "value", ["[" * 3000 + "]" * 3000, "{a=" * 3000 + "1" + "}" * 3000], ids=["array", "table"]
)
def test_deep_override_is_one_line(value):
    with pytest.raises(ScenarioError) as info:
        apply_overrides(BASE, [f"controller.mu={value}"])
    assert (
        str(info.value) == f"--set: controller.mu: value nested deeper than {MAX_NESTING} levels"
    )


@pytest.mark.parametrize(
    "text",
    [
        'name = "' + "[" * 500 + '"',
        "name = '" + "{" * 500 + "'",
        'description = """' + "[\n" * 500 + '"""',
        "description = '''" + "[" * 500 + "'''",
        'description = "\\"' + "[" * 500 + '"',
        "# " + "[" * 500,
        "x = " + "[" * MAX_NESTING + "]" * MAX_NESTING,
    ],
    ids=["basic", "literal", "multi-basic", "multi-literal", "escaped-quote", "comment", "limit"],
)
def test_brackets_in_strings_and_comments_do_not_count(text, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(text + "\n", encoding="utf-8")
    data, _ = read_scenario_dict(path)
    assert data == tomllib.loads(text + "\n")


# -- 12: numbers that did not read back the same ---------------------------------------------

_FLOATS = st.floats(min_value=1e-9, max_value=1e3, allow_subnormal=False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    a=_FLOATS,
    b=_FLOATS,
    c=st.floats(-1e6, 1e6),
    d=_FLOATS,
    x0=st.floats(-0.1, 0.1),
    mu=st.lists(_FLOATS, min_size=3, max_size=3),
    dwell=st.floats(0.01, 1e3),
)
def test_toml_round_trip_is_exact(a, b, c, d, x0, mu, dwell):
    data = _with(
        reference__y_d=f"{a!r}*sin({b!r}*t)",
        plant__modes__0__h__0=f"{d!r} + {abs(c)!r}*x1**2",
        plant__modes__0__l__0=f"{c!r}*x1*sin({b!r}*x1) - {a!r}*x1**3",
        plant__x0__0=x0,
        controller__mu=mu,
        controller__q_m=min(d, 0.8),  # Assumption 1: q_m <= h_{1,1} = d + |c| x1^2
        switching__dwell=dwell,
    )
    sc = scenario_from_dict(data)
    back = scenario_from_dict(tomllib.loads(scenario_to_toml(sc)))
    assert back.reference.y_d == sc.reference.y_d
    assert back.plant.modes[0].h == sc.plant.modes[0].h
    assert back.plant.modes[0].l == sc.plant.modes[0].l
    assert scenario_to_dict(back) == scenario_to_dict(sc)
    floats = lambda e: sorted(float(f) for f in e.atoms(sp.Float))  # noqa: E731
    assert floats(back.reference.y_d) == floats(sc.reference.y_d)
    assert set(floats(sc.reference.y_d)) <= {a, b}
    assert back.controller.mu == tuple(mu) and back.plant.x0[0] == x0


def test_the_issue_example_reads_back():
    sc = load_scenario("paper-example-1", ["plant.modes[0].l[0]=0.1234567890123456789*x1"])
    back = scenario_from_dict(tomllib.loads(scenario_to_toml(sc)))
    assert back.plant.modes[0].l[0] == sc.plant.modes[0].l[0]
    assert float(back.plant.modes[0].l[0].as_coeff_Mul()[0]) == 0.1234567890123456789


# -- 13: strings that no TOML reader accepted -------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_toml_strings_round_trip(text):
    assert tomllib.loads(f"v = {_toml_string(text)}")["v"] == text


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.text(min_size=1), description=st.text())
def test_names_and_descriptions_round_trip(name, description):
    data = _with(name=name, description=description)
    try:
        sc = scenario_from_dict(data)
    except ScenarioError:  # a name that is not one printable line
        return
    text = scenario_to_toml(sc)
    text.encode("utf-8")  # no lone surrogate
    back = scenario_from_dict(tomllib.loads(text))
    assert (back.name, back.description) == (name, description)


def test_emoji_is_written_as_utf8():
    sc = scenario_from_dict(_with(name="rocket \U0001f680", description="\U0001f680\n\t\x7f"))
    text = scenario_to_toml(sc)
    assert 'name = "rocket \U0001f680"' in text and "\\ud83d" not in text
    assert 'description = "\U0001f680\\n\\t\\u007f"' in text
    assert tomllib.loads(text)["name"] == "rocket \U0001f680"
