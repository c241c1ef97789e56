"""Every bad input is refused with one ScenarioError line naming the file, the key and why.

Each file case starts from the text of paper-example-1.toml and changes one thing.
"""

from __future__ import annotations

import re

import pytest
import sympy as sp

import mtnftc
from mtnftc import (
    ActuatorFaults,
    Controller,
    ExternalFault,
    Funnel,
    LockInPlace,
    Mode,
    PeriodicSwitching,
    Plant,
    Reference,
    Scenario,
    ScenarioError,
    ScheduledSwitching,
    SimulationOptions,
    load_scenario,
)


def sub(old, new, count=1):
    """A change of the file text: ``old`` (which must occur ``count`` times) becomes ``new``."""

    def change(text):
        assert text.count(old) == count, old
        return text.replace(old, new)

    return change


def regex(pattern, new):
    def change(text):
        out, n = re.subn(pattern, new, text, flags=re.S)
        assert n == 1, pattern
        return out

    return change


def append(extra):
    """Add lines at the end (inside the last table, [simulation])."""
    return lambda text: text + "\n" + extra + "\n"


def prepend(extra):
    """Add lines at the top level."""
    return lambda text: extra + "\n" + text


NO_MODES = regex(r"\[\[plant\.modes\]\]   # mode 1.*?(?=\[plant\.external_fault\])", "")
NO_FAULTS = regex(r"\[\[actuators\.faults\]\].*?(?=\[reference\])", "")


def _with_x0_line(text, line):
    return text.replace("x0 = [0.01, 0.1, 0.1]", "x0 = [0.01, 0.1, 0.1]\n" + line)


# (id, change of the text, key path in the message, reason keyword)
FILE_CASES = [
    # types
    ("xi0-string", sub("xi_0 = 3.0", 'xi_0 = "3.0"'), "funnel.xi_0", "expected a number"),
    ("xi0-bool", sub("xi_0 = 3.0", "xi_0 = true"), "funnel.xi_0", "expected a number"),
    ("xi0-array", sub("xi_0 = 3.0", "xi_0 = [3.0]"), "funnel.xi_0", "expected a number"),
    ("xi0-table", sub("xi_0 = 3.0", "xi_0 = {v = 3.0}"), "funnel.xi_0", "expected a number"),
    ("xi0-date", sub("xi_0 = 3.0", "xi_0 = 1979-05-27"), "funnel.xi_0", "expected a number"),
    (
        "mu-element-string",
        sub("mu = [15, 8, 5]", 'mu = [15, "8", 5]'),
        "controller.mu[1]",
        "expected a number",
    ),
    (
        "mu-element-bool",
        sub("mu = [15, 8, 5]", "mu = [15, 8, false]"),
        "controller.mu[2]",
        "expected a number",
    ),
    ("mu-scalar", sub("mu = [15, 8, 5]", "mu = 15"), "controller.mu", "expected a list"),
    ("x0-string", sub("x0 = [0.01, 0.1, 0.1]", 'x0 = "0"'), "plant.x0", "expected a list"),
    (
        "hbar-string",
        sub("hbar = [4, 2]", 'hbar = ["4", 2]'),
        "plant.modes[0].hbar[0]",
        "expected a number",
    ),
    ("order-string", sub("order = 2", 'order = "2"'), "controller.mtn.order", "integer"),
    ("order-float", sub("order = 2", "order = 2.5"), "controller.mtn.order", "integer"),
    (
        "actuator-float",
        sub("actuator = 1\n", "actuator = 1.5\n"),
        "actuators.faults[0].actuator",
        "integer",
    ),
    (
        "fault-aware-int",
        sub("fault_aware = true", "fault_aware = 1"),
        "controller.fault_aware",
        "true or false",
    ),
    (
        "kind-int",
        sub('kind = "lock_in_place"', "kind = 2"),
        "actuators.faults[1].kind",
        "expected a string",
    ),
    ("method-int", append("method = 3"), "simulation.method", "must be one of"),
    (
        "funnel-not-table",
        lambda t: "funnel = 3\n" + regex(r"\[funnel\].*?(?=\[controller\])", "")(t),
        "funnel",
        "expected a table",
    ),
    (
        "modes-not-tables",
        lambda t: _with_x0_line(NO_MODES(t), "modes = 3"),
        "plant.modes",
        "array of tables",
    ),
    (
        "faults-not-tables",
        lambda t: NO_FAULTS(t).replace("rho = [1, 1]", "faults = [1]"),
        "actuators.faults[0]",
        "expected a table",
    ),
    (
        "y_d-number-list",
        sub('y_d = "0.5*(sin(0.5*t) + sin(0.25*t))"', "y_d = [1]"),
        "reference.y_d",
        "expected an expression",
    ),
    ("name-int", sub('name = "paper-example-1"', "name = 1"), "name", "expected a string"),
    ("name-newline", sub('name = "paper-example-1"', 'name = "a\\nb"'), "name", "single line"),
    # unknown and missing keys
    ("unknown-top", prepend("colour = 1"), "", "unknown key 'colour' (allowed: plant"),
    ("unknown-funnel", sub("a = 1.0\n", "a = 1.0\nb = 2.0\n"), "funnel", "allowed: xi_0"),
    ("unknown-mode", sub("hbar = [4, 2]", "hbar = [4, 2]\nk = 1"), "plant.modes[0]", "allowed: h"),
    (
        "unknown-fault",
        sub("w = 0.5", "w = 0.5\nvalue = 1"),
        "actuators.faults[0]",
        "allowed: kind",
    ),
    (
        "unknown-mtn",
        sub('inputs = "errors"', 'inputs = "errors"\nlayers = 2'),
        "controller.mtn",
        "allowed: basis",
    ),
    (
        "unknown-simulation",
        sub("output_dt = 0.01", "output_dt = 0.01\nstep = 1"),
        "simulation",
        "allowed: t_final",
    ),
    (
        "unknown-switching",
        sub("dwell = 4.0", "dwell = 4.0\nseed = 1"),
        "switching",
        "allowed: kind",
    ),
    ("missing-a", sub("a = 1.0\n", ""), "funnel.a", "missing required key"),
    ("missing-x0", sub("x0 = [0.01, 0.1, 0.1]\n", ""), "plant.x0", "missing required key"),
    (
        "missing-l",
        sub('l = ["0.2*x1*cos(x1)", "0.1*x1*x2**2", "0.1*x2**2*x3"]\n', ""),
        "plant.modes[1].l",
        "missing required key",
    ),
    (
        "missing-h",
        sub('h = ["0.1*sin(x1) + 1", "1"]\n', ""),
        "plant.modes[1].h",
        "missing required key",
    ),
    ("missing-q_m", sub("q_m = 0.8\n", ""), "controller.q_m", "missing required key"),
    (
        "missing-reference",
        regex(r"\[reference\].*?(?=\[funnel\])", ""),
        "reference",
        "missing required key",
    ),
    ("missing-kind", sub('kind = "periodic"\n', ""), "switching.kind", "missing required key"),
    ("missing-w", sub("w = 0.5\n", ""), "actuators.faults[0].w", "missing required key"),
    ("missing-E", sub('E = "x1*x2*x3"\n', ""), "plant.external_fault.E", "missing required key"),
    (
        "empty-modes",
        lambda t: _with_x0_line(NO_MODES(t), "modes = []"),
        "plant.modes",
        "at least one mode",
    ),
    # bad values
    ("xi0-below-xi_inf", sub("xi_0 = 3.0", "xi_0 = 0.2"), "funnel.xi_0", "xi_inf"),
    ("xi0-nan", sub("xi_0 = 3.0", "xi_0 = nan"), "funnel.xi_0", "finite"),
    ("xi_inf-inf", sub("xi_inf = 0.2", "xi_inf = inf"), "funnel.xi_inf", "finite"),
    ("xi0-huge-float", sub("xi_0 = 3.0", "xi_0 = 1e400"), "funnel.xi_0", "finite"),
    ("xi0-huge-int", sub("xi_0 = 3.0", "xi_0 = 1" + "0" * 400), "funnel.xi_0", "finite"),
    ("xi_inf-zero", sub("xi_inf = 0.2", "xi_inf = 0.0"), "funnel.xi_inf", "> 0"),
    ("a-zero", sub("a = 1.0\n", "a = 0.0\n"), "funnel.a", "> 0"),
    ("a-negative", sub("a = 1.0\n", "a = -1.0\n"), "funnel.a", "> 0"),
    ("s_min-zero", sub("s_min = 0.8", "s_min = 0"), "funnel.s_min", "> 0"),
    ("s_max-negative", sub("s_max = 1.0", "s_max = -1.0"), "funnel.s_max", "> 0"),
    ("q_m-zero", sub("q_m = 0.8", "q_m = 0"), "controller.q_m", "> 0"),
    ("q_m-negative", sub("q_m = 0.8", "q_m = -0.8"), "controller.q_m", "> 0"),
    ("c-zero", sub("c = [1, 1, 1]", "c = [1, 0, 1]"), "controller.c[1]", "> 0"),
    ("mu-negative", sub("mu = [15, 8, 5]", "mu = [15, -8, 5]"), "controller.mu[1]", "> 0"),
    (
        "Lambda-zero",
        sub("Lambda = [1, 1, 1]", "Lambda = [1, 1, 0]"),
        "controller.Lambda[2]",
        "> 0",
    ),
    ("c_F-zero", sub("c_F = 1.0", "c_F = 0.0"), "controller.c_F", "> 0"),
    ("Lambda_F-negative", sub("Lambda_F = 1.0", "Lambda_F = -1.0"), "controller.Lambda_F", "> 0"),
    (
        "betahat0-negative",
        sub("betahat0 = [0, 0, 0]", "betahat0 = [0, -1, 0]"),
        "controller.betahat0[1]",
        ">= 0",
    ),
    ("w-zero", sub("w = 0.5", "w = 0.0"), "actuators.faults[0].w", "(0, 1]"),
    ("w-above-one", sub("w = 0.5", "w = 1.5"), "actuators.faults[0].w", "(0, 1]"),
    ("w-nan", sub("w = 0.5", "w = nan"), "actuators.faults[0].w", "finite"),
    ("rho-zero", sub("rho = [1, 1]", "rho = [1, 0]"), "actuators.rho[1]", "> 0"),
    ("rho-negative", sub("rho = [1, 1]", "rho = [-1, 1]"), "actuators.rho[0]", "> 0"),
    (
        "fault-time-negative",
        sub("time = 15.0\nw", "time = -1.0\nw"),
        "actuators.faults[0].time",
        ">= 0",
    ),
    (
        "fault-time-nan",
        sub("time = 15.0\nw", "time = nan\nw"),
        "actuators.faults[0].time",
        "finite",
    ),
    ("lock-value-inf", sub("value = 10.0", "value = -inf"), "actuators.faults[1].value", "finite"),
    (
        "external-time-negative",
        sub("time = 25.0", "time = -25.0"),
        "plant.external_fault.time",
        ">= 0",
    ),
    ("t_final-zero", sub("t_final = 50.0", "t_final = 0.0"), "simulation.t_final", "> 0"),
    ("t_final-negative", sub("t_final = 50.0", "t_final = -5.0"), "simulation.t_final", "> 0"),
    ("rtol-one", sub("rtol = 1e-6", "rtol = 1.0"), "simulation.rtol", "< 1"),
    ("output_dt-zero", sub("output_dt = 0.01", "output_dt = 0"), "simulation.output_dt", "> 0"),
    ("method-unknown", append('method = "Euler"'), "simulation.method", "must be one of"),
    ("dwell-zero", sub("dwell = 4.0", "dwell = 0.0"), "switching.dwell", "> 0"),
    ("dwell-negative", sub("dwell = 4.0", "dwell = -4.0"), "switching.dwell", "> 0"),
    ("dwell-tiny", sub("dwell = 4.0", "dwell = 1e-7"), "switching.dwell", "switches"),
    ("order-zero", sub("order = 2", "order = 0"), "controller.mtn.order", ">= 1"),
    ("order-huge", sub("order = 2", "order = 1000"), "controller.mtn.order", "<= 12"),
    (
        "basis-unknown",
        sub('basis = "pure"', 'basis = "mixed"'),
        "controller.mtn.basis",
        "must be one of",
    ),
    (
        "inputs-unknown",
        sub('inputs = "errors"', 'inputs = "x"'),
        "controller.mtn.inputs",
        "must be one of",
    ),
    (
        "fault-kind-unknown",
        sub('kind = "lock_in_place"', 'kind = "jammed"'),
        "actuators.faults[1].kind",
        "lock_in_place",
    ),
    (
        "switching-kind-unknown",
        sub('kind = "periodic"', 'kind = "chaotic"'),
        "switching.kind",
        "periodic",
    ),
    # dimensions
    (
        "mode-missing-function",
        sub(
            'l = ["0.1*x1*sin(x1)", "0.2*x1**2*x2", "0.2*x2*x3**2"]',
            'l = ["0.1*x1*sin(x1)", "0.2*x1**2*x2"]',
        ),
        "plant.modes[0].h",
        "l has 2",
    ),
    (
        "h-wrong-length",
        sub('h = ["0.1*cos(x1) + 0.8", "1"]', 'h = ["0.1*cos(x1) + 0.8"]'),
        "plant.modes[0].h",
        "expected n - 1 = 2",
    ),
    (
        "hbar-too-many",
        sub("hbar = [4, 2]", "hbar = [4, 2, 1]"),
        "plant.modes[1].hbar",
        "modes[0].hbar has 3",
    ),
    ("hbar-too-few", sub("hbar = [2, 1]", "hbar = [2]"), "plant.modes[1].hbar", "input gains"),
    ("rho-too-many", sub("rho = [1, 1]", "rho = [1, 1, 1]"), "actuators.rho", "3 actuators"),
    (
        "fault-actuator-missing",
        sub("actuator = 2", "actuator = 3"),
        "actuators.faults[1].actuator",
        "does not exist",
    ),
    (
        "fault-actuator-zero",
        sub("actuator = 2", "actuator = 0"),
        "actuators.faults[1].actuator",
        ">= 1",
    ),
    ("sequence-mode-3", sub("sequence = [1, 2]", "sequence = [1, 3]"), "switching", "mode 3"),
    (
        "sequence-mode-0",
        sub("sequence = [1, 2]", "sequence = [0, 1]"),
        "switching.sequence[0]",
        ">= 1",
    ),
    (
        "schedule-mode-3",
        regex(
            r'kind = "periodic"\ndwell = 4.0\nsequence = \[1, 2\]',
            'kind = "schedule"\ntimes = [0, 10]\nmodes = [1, 3]',
        ),
        "switching",
        "mode 3",
    ),
    (
        "schedule-lengths",
        regex(
            r'kind = "periodic"\ndwell = 4.0\nsequence = \[1, 2\]',
            'kind = "schedule"\ntimes = [0, 10]\nmodes = [1]',
        ),
        "switching.modes",
        "expected 2 values",
    ),
    (
        "schedule-start",
        regex(
            r'kind = "periodic"\ndwell = 4.0\nsequence = \[1, 2\]',
            'kind = "schedule"\ntimes = [1, 10]\nmodes = [1, 2]',
        ),
        "switching.times[0]",
        "start at 0",
    ),
    (
        "random-dwell-order",
        regex(
            r'kind = "periodic"\ndwell = 4.0\nsequence = \[1, 2\]',
            'kind = "random"\nmin_dwell = 3\nmax_dwell = 1\nseed = 1',
        ),
        "switching.max_dwell",
        "min_dwell",
    ),
    (
        "random-initial-mode",
        regex(
            r'kind = "periodic"\ndwell = 4.0\nsequence = \[1, 2\]',
            'kind = "random"\nmin_dwell = 1\nmax_dwell = 2\nseed = 1\ninitial_mode = 3',
        ),
        "switching.initial_mode",
        "does not exist",
    ),
    ("mu-too-short", sub("mu = [15, 8, 5]", "mu = [15, 8]"), "controller.mu", "3 gains"),
    ("c-too-short", sub("c = [1, 1, 1]", "c = [1, 1]"), "controller.c", "expected 3 values"),
    (
        "x0-too-short",
        sub("x0 = [0.01, 0.1, 0.1]", "x0 = [0.01, 0.1]"),
        "plant.x0",
        "expected 3 values",
    ),
    (
        "betahat0-too-long",
        sub("betahat0 = [0, 0, 0]", "betahat0 = [0, 0, 0, 0]"),
        "controller.betahat0",
        "expected 3 values",
    ),
    # the set-up itself
    (
        "initial-error-outside",
        sub("x0 = [0.01, 0.1, 0.1]", "x0 = [3.5, 0.1, 0.1]"),
        "plant.x0[0]",
        "outside the funnel",
    ),
    (
        "initial-error-below",
        sub("x0 = [0.01, 0.1, 0.1]", "x0 = [-2.5, 0.1, 0.1]"),
        "plant.x0[0]",
        "outside the funnel",
    ),
    (
        "all-locked",
        sub(
            'kind = "loss_of_effectiveness"\ntime = 15.0\nw = 0.5',
            'kind = "lock_in_place"\ntime = 15.0\nvalue = 0.5',
        ),
        "actuators.faults",
        "every actuator is locked",
    ),
    (
        "h-prime-zero-after-fault",
        sub("hbar = [2, 1]", "hbar = [0, 1]"),
        "actuators.faults",
        "h'_(n,2) = 0",
    ),
    (
        "h-prime-zero-healthy",
        sub("hbar = [4, 2]", "hbar = [0, 0]"),
        "plant.modes[0].hbar",
        "h'_(n,1) = 0",
    ),
    ("h-prime-negative", sub("hbar = [4, 2]", "hbar = [-4, 2]"), "plant.modes[0].hbar", "<= 0"),
    (
        "h-zero",
        sub('h = ["0.1*cos(x1) + 0.8", "1"]', 'h = ["0.1*cos(x1) + 0.8", "0"]'),
        "plant.modes[0].h[1]",
        "Assumption 1",
    ),
    (
        "l-not-zero-at-origin",
        sub('"0.1*x1*sin(x1)"', '"0.1*x1*sin(x1) + 1"'),
        "plant.modes[0].l[0]",
        "l_i(0) = 0",
    ),
    # expressions
    (
        "l-unknown-name",
        sub('"0.1*x1*sin(x1)"', '"0.1*y*sin(x1)"'),
        "plant.modes[0].l[0]",
        "unknown name",
    ),
    (
        "l-later-state",
        sub('"0.1*x1*sin(x1)"', '"0.1*x2"'),
        "plant.modes[0].l[0]",
        "unknown name 'x2'",
    ),
    (
        "l-unknown-function",
        sub('"0.1*x1*sin(x1)"', '"0.1*x1*sinc(x1)"'),
        "plant.modes[0].l[0]",
        "unknown function",
    ),
    ("l-attribute", sub('"0.1*x1*sin(x1)"', '"x1.real"'), "plant.modes[0].l[0]", "attribute"),
    (
        "l-injection",
        sub('"0.1*x1*sin(x1)"', '''"__import__('os').system('echo pwned')"'''),
        "plant.modes[0].l[0]",
        "not allowed",
    ),
    (
        "l-class-escape",
        sub('"0.1*x1*sin(x1)"', '"().__class__"'),
        "plant.modes[0].l[0]",
        "not allowed",
    ),
    (
        "l-lambda",
        sub('"0.1*x1*sin(x1)"', '"(lambda: x1)()"'),
        "plant.modes[0].l[0]",
        "not allowed",
    ),
    ("l-subscript", sub('"0.1*x1*sin(x1)"', '"x1[0]"'), "plant.modes[0].l[0]", "subscripts"),
    ("l-exponent", sub('"0.1*x1*sin(x1)"', '"x1**1000"'), "plant.modes[0].l[0]", "exceeds"),
    (
        "l-merged-exponent",
        sub('"0.1*x1*sin(x1)"', '"((x1**8)**8)**8"'),
        "plant.modes[0].l[0]",
        "exceeds",
    ),
    (
        "l-nesting",
        sub('"0.1*x1*sin(x1)"', '"' + "sin(" * 50 + "x1" + ")" * 50 + '"'),
        "plant.modes[0].l[0]",
        "nested",
    ),
    (
        "l-division-by-zero",
        sub('"0.1*x1*sin(x1)"', '"x1/0"'),
        "plant.modes[0].l[0]",
        "division by zero",
    ),
    (
        "l-division-by-zero-expr",
        sub('"0.1*x1*sin(x1)"', '"x1/(1 - 1.0)"'),
        "plant.modes[0].l[0]",
        "division by zero",
    ),
    (
        "l-huge-literal",
        sub('"0.1*x1*sin(x1)"', '"1' + "0" * 30 + '*x1"'),
        "plant.modes[0].l[0]",
        "too large",
    ),
    (
        "l-string-literal",
        sub('"0.1*x1*sin(x1)"', '''"x1*'a'"'''),
        "plant.modes[0].l[0]",
        "not allowed",
    ),
    ("l-keyword-arg", sub('"0.1*x1*sin(x1)"', '"sin(x=x1)"'), "plant.modes[0].l[0]", "keyword"),
    ("l-empty", sub('"0.1*x1*sin(x1)"', '""'), "plant.modes[0].l[0]", "empty"),
    ("l-bool", sub('"0.1*x1*sin(x1)"', "true"), "plant.modes[0].l[0]", "boolean"),
    (
        "l-multiline",
        sub('"0.1*x1*sin(x1)"', '"""0.1*x1\n+ ; sin(x1)"""'),
        "plant.modes[0].l[0]",
        "cannot parse",
    ),
    ("E-syntax", sub('E = "x1*x2*x3"', 'E = "x1*"'), "plant.external_fault.E", "cannot parse"),
    (
        "E-unknown",
        sub('E = "x1*x2*x3"', 'E = "x1*x4"'),
        "plant.external_fault.E",
        "unknown name 'x4'",
    ),
    (
        "y_d-state",
        sub('"0.5*(sin(0.5*t) + sin(0.25*t))"', '"sin(x1)"'),
        "reference.y_d",
        "unknown name 'x1'",
    ),
    (
        "y_d-complex",
        sub('"0.5*(sin(0.5*t) + sin(0.25*t))"', '"sqrt(-1)*t"'),
        "reference.y_d",
        "real",
    ),
    (
        "y_d-overflow",
        sub('"0.5*(sin(0.5*t) + sin(0.25*t))"', '"exp(1000)*t"'),
        "reference.y_d",
        "finite",
    ),
]


def _ids(cases):
    return [c[0] for c in cases]


def assert_one_line_error(info, source, key, word):
    message = str(info.value)
    assert "\n" not in message and "\r" not in message, message
    assert source in message, message
    assert key in message, message
    assert word in message, message
    return message


@pytest.mark.parametrize(("case", "change", "key", "word"), FILE_CASES, ids=_ids(FILE_CASES))
def test_file_case(case, change, key, word, tmp_path, example1_text):
    path = tmp_path / f"bad-{case}.toml"
    path.write_text(change(example1_text), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = assert_one_line_error(info, path.name, key, word)
    # the key path comes right after the file, as "file: key: reason"
    assert f"{path}: {key}" in message


def test_the_unchanged_text_loads(tmp_path, example1_text):
    path = tmp_path / "good.toml"
    path.write_text(example1_text, encoding="utf-8")
    assert load_scenario(path).name == "paper-example-1"


@pytest.mark.parametrize(
    ("case", "content", "word"),
    [
        ("empty", b"", "empty"),
        ("blank", b"  \n\t\n", "empty"),
        ("binary", b"\x00\x01\x02TOML", "binary"),
        ("not-utf8", b'name = "\xff\xfe"\n', "UTF-8"),
        ("latin1", 'name = "café"\n'.encode("latin-1"), "UTF-8"),
        ("invalid-toml", b"[plant\nx0 = 1\n", "invalid TOML"),
        ("invalid-toml-value", b"x = = 1\n", "invalid TOML"),
        ("duplicate-key", b"name = 'a'\nname = 'b'\n", "invalid TOML"),
        ("only-comments", b"# nothing\n", "plant: missing required key"),
        ("array-of-junk", b"plant = [1, 2]\n", "expected a table"),
    ],
)
def test_bad_files(case, content, word, tmp_path):
    path = tmp_path / f"{case}.toml"
    path.write_bytes(content)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert_one_line_error(info, path.name, "", word)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "nowhere.toml")
    assert_one_line_error(info, "nowhere.toml", "", "no such file")
    assert "paper-example-1" in str(info.value)  # lists the built-ins
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path)
    assert_one_line_error(info, str(tmp_path), "", "not a regular file")


def test_too_large_file(tmp_path):
    path = tmp_path / "big.toml"
    path.write_bytes(b"# " + b"x" * 1_100_000 + b"\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert_one_line_error(info, "big.toml", "", "larger than")


def test_file_name_with_newline(tmp_path):
    path = tmp_path / "odd\nname.toml"
    path.write_bytes(b"")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert_one_line_error(info, "odd\\nname.toml", "", "empty")


SET_CASES = [
    ("funnel.a=0", "funnel.a", "> 0"),
    ("funnel.a=abc", "funnel.a", "expected a number"),
    ('funnel.a="1.0"', "funnel.a", "expected a number"),
    ("funnel.a=true", "funnel.a", "expected a number"),
    ("funnel.xi_0=nan", "funnel.xi_0", "finite"),
    ("funnel.xi_0=inf", "funnel.xi_0", "finite"),
    ("funnel.xi_0=0.1", "funnel.xi_0", "xi_inf"),
    ("controller.mu=[1, 2]", "controller.mu", "3 gains"),
    ("controller.mu=[1, 2, 'x']", "controller.mu[2]", "expected a number"),
    ("controller.mu[1]=-3", "controller.mu[1]", "> 0"),
    ("controller.mu[7]=1", "controller.mu[7]", "index out of range"),
    ("controller.mtn.order=99", "controller.mtn.order", "<= 12"),
    ("switching.sequence=[1, 0]", "switching.sequence[1]", ">= 1"),
    ("switching.sequence=[3]", "switching", "mode 3"),
    ("actuators.faults[0].time=-1", "actuators.faults[0].time", ">= 0"),
    ("actuators.faults[0].actuator=5", "actuators.faults[0].actuator", "does not exist"),
    ("actuators.faults[5].time=1", "actuators.faults[5].time", "index out of range"),
    ("plant.modes[0].l[0]=__import__('os').system('x')", "plant.modes[0].l[0]", "not allowed"),
    ("plant.modes[0].l[0]=x1/0", "plant.modes[0].l[0]", "division by zero"),
    ("plant.modes[0].l[0]=x1**99", "plant.modes[0].l[0]", "exceeds"),
    ("plant.modes[1].hbar=[1]", "plant.modes[1].hbar", "input gains"),
    ("plant.x0[0]=9", "plant.x0[0]", "outside the funnel"),
    ("reference.y_d=sin(q)", "reference.y_d", "unknown name"),
    ("simulation.t_final=0", "simulation.t_final", "> 0"),
    ("simulation.colour=1", "simulation", "unknown key 'colour'"),
    ("funnel=3", "funnel", "expected a table"),
    ("funnel.a.b=1", "funnel.a.b", "not a table"),
    ("funnel.a[0]=1", "funnel.a[0]", "index out of range"),
    ("funnel..a=1", "funnel..a", "not a valid key path"),  # one grammar (_keypath.py)
    ("no-equals-sign", "", "KEY=VALUE"),
    ("=1", "", "KEY=VALUE"),
    ("[0]=1", "[0]", "not a valid key path"),
    ("funnel.a[x]=1", "funnel.a[x]", "not a valid key path"),
    ("fun\nnel.a=1", "fun\\nnel.a", "not a valid key path"),
    ('name="a\\nb"', "name", "single line"),
]


@pytest.mark.parametrize(("override", "key", "word"), SET_CASES, ids=[c[0] for c in SET_CASES])
def test_set_case(override, key, word, tmp_path, example1_text):
    path = tmp_path / "base.toml"
    path.write_text(example1_text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, [override])
    message = assert_one_line_error(info, path.name, key, word)
    assert "--set" in message


def test_set_on_non_string():
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        mtnftc.apply_overrides({}, [3])


def _mode(**kw):
    args = {"h": ("1",), "l": ("0", "0"), "hbar": (1.0,)}
    args.update(kw)
    return Mode(**args)


def _scenario(**kw):
    parts = {
        "name": "api",
        "plant": Plant(modes=(_mode(),), x0=(0.0, 0.0)),
        "actuators": ActuatorFaults(rho=(1.0,)),
        "reference": Reference("0.1*sin(t)"),
        "funnel": Funnel(1.0, 0.1, 1.0, 1.0, 1.0),
        "controller": Controller(q_m=1.0, mu=(1.0, 1.0), c=1.0, Lambda=1.0),
        "switching": PeriodicSwitching(dwell=1.0, sequence=(1,)),
    }
    parts.update(kw)
    return Scenario(**parts)


x1s = sp.Symbol("x1")
API_CASES = [
    ("mode-n1", lambda: Mode(h=(), l=("0",), hbar=(1.0,)), "l", "n >= 2"),
    ("mode-l-string", lambda: Mode(h=("1",), l="x1", hbar=(1.0,)), "l", "list"),
    ("mode-h-count", lambda: _mode(h=("1", "1")), "h", "expected n - 1 = 1"),
    ("mode-l0", lambda: _mode(l=("1", "0")), "l[0]", "l_i(0) = 0"),
    ("mode-h-unknown", lambda: _mode(h=("x2",)), "h[0]", "unknown name 'x2'"),
    ("mode-h-negative", lambda: _mode(h=("-2 + x1",)), "h[0]", "Assumption 1"),
    ("mode-hbar-empty", lambda: _mode(hbar=()), "hbar", "at least one"),
    ("mode-hbar-nan", lambda: _mode(hbar=(float("nan"),)), "hbar[0]", "finite"),
    ("mode-sympy-foreign", lambda: _mode(l=(sp.Symbol("y"), 0)), "l[0]", "depends on y"),
    (
        "mode-sympy-undefined",
        lambda: _mode(l=(sp.Function("f")(x1s), 0)),
        "l[0]",
        "undefined function",
    ),
    ("mode-sympy-complex", lambda: _mode(l=(sp.I * x1s, 0)), "l[0]", "not finite and real"),
    ("mode-sympy-relational", lambda: _mode(l=(sp.Eq(x1s, 0), 0)), "l[0]", "scalar expression"),
    ("plant-no-modes", lambda: Plant(modes=(), x0=(0.0, 0.0)), "modes", "at least one"),
    ("plant-not-mode", lambda: Plant(modes=("m",), x0=(0.0, 0.0)), "modes[0]", "Mode"),
    ("plant-x0", lambda: Plant(modes=(_mode(),), x0=(0.0,)), "x0", "expected 2 values"),
    (
        "plant-n-mismatch",
        lambda: Plant(modes=(_mode(), _mode(h=("1", "1"), l=("0",) * 3)), x0=(0.0, 0.0)),
        "modes[1].l",
        "n = 3",
    ),
    (
        "plant-p-mismatch",
        lambda: Plant(modes=(_mode(), _mode(hbar=(1.0, 2.0))), x0=(0.0, 0.0)),
        "modes[1].hbar",
        "input gains",
    ),
    (
        "plant-external",
        lambda: Plant(modes=(_mode(),), x0=(0, 0), external_fault=ExternalFault("x3", 1.0)),
        "external_fault.E",
        "unknown name 'x3'",
    ),
    ("external-time", lambda: ExternalFault("x1", -1.0), "time", ">= 0"),
    ("reference-name", lambda: Reference("x1"), "y_d", "unknown name"),
    ("reference-type", lambda: Reference(None), "y_d", "expected an expression"),
    ("options-t_final", lambda: SimulationOptions(t_final=0.0), "t_final", "> 0"),
    ("options-method", lambda: SimulationOptions(method="Euler"), "method", "one of"),
    ("options-rtol", lambda: SimulationOptions(rtol=1e-20), "rtol", ">= 1e-13"),
    ("options-max_steps", lambda: SimulationOptions(max_steps=0), "max_steps", ">= 1"),
    ("scenario-part-type", lambda: _scenario(funnel="funnel"), "funnel", "expected a Funnel"),
    (
        "scenario-actuators",
        lambda: _scenario(actuators=ActuatorFaults(rho=(1.0, 1.0))),
        "actuators.rho",
        "2 actuators",
    ),
    (
        "scenario-mu",
        lambda: _scenario(controller=Controller(q_m=1.0, mu=(1, 1, 1), c=1, Lambda=1)),
        "controller.mu",
        "expected 2 gains",
    ),
    (
        "scenario-switching",
        lambda: _scenario(switching=ScheduledSwitching((0.0, 1.0), (1, 2))),
        "switching",
        "mode 2",
    ),
    (
        "scenario-outside",
        lambda: _scenario(reference=Reference("2 + t")),
        "plant.x0[0]",
        "outside the funnel",
    ),
    (
        "scenario-locked",
        lambda: _scenario(
            actuators=ActuatorFaults(rho=(1.0,), faults=(LockInPlace(1, 2.0, 0.0),))
        ),
        "actuators.faults",
        "locked",
    ),
    (
        "scenario-switches",
        lambda: _scenario(switching=PeriodicSwitching(1e-6, (1,))),
        "switching.dwell",
        "switches",
    ),
]


@pytest.mark.parametrize(("case", "make", "key", "word"), API_CASES, ids=_ids(API_CASES))
def test_api_case(case, make, key, word):
    with pytest.raises(ScenarioError) as info:
        make()
    assert info.value.key == key
    assert word in info.value.reason
    assert "\n" not in str(info.value)


def test_api_scenario_is_valid_when_unchanged():
    sc = _scenario()
    assert sc.n == 2 and sc.p == 1 and sc.s == 1


@pytest.mark.parametrize("name", ["x" * 5000 + ".toml", "a\x00b.toml"])
def test_unreadable_names(name):
    with pytest.raises(ScenarioError) as info:
        load_scenario(name)
    message = str(info.value)
    assert "\n" not in message and len(message) < 500
    assert "cannot read" in message or "no such file" in message
