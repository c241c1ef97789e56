"""The safe expression parser: allowed syntax, refusals, and random text."""

from __future__ import annotations

import builtins
import contextlib
import os
import subprocess
import time

import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mtnftc import ExpressionError, ScenarioError
from mtnftc._base.expr import MAX_DEPTH, MAX_EXPONENT, parse_expression

NAMES = ["x1", "x2", "t"]
X1, X2, T = (sp.Symbol(n, real=True) for n in NAMES)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("0.1*x1*sin(x1)", sp.Float(0.1) * X1 * sp.sin(X1)),
        ("x1**2 - 3*x2/4", X1**2 - sp.Rational(3, 4) * X2),
        ("-x1 + +x2", -X1 + X2),
        ("exp(-t)*cos(t)", sp.exp(-T) * sp.cos(T)),
        ("sqrt(x1**2 + 1)", sp.sqrt(X1**2 + 1)),
        ("abs(x1) + Abs(x2)", sp.Abs(X1) + sp.Abs(X2)),
        (
            "tanh(x1) + sinh(x1) + cosh(x1) + atan(x1) + tan(x1) + log(x1**2 + 1)",
            sp.tanh(X1) + sp.sinh(X1) + sp.cosh(X1) + sp.atan(X1) + sp.tan(X1) + sp.log(X1**2 + 1),
        ),
        ("pi*E", sp.pi * sp.E),
        ("2**-3", sp.Rational(1, 8)),
        ("1e-3 * x1", sp.Float(1e-3) * X1),
        ("  x1  ", X1),
        ("(((x1)))", X1),
        ("x1**(1/2)", sp.sqrt(X1)),
        (3, sp.Integer(3)),
        (2.5, sp.Float(2.5)),
    ],
)
def test_allowed(text, expected):
    got = parse_expression(text, NAMES)
    assert sp.simplify(got - expected) == 0
    assert got.free_symbols <= {X1, X2, T}


def test_symbols_are_real_and_named():
    expr = parse_expression("x1*x2", ["x1", "x2"])
    assert {s.name for s in expr.free_symbols} == {"x1", "x2"}
    assert all(s.is_real for s in expr.free_symbols)


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("x1.real", "attribute"),
        ("().__class__", "attribute"),
        ("().__class__.__bases__[0].__subclasses__()", "attribute"),
        ("__import__('os').system('x')", "attribute"),
        ("__import__('os')", "unknown function"),
        ("eval('1')", "unknown function"),
        ("open('/etc/passwd')", "unknown function"),
        ("x1[0]", "subscripts"),
        ("lambda: 1", "lambdas"),
        ("[x1 for x1 in (1,)]", "comprehensions"),
        ("(x1 for x1 in (1,))", "comprehensions"),
        ("{x1: 1 for x1 in (1,)}", "comprehensions"),
        ("'abc'", "str"),
        ("f'{x1}'", "strings"),
        ("b'x'", "bytes"),
        ("sin(x=x1)", "keyword"),
        ("sin(*x1)", "starred"),
        ("sin(x1, x2)", "one argument"),
        ("sin()", "one argument"),
        ("x1 < x2", "comparisons"),
        ("x1 and x2", "boolean"),
        ("x1 if x2 else 0", "conditional"),
        ("(y := 1)", "assignment"),
        ("x1 % 2", "Mod"),
        ("x1 // 2", "FloorDiv"),
        ("x1 @ x2", "MatMult"),
        ("x1 ^ 2", "BitXor"),
        ("~x1", "UnaryOp"),
        ("not x1", "UnaryOp"),
        ("True", "bool"),
        ("None", "NoneType"),
        ("1j", "complex"),
        ("...", "ellipsis"),
        ("[1, 2]", "List"),
        ("(1, 2)", "Tuple"),
        ("x1 = 1", "cannot parse"),
        ("import os", "cannot parse"),
        ("x1; x2", "cannot parse"),
        ("x1 +", "cannot parse"),
        ("", "empty"),
        ("   ", "empty"),
        ("x1\x00", "NUL"),
        ("y", "unknown name"),
        ("x3", "unknown name"),
        ("__builtins__", "unknown name"),
        ("foo(x1)", "unknown function"),
        ("x1**x2", "exponents must be numbers"),
        ("x1**65", "exceeds"),
        ("x1**-100", "exceeds"),
        ("2**2**2**2**2", "exceeds"),
        ("9**9**9", "exceeds"),
        ("((x1**8)**8)**8", "exceeds"),
        ("x1**40 * x1**40", "exceeds"),
        ("(10**20)**3", "too large"),
        ("10000000000000000 * x1", "too large"),
        ("1e308 * 10", "too large"),
        ("1e999", "finite"),
        ("exp(1000)", "finite"),
        ("exp(exp(exp(50)))", "finite"),
        ("x1 * exp(exp(10))", "finite"),
        ("x1/0", "division by zero"),
        ("x1/0.0", "division by zero"),
        ("x1/(2 - 2)", "division by zero"),
        ("x1/(x2 - x2)", "division by zero"),
        ("0**-1", "division by zero"),
        ("log(0)", "finite"),
        ("tan(pi/2)", "finite"),
        ("sqrt(-1)", "real"),
        ("log(-1)", "real"),
        ("(-8)**(1/3)", "real"),
        ("x1 + (-2.0)**0.5", "real"),
        ("x1" + "+x1" * 1200, "longer"),
        ("(" * 200 + "x1" + ")" * 200, "nested"),
        ("sin(" * 60 + "x1" + ")" * 60, "nested"),
        ("-" * 100 + "x1", "nested"),
        ("+".join(["x1"] * 600), "nested"),
        ("+".join(["*".join(["x1"] * 18)] * 18), "parts"),
    ],
    ids=lambda v: v[:30] if isinstance(v, str) else None,
)
def test_refused(text, word):
    start = time.perf_counter()
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, NAMES)
    assert time.perf_counter() - start < 2.0
    message = str(info.value)
    assert word.lower() in message.lower(), message
    assert "\n" not in message
    assert isinstance(info.value, ScenarioError)


@pytest.mark.parametrize("value", [True, None, [1], {"a": 1}, b"x1", object()])
def test_refused_types(value):
    with pytest.raises(ExpressionError):
        parse_expression(value, NAMES)


def test_limits_are_the_documented_ones():
    parse_expression(f"x1**{MAX_EXPONENT}", NAMES)
    parse_expression("sin(" * (MAX_DEPTH - 1) + "x1" + ")" * (MAX_DEPTH - 1), NAMES)
    parse_expression("10**15", NAMES)


class _Tripwire(Exception):
    pass


@contextlib.contextmanager
def no_code():
    """Fail if anything imports a system module, runs a shell or evals while inside."""
    real_import = builtins.__import__
    saved = {
        (builtins, "eval"): builtins.eval,
        (builtins, "exec"): builtins.exec,
        (os, "system"): os.system,
        (os, "popen"): os.popen,
        (subprocess, "Popen"): subprocess.Popen,
    }

    def guarded_import(name, *args, **kwargs):
        if name.split(".")[0] in {"os", "subprocess", "shutil", "socket", "posix", "pty"}:
            raise _Tripwire(f"imported {name}")
        return real_import(name, *args, **kwargs)

    def boom(*args, **kwargs):
        raise _Tripwire("ran code")

    builtins.__import__ = guarded_import
    for owner, name in saved:
        setattr(owner, name, boom)
    try:
        yield
    finally:
        builtins.__import__ = real_import
        for (owner, name), value in saved.items():
            setattr(owner, name, value)


def _parse_guarded(text):
    with no_code():
        try:
            return parse_expression(text, NAMES)
        except _Tripwire as exc:  # pragma: no cover - the failure this test is for
            pytest.fail(f"the parser {exc} on {text!r}")


def test_injection_never_runs():
    for text in (
        "__import__('os').system('touch /tmp/mtnftc-pwned')",
        "().__class__.__base__.__subclasses__()",
        "eval(\"__import__('os').system('x')\")",
        "exec('import os')",
        "getattr(x1, '__class__')",
        "sin.__globals__",
        "x1.__class__.__mro__[-1]",
        "[c for c in ().__class__.__base__.__subclasses__()]",
        "lambda: __import__('os')",
        "breakpoint()",
        "globals()",
    ):
        with pytest.raises(ExpressionError):
            _parse_guarded(text)


def _check_outcome(text):
    start = time.perf_counter()
    try:
        expr = _parse_guarded(text)
    except ExpressionError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(expr, sp.Expr)
        assert {s.name for s in expr.free_symbols} <= set(NAMES)
    assert time.perf_counter() - start < 2.0


ALPHABET = "x12t +-*/()**.e0123456789,sincoexpqrtlgabhE_pi \t\n"
TOKENS = st.sampled_from(
    [
        "x1",
        "x2",
        "t",
        "1",
        "2",
        "0",
        "0.5",
        "1e3",
        "64",
        "+",
        "-",
        "*",
        "/",
        "**",
        "(",
        ")",
        "sin(",
        "exp(",
        "log(",
        "sqrt(",
        "abs(",
        "pi",
        "E",
        ",",
        " ",
        ".",
        "__",
        "[",
        "]",
        "'",
    ]
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=80))
def test_random_text(text):
    _check_outcome(text)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(alphabet=ALPHABET, max_size=60))
def test_random_expression_characters(text):
    _check_outcome(text)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(TOKENS, max_size=40).map("".join))
def test_random_token_strings(text):
    _check_outcome(text)
