"""Reliability III: input that was accepted but unusable, and exports that were not checked.

| case | before | now | test |
|---|---|---|---|
| state condition `x1 > x1`, `0*x1 > 0`, `sin(x2)**2 + cos(x2)**2 >= 1`, `1 > 0` | accepted; both engines end as `zeno` at t = 0 (with `min_dwell = 0.1` the mode flips every 0.1 s) | one line naming `switching.regions[i].when`: its sides differ by a constant (SymPy-simplified), the region would hold always or never | `test_a_constant_condition_is_refused_naming_its_key` |
| C export of a `y_d` with `sqrt(2)`, `log(2)`, `log(10)`, `pi/2`, `1/pi`, ... | `M_SQRT2`, `M_LN2`, `M_LN10`, `M_PI_2`, ... in the code: no build under `-std=c99` | each constant of SymPy's `get_math_macros()` printed as its double (`repr`): builds with `-Werror`, agrees with `ClosedLoop.law` to 1e-13 | `test_c_export_of_every_macro_constant_compiles_and_agrees_with_the_law` |
| export of a controller whose sampled loop fails at the export's T | written, exit 0; nothing says the sampled loop diverges | simulated sampled at T first: a failed run refused (exit 2, one line naming `sample_time`, nothing written) unless `--force` (then a warning); the verdict in `export.json` and on stdout | `test_export_refuses_a_controller_whose_sampled_loop_fails`, `test_a_passing_sampled_check_is_recorded`, `test_the_sampled_check_uses_the_exports_sample_time` |
| export prefix `json`, `random`, `os`, `typing` | accepted: `json.py` shadows the standard library beside it | refused (`prefix: ...`, exit 2); a scenario named so gets `mtn_json` by default | `test_a_prefix_naming_a_standard_library_module_is_refused`, `test_a_scenario_named_as_a_module_gets_a_safe_default_prefix` |
| bias or lock value `1e308`, `lock_estimate_error = 1.7e308`, `rho = [1e308, 1]` | validated, a NumPy overflow warning leaked, an infinite locked sum (or `h'`) | one line naming the key: `abs(value)` at most the largest double / (p max hbar); `h'` (8) finite | `test_an_unusable_number_is_refused_when_the_scenario_is_read` |
| `quantisation = 1e-320` or `1e-305`; `noise = 1e308` | accepted; the reading `q floor(x / q + 1/2)` overflows | refused: a step normal and at least (divergence_bound + 6.66 noise) / the largest double; the noisy reading finite | same |
| `controller.c = 1e-200` or `1e200`; `c_F = 1e-160` or `1e154`; `q_m`, `funnel.xi_inf` subnormal | accepted; `2 c^2` underflows to 0 (or overflows) and the laws divide by it | refused: `2 c^2`, `c_F^2`, `2 c_F^2` and their reciprocals normal doubles (c in [1.055e-154, 4.74e153]); divisors normal | same, and `test_the_bounds_are_where_the_formulas_need_them` |
| `implementation.noise_seed` without `noise` (also `= 0`) | accepted silently | refused: it seeds nothing | same |
| sampled run whose first update jumps far beyond T (demo-4state with `x4(0) = 10` fails from 1e-5 to 1e-2 s) | no word before the run | `SampleTimeWarning` from `simulate`, one `mtnftc: warning:` line before `mtnftc run` runs, when the first held update's command change, held one sample, moves the last state more than 10 `abs(z_n)`; none for both paper examples at 100 Hz | `test_a_sampled_run_whose_first_sample_overshoots_warns_before_it_runs`, `test_the_reach_is_the_held_change_over_one_sample_in_units_of_z_n`, `test_the_paper_examples_at_100_hz_do_not_warn`, `test_mtnftc_run_prints_the_warning_before_the_run` |

Each row's test fails without its fix (checked by reverting the fix).
"""  # noqa: E501 (the table's rows)

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
from sympy.printing.c import get_math_macros
from test_export import CController, needs_cc

import mtnftc
from mtnftc.errors import SampleTimeWarning, ScenarioError
from mtnftc.export.core import default_prefix, export, sampled_check
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.system.implementation import FIRST_SAMPLE_FACTOR
from mtnftc.system.switching import StateSwitching

# -- 1. a state condition that does not depend on the state ------------------------------


@pytest.mark.parametrize(
    "when",
    ["x1 > x1", "0*x1 > 0", "sin(x2)**2 + cos(x2)**2 >= 1", "2*x1 < x1 + x1 + 0.5", "1 > 0"],
)
def test_a_constant_condition_is_refused_naming_its_key(when, example1):
    data = scenario_to_dict(example1)
    data["switching"] = {
        "kind": "state",
        "regions": [{"mode": 2, "when": "x1 > 0.2"}, {"mode": 1, "when": when}, {"mode": 2}],
        "min_dwell": 0.1,
    }
    with pytest.raises(ScenarioError, match=r"does not depend on the state") as info:
        scenario_from_dict(data, "constant condition")
    message = str(info.value)
    assert "switching.regions[1].when" in message and "\n" not in message


def test_a_condition_that_names_the_state_still_parses():
    sw = StateSwitching(((2, "x1 - x2 > 0.2"), (2, "x2*x1 > x1*0.5"), (1, None)))
    assert sw.states_named() == {"x1", "x2"}


# -- 2. the C export of a y_d holding a constant SymPy prints as a POSIX macro -----------

MACRO_CONSTANTS = (  # one expression per macro of sympy.printing.c.get_math_macros()
    "pi/2", "pi/4", "1/pi", "2/pi", "2/sqrt(pi)", "sqrt(2)", "sqrt(2)/2",
    "log(2)", "log(10)", "1/log(2)", "E", "pi",
)  # fmt: skip


@needs_cc
def test_c_export_of_every_macro_constant_compiles_and_agrees_with_the_law(tmp_path):
    terms = " + ".join(f"atan(t + {c})" for c in MACRO_CONSTANTS)
    y_d = f"0.02*sin(t) + 0.001*({terms})"
    sc = mtnftc.load_scenario(
        "paper-example-2",
        [f"reference.y_d='{y_d}'", "controller.mtn.inputs='states+reference'"],
    )
    export(sc, "c", tmp_path, prefix="consts")
    code = (tmp_path / "consts.c").read_text(encoding="utf-8")
    assert not re.findall(r"\bM_\w+", code)
    # every macro SymPy knows was in y_d or its derivatives, before the fix
    from sympy.printing.c import C99CodePrinter

    plain = C99CodePrinter()
    printed = " ".join(plain.doprint(e) for e in sc.reference.derivatives(3))
    assert set(re.findall(r"\bM_\w+", printed)) == set(get_math_macros().values())
    lib = CController(tmp_path, "consts", sc.n, sc.p)  # -std=c99 -Wall -Wextra -Werror
    loop = ClosedLoop(sc)
    rho = np.asarray(sc.actuators.rho)
    for seg, t in zip(loop.segments()[:2], (0.37, 1.9), strict=True):
        y = np.array([float(sc.reference.evaluate(t)) + 0.03, -0.4, 0.25, 0.6, 0.35])
        _, v0, rates, _ = loop.law(t, y, seg)
        status, u, got = lib.control(t, y[:2], y[2:4], y[4], seg.mode, seg.phase)
        assert status == 0
        np.testing.assert_allclose(u, rho * v0, rtol=1e-13)
        np.testing.assert_allclose(got, rates, rtol=1e-13)


# -- 3. the export runs the sampled simulation at its sample time ------------------------

# Example 1 with the MTN on the states: continuous time completes, sampled it diverges
# (at 0.2 s with T = 0.01 s).
SAMPLED_FAILS = ["--set", "controller.mtn.inputs='states'", "--set", "simulation.t_final=0.5"]


def _export_cli(*args):
    from click.testing import CliRunner

    from mtnftc.cli import cli

    return CliRunner().invoke(cli, ["export", "paper-example-1", *args])


def test_export_refuses_a_controller_whose_sampled_loop_fails(tmp_path):
    out = tmp_path / "out"
    res = _export_cli("--lang", "c", "--out", str(out), "--sample-time", "0.01", *SAMPLED_FAILS)
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtnftc: error: sample_time: "), res.stderr
    assert "sampled simulation at T = 0.01 s: diverged" in lines[0] and "--force" in lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written
    # --force writes it, says so, and records the verdict
    res = _export_cli("--lang", "c", "--out", str(out), "--sample-time", "0.01", "--force",
                      *SAMPLED_FAILS)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "mtnftc: warning: paper-example-1: exported although the sampled" in res.stderr
    assert "sampled check: FAILED" in res.stdout
    check = json.loads((out / "export.json").read_text(encoding="utf-8"))["sampled_check"]
    assert check["passed"] is False and check["status"] == "diverged"
    assert check["sample_time"] == 0.01 and 0.0 < check["t_end"] < 0.5


def test_a_passing_sampled_check_is_recorded(tmp_path):
    out = tmp_path / "out"
    res = _export_cli("--lang", "python", "--out", str(out), "--set", "simulation.t_final=0.5")
    assert res.exit_code == 0 and res.stderr == "", res.output
    assert "sampled check: passed, the sampled simulation at T = 0.01 s: completed" in res.stdout
    check = json.loads((out / "export.json").read_text(encoding="utf-8"))["sampled_check"]
    assert check == {
        "sample_time": 0.01,
        "passed": True,
        "status": "completed",
        "message": "the run reached t_final",
        "t_end": 0.5,
        "engine": check["engine"],
    }


def test_the_sampled_check_uses_the_exports_sample_time(example1):
    """The scenario's own implementation.sample_time is replaced, its other settings kept."""
    sc = mtnftc.load_scenario(
        "paper-example-1",
        ["simulation.t_final=0.3", "implementation.sample_time=0.002",
         "implementation.measurement_delay=0.004"],
    )  # fmt: skip
    assert sampled_check(sc, 0.001).passed
    # 0.004 s is not a multiple of 0.003 s: the sampled scenario cannot be built
    check = sampled_check(sc, 0.003)
    assert check.status == "not_run" and not check.passed
    assert "measurement_delay" in check.message and check.t_end is None


@pytest.mark.parametrize("prefix", ["json", "random", "os", "typing", "math"])
def test_a_prefix_naming_a_standard_library_module_is_refused(prefix, tmp_path):
    res = _export_cli("--lang", "python", "--out", str(tmp_path / "out"), "--prefix", prefix)
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith(f"mtnftc: error: prefix: {prefix!r}"), res.stderr
    assert res.stderr.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_a_scenario_named_as_a_module_gets_a_safe_default_prefix():
    assert default_prefix("json") == "mtn_json"
    assert default_prefix("Random") == "mtn_random"
    assert default_prefix("my json") == "my_json"


# -- 4. numbers a scenario accepted but the formulas cannot use --------------------------

SAMPLED = "implementation.sample_time=0.01"
UNUSABLE = [
    # (overrides, the key named, words of the reason)
    (['actuators.faults[1]={actuator=2, kind="bias", time=15.0, value=1e308}'],
     "actuators.faults[1].value", "4.494e+307"),
    (["actuators.faults[1].value=-1e308"], "actuators.faults[1].value", "locked sum (8)"),
    (["implementation.lock_estimate_error=1.7e308"], "implementation.lock_estimate_error",
     "vbar_2 + e_2"),
    (["actuators.rho=[1e308, 1]"], "plant.modes[0].hbar", "overflows"),
    ([SAMPLED, "implementation.quantisation=1e-320"], "implementation.quantisation",
     "divergence_bound"),
    ([SAMPLED, "implementation.quantisation=1e-320", "simulation.divergence_bound=1e-300"],
     "implementation.quantisation", "subnormal"),
    ([SAMPLED, "implementation.quantisation=[1e-3, 1e-302, 1e-3]"],
     "implementation.quantisation[1]", "5.563e-301"),
    ([SAMPLED, "implementation.noise=1e308"], "implementation.noise", "overflow"),
    (["controller.c=1e-200"], "controller.c[0]", "2 c^2 = 0"),
    (["controller.c=[1.2, 1e200, 1]"], "controller.c[1]", "2 c^2 = inf"),
    (["controller.c_F=1e-160"], "controller.c_F", "[1.492e-154, 4.74e+153]"),
    (["controller.c_F=1e154"], "controller.c_F", "reciprocal"),
    (["controller.q_m=1e-320"], "controller.q_m", "smallest normal double"),
    (["funnel.xi_inf=1e-310"], "funnel.xi_inf", "gamma / xi(t)"),
    (["implementation.noise_seed=7"], "implementation.noise_seed", "implementation.noise"),
    (["implementation.noise_seed=0"], "implementation.noise_seed", "there is none"),
]  # fmt: skip


@pytest.mark.parametrize(("overrides", "key", "words"), UNUSABLE)
def test_an_unusable_number_is_refused_when_the_scenario_is_read(overrides, key, words):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NumPy overflow warning on the way
        with pytest.raises(ScenarioError) as info:
            mtnftc.load_scenario("paper-example-1", overrides)
    message = str(info.value)
    assert f": {key}: " in message and words in message, message
    assert "\n" not in message


def test_the_bounds_are_where_the_formulas_need_them():
    """Just inside each bound the scenario loads (and its numbers are finite)."""
    sc = mtnftc.load_scenario(
        "paper-example-1",
        ["controller.c=[1.06e-154, 4.7e153, 1.3]", "controller.c_F=1.5e-154",
         "actuators.faults[1].value=4.49e307", SAMPLED, "implementation.quantisation=5.6e-301"],
    )  # fmt: skip
    noisy = [SAMPLED, "implementation.noise=2.69e307", "implementation.noise_seed=7"]
    assert mtnftc.load_scenario("paper-example-1", noisy).implementation.noise_seed == 7
    assert all(np.isfinite(1.0 / (2.0 * c**2)) and 2.0 * c**2 > 0 for c in sc.controller.c)
    phase = sc.actuators.phases()[-1]
    assert all(np.isfinite(phase.locked_sum(mode.hbar)) for mode in sc.plant.modes)
    from mtnftc.system.implementation import Implementation

    with pytest.raises(ScenarioError, match="noise_seed: seeds the sensor noise"):
        Implementation(sample_time=0.01, noise_seed=3)


# -- 5. a sampled run warns when its first sample jumps beyond what T can hold ------------

# demo-4state with a large initial x4 (so z_4): it completes in continuous time, and
# sampled it fails at every sample time from 1e-5 s to 1e-2 s (diverged, or the solver
# fails on the diverging state).
LARGE_Z_N = ["plant.x0=[0.05, 0.0, 0.0, 10.0]", "simulation.t_final=0.05"]


@pytest.mark.parametrize("T", [1e-5, 1e-3])
def test_a_sampled_run_whose_first_sample_overshoots_warns_before_it_runs(T):
    sc = mtnftc.load_scenario("demo-4state", [*LARGE_Z_N, f"implementation.sample_time={T}"])
    v0_0, v0_1, m = ClosedLoop(sc).first_sample_change()
    assert v0_0 == pytest.approx(-12.3, abs=0.05) and v0_1 < -1e6 and m > FIRST_SAMPLE_FACTOR
    with pytest.warns(SampleTimeWarning, match=r"implementation.sample_time = .* is likely to"):
        result = mtnftc.simulate(sc)
    assert result.status in ("diverged", "solver_failed")  # 1e-5 s: diverged; 1e-3 s: both
    continuous = mtnftc.load_scenario("demo-4state", LARGE_Z_N)
    assert mtnftc.simulate(continuous).status == "completed"


def test_the_reach_is_the_held_change_over_one_sample_in_units_of_z_n():
    """m = h' |v0_1 - v0_0| T / |z_n|, v0_1 the command with b_0 + gain b'_0 (by hand)."""
    T = 1e-3
    sc = mtnftc.load_scenario("demo-4state", [*LARGE_Z_N, f"implementation.sample_time={T}"])
    loop = ClosedLoop(sc)
    seg, y0 = loop.segments()[0], loop.initial_state()
    ctrl = sc.controller
    sig = loop.control(0.0, y0, seg)
    rates = [*sig.betahat_dot, sig.betahat_F_dot]
    lams = [*ctrl.Lambda, ctrl.Lambda_F]
    y1 = y0.copy()
    for k, (rate, lam) in enumerate(zip(rates, lams, strict=True)):
        y1[4 + k] += (1.0 - np.exp(-lam * T)) / lam * float(rate)
    v0_1 = float(loop.control(0.0, y1, seg).v0)
    h_prime = sum(np.asarray(sc.plant.modes[seg.mode - 1].hbar) * sc.actuators.rho)
    want = h_prime * abs(v0_1 - float(sig.v0)) * T / abs(float(sig.z[-1]))
    got = loop.first_sample_change()
    assert got[1] == pytest.approx(v0_1, rel=1e-12)
    assert got[2] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_the_paper_examples_at_100_hz_do_not_warn(name):
    sc = mtnftc.load_scenario(name, ["implementation.sample_time=0.01", "simulation.t_final=0.3"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", SampleTimeWarning)
        assert mtnftc.simulate(sc).status == "completed"
    assert ClosedLoop(sc).first_sample_change()[2] < 4.0  # Example 1: 3.4, Example 2: 0


def test_mtnftc_run_prints_the_warning_before_the_run(tmp_path):
    from click.testing import CliRunner

    from mtnftc.cli import cli

    args = ["run", "demo-4state", "--out", str(tmp_path / "run"), "--figures", "none"]
    for override in [*LARGE_Z_N, "implementation.sample_time=0.001"]:
        args += ["--set", override]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 5, res.output  # solver_failed
    lines = res.stderr.splitlines()
    warned = [line for line in lines if "first sample's update" in line]
    assert len(warned) == 1 and warned[0].startswith("mtnftc: warning: demo-4state: at ")
    assert res.output.index("first sample's update") < res.output.index("demo-4state: n=4")
