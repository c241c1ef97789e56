"""Sampled-data control and actuator limits, ``[implementation]`` (issue 10).

Hand checks of the discrete update and the limits, both engines against each other,
the sampled run's convergence to the continuous one, the export fed sampled
measurements, and the settings' validation. Runs are short (a few seconds of Example 1).
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import cli
from mtnftc.control.backstepping import control_law
from mtnftc.errors import ScenarioError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict, scenario_to_toml
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.kernel.sampling import gauss, next_stop, sample_due, slew
from mtnftc.system.implementation import Implementation, zoh


@pytest.fixture(scope="module")
def ex1():
    return mtnftc.load_scenario("paper-example-1")


def _with(sc, **settings):
    return replace(sc, implementation=Implementation(**settings))


def _gains(sc):
    """Non-trivial estimator gains and initial estimates (none is 0 or 1)."""
    ctrl = replace(
        sc.controller,
        Lambda=(0.7, 1.3, 2.1),
        Lambda_F=0.4,
        c=(1.5, 0.8, 1.2),
        c_F=0.9,
        betahat0=(0.3, 0.2, 0.5),
        betahat_F0=0.25,
    )
    return replace(sc, controller=ctrl)


def _forcing(sc, t, x, b, bF):
    """The forcing terms z_i^2 S_i^T S_i / (2 c_i^2), and v0, from the NumPy control law."""
    ctrl = sc.controller
    loop = ClosedLoop(sc)
    seg = loop.segments()[0]
    sig = control_law(
        ctrl, sc.funnel, t, x, b, bF, loop.reference(t), seg.ctrl_h_prime, seg.ctrl_locked_sum
    )
    c2 = 2.0 * np.asarray(ctrl.c) ** 2
    f = np.asarray(sig.z) ** 2 * np.asarray(sig.norm_sq) / c2
    fF = sig.z[-1] ** 2 * sig.norm_sq[-1] / (2.0 * ctrl.c_F**2)
    return f, fF, float(sig.v0)


# -- the rules both engines share ------------------------------------------------------


def test_sample_instants_merge_with_a_nearby_boundary():
    T = 0.001
    assert sample_due(0.3, T) and sample_due(300 * T, T)  # 0.30000000000000004
    assert not sample_due(0.3005, T)
    assert next_stop(0.3, 10.0, T) == 301 * T
    assert next_stop(300 * T, 10.0, T) == 301 * T
    assert next_stop(0.3004, 0.30100000000001, T) == 0.30100000000001  # merged into the end
    assert next_stop(0.3004, 0.3012, T) == 301 * T


def test_slew_limits_the_step_and_is_exact_without_a_limit():
    assert slew(1.0, 5.0, 20.0, 0.1) == 3.0
    assert slew(1.0, -5.0, 20.0, 0.1) == -1.0
    assert slew(1.0, 1.7, 20.0, 0.1) == 1.7
    assert slew(0.1, 0.3, math.inf, 0.1) == 0.3  # not 0.1 + (0.3 - 0.1)


def test_zoh_is_the_exact_solution():
    decay, gain = zoh(0.7, 0.05)
    assert decay == pytest.approx(math.exp(-0.035), rel=1e-15)
    assert gain == pytest.approx((1 - math.exp(-0.035)) / 0.7, rel=1e-12)
    assert zoh(0.0, 0.05) == (1.0, 0.05)


# -- hand checks on a compiled run -----------------------------------------------------


@pytest.mark.filterwarnings("ignore::mtnftc.errors.SampleTimeWarning")  # 20 Hz, on purpose
def test_one_sample_step_is_the_discrete_update(ex1):
    T = 0.05
    sc = _with(_gains(ex1), sample_time=T).with_options(t_final=0.2, output_dt=T)
    res = mtnftc.simulate(sc, engine="compiled")
    ctrl, x0 = sc.controller, np.array(sc.plant.x0)
    lam = np.array(ctrl.Lambda)
    b0, bF0 = np.array(ctrl.betahat0), ctrl.betahat_F0
    f, fF, v00 = _forcing(sc, 0.0, x0, b0, bF0)
    b1 = np.exp(-lam * T) * b0 + (1 - np.exp(-lam * T)) / lam * f  # (49), held forcing
    bF1 = math.exp(-ctrl.Lambda_F * T) * bF0 + (1 - math.exp(-ctrl.Lambda_F * T)) / 0.4 * fF
    got = [res[f"betahat_{i + 1}"][0] for i in range(3)]
    np.testing.assert_allclose(got, b1, rtol=1e-12)
    assert res["betahat"][0] == pytest.approx(bF1, rel=1e-12)
    assert res["v0"][0] == pytest.approx(v00, rel=1e-12)  # the command uses betahat(0)
    # The next sample: the plant moved on, the estimates held until t = T, then jumped.
    k = 1
    assert res.t[k] == T
    x1 = np.array([res[f"x{i + 1}"][k] for i in range(3)])
    f, fF, v01 = _forcing(sc, T, x1, b1, bF1)
    np.testing.assert_allclose(
        [res[f"betahat_{i + 1}"][k] for i in range(3)],
        np.exp(-lam * T) * b1 + (1 - np.exp(-lam * T)) / lam * f,
        rtol=1e-12,
    )
    assert res["v0"][k] == pytest.approx(v01, rel=1e-12)


def test_the_command_is_held_between_samples(ex1):
    T = 0.01  # 20 Hz would be too slow for Example 1: it diverges at t = 0.13
    sc = _with(ex1, sample_time=T).with_options(t_final=0.5, output_dt=0.002)
    res = mtnftc.simulate(sc, engine="compiled")
    assert res.status == "completed"
    t, v0 = res.t, res["v0"]
    k = np.floor(t / T + 1e-9).astype(int)
    for sample in range(50):
        held = v0[k == sample]
        assert held.size == 5 and np.all(held == held[0])
    assert np.unique(v0).size >= 49  # it does change at the samples
    np.testing.assert_array_equal(res["u1"], v0)  # rho = 1
    # the continuous law at the same states would not be constant
    assert np.unique(res["v_F"][k == 3]).size > 1


def test_a_saturated_run_delivers_the_clip(ex1):
    level = 20.0  # above the lock value 10 of actuator 2 from t = 15 (12 diverges at 16 s)
    sc = _with(ex1, saturation=level).with_options(t_final=17.0)
    res = mtnftc.simulate(sc, engine="compiled")
    assert res.status == "completed"
    after = res["phase"] > 0  # the first point at t = 15 is still healthy
    w = np.where(after, 0.5, 1.0)
    np.testing.assert_array_equal(res["v1"], np.clip(w * res["u1"], -level, level))
    np.testing.assert_array_equal(res["v2"][after], 10.0)
    assert np.max(np.abs(res["v1"])) == level and np.max(np.abs(res["u1"])) > level
    free = mtnftc.simulate(ex1, engine="compiled", t_final=17.0)
    assert np.max(np.abs(free["v1"])) > level  # the limit did bite


def test_rate_limit_bounds_the_change_per_sample(ex1):
    T, r = 0.01, 40.0
    sc = _with(ex1, sample_time=T, rate_limit=r).with_options(t_final=2.0, output_dt=T)
    res = mtnftc.simulate(sc, engine="compiled")
    u = res["u1"]
    steps = np.abs(np.diff(np.concatenate([[0.0], u])))  # from rest
    assert np.max(steps) <= r * T * (1 + 1e-12)
    assert np.sum(steps > r * T * (1 - 1e-9)) > 5  # the limit is active
    unlimited = mtnftc.simulate(_with(ex1, sample_time=T).with_options(t_final=2.0, output_dt=T))
    assert np.max(np.abs(np.diff(unlimited["u1"]))) > 2 * r * T


# -- both engines ----------------------------------------------------------------------


def _agree(sc):
    ref = mtnftc.simulate(sc, engine="reference")
    com = mtnftc.simulate(sc, engine="compiled")
    assert com.status == ref.status, (com.message, ref.message)
    np.testing.assert_array_equal(com.t, ref.t)
    o = sc.simulation
    scale = float(np.max(np.abs(ref["y"])))
    for name in ("y", "x3", "v0", "u2", "v1", "betahat_2", "betahat"):
        bound = 100.0 * (o.rtol * (1.0 + max(scale, np.max(np.abs(ref[name])))) + o.atol)
        assert np.max(np.abs(com[name] - ref[name])) <= bound, name
    if sc.implementation.sampled:  # the same steps (a step per sample here)
        assert com.n_steps == ref.n_steps and com.n_rhs == ref.n_rhs
        assert com.n_rejected == ref.n_rejected
    else:  # the kink of the clip magnifies the rounding, as in test_compiled's _agree
        assert abs(com.n_steps - ref.n_steps) <= max(2, 0.02 * ref.n_steps)
    return com, ref


@pytest.mark.parametrize(
    "settings",
    [
        {"sample_time": 0.02},
        {"sample_time": 0.005, "saturation": [30.0, 25.0], "rate_limit": 500.0},
        {"saturation": 12.0},
    ],
    ids=["sampled", "sampled-limited", "saturated"],
)
@pytest.mark.filterwarnings("ignore::mtnftc.errors.SampleTimeWarning")  # 50 Hz: it diverges
def test_engines_agree(ex1, settings):
    sc = _with(ex1, **settings).with_options(t_final=1.5)
    com, ref = _agree(sc)
    assert com.metrics["max_abs_actuator_output"] == pytest.approx(
        ref.metrics["max_abs_actuator_output"], rel=1e-6
    )


def test_engines_agree_across_switching_and_faults(ex1):
    # A switch at 0.3 (a float 300 T is not), faults at 0.55: pieces shorter than a sample.
    sc = replace(
        _with(ex1, sample_time=0.01, saturation=15.0),
        switching=mtnftc.PeriodicSwitching(0.3, (1, 2)),
        actuators=replace(
            ex1.actuators,
            faults=tuple(replace(f, time=0.555) for f in ex1.actuators.faults),
        ),
    ).with_options(t_final=1.2)
    com, _ = _agree(sc)
    assert com.status == "completed"


def test_a_failing_sampled_run_agrees(ex1):
    # Saturated at 5 without faults: the error nears the funnel's edge, where the law's
    # command grows without bound (not in the divergence bound: the held command is no
    # state) and the estimates' forcing with it, until betahat_3 passes 1e8 at a sample.
    sc = replace(
        ex1,
        actuators=replace(ex1.actuators, faults=()),
        implementation=Implementation(sample_time=0.01, saturation=5.0),
    ).with_options(t_final=1.0)
    com, ref = _agree(sc)
    assert com.status == "diverged" and com.message == ref.message
    assert com.event["time"] == ref.event["time"] == pytest.approx(0.8)
    assert abs(com["betahat_3"][-1]) > 1e8 > abs(com["x3"][-1])
    assert abs(com["v0"][-1]) > 1e8  # larger than the bound, and yet no reason to stop


def test_sampled_run_converges_to_the_continuous_one(ex1):
    sc = ex1.with_options(t_final=4.0)
    cont = mtnftc.simulate(sc, engine="compiled")
    errors = []
    for T in (4e-3, 2e-3, 1e-3):
        res = mtnftc.simulate(_with(sc, sample_time=T), engine="compiled")
        errors.append(float(np.max(np.abs(res["x1"] - cont["x1"]))))
    assert errors[0] > errors[1] > errors[2]
    assert errors[0] / errors[2] == pytest.approx(4.0, rel=0.3)  # first order in T


# -- measurement at the samples -------------------------------------------------------


def test_the_counter_based_normal_numbers():
    draws = np.array([gauss(7, k, 1) for k in range(20_000)])
    assert abs(draws.mean()) < 0.03 and draws.std() == pytest.approx(1.0, abs=0.02)
    assert gauss(7, 123, 2) == gauss(7, 123, 2)  # a function of (seed, k, i) alone
    assert len({gauss(7, 123, 2), gauss(8, 123, 2), gauss(7, 124, 2), gauss(7, 123, 1)}) == 4


def _law_v0(sc, t, x, y):
    """v0 of the NumPy control law at measured states ``x`` with the estimates of ``y``."""
    n = sc.n
    _, _, v0 = _forcing(sc, t, np.asarray(x), np.asarray(y[n : 2 * n]), y[2 * n])
    return v0


def _state(res, k, names):
    return np.array([res[name][k] for name in names])


def test_noise_quantisation_and_delay_are_what_the_controller_sees(ex1):
    T, std, q, m = 0.002, (0.0004, 0.003, 0.02), 0.005, 3  # (0.01 s and 3 samples diverge)
    settings = {"noise": list(std), "noise_seed": 11, "quantisation": q}
    sc = _with(ex1, sample_time=T, measurement_delay=m * T, **settings)
    sc = sc.with_options(t_final=0.1, output_dt=T)
    res = mtnftc.simulate(sc, engine="compiled")
    assert res.status == "completed"
    names = ClosedLoop(sc).state_names[:7]  # x and the estimates (the held ones are v0, u)
    xs = [f"x{i + 1}" for i in range(3)]

    def reading(k):  # the sensor's reading at sample k: noise, then the quantiser
        x = _state(res, k, xs)
        noisy = x + np.array([s * gauss(11, k, i) for i, s in enumerate(std)])
        return q * np.floor(noisy / q + 0.5)

    for k in (0, 1, 2, 3, 4, 17):
        seen = reading(max(k - m, 0))
        # the command at t_k uses the estimates held before the sample: those of point k - 1
        before = _state(res, k - 1, names) if k else ClosedLoop(sc).initial_state()
        assert res["v0"][k] == pytest.approx(_law_v0(sc, res.t[k], seen, before), rel=1e-12)
    plain = mtnftc.simulate(_with(ex1, sample_time=T).with_options(t_final=0.1, output_dt=T))
    assert not np.allclose(plain["v0"], res["v0"])


def test_engines_agree_with_measurement_effects(ex1):
    sc = _with(
        ex1, sample_time=0.002, noise=0.001, noise_seed=3, quantisation=0.002,
        measurement_delay=0.004,
    )  # fmt: skip
    com, _ = _agree(sc.with_options(t_final=1.0))
    assert com.status == "completed"


def test_a_batch_of_sampled_variants(ex1):
    sc = _with(ex1, sample_time=0.01, saturation=30.0).with_options(t_final=1.0)
    batch = mtnftc.simulate_many(sc, {"implementation.sample_time": [0.01, 0.004]}, threads=1)
    single = mtnftc.simulate(_with(ex1, sample_time=0.004, saturation=30.0), t_final=1.0)
    assert list(batch["status"]) == ["completed", "completed"]
    for key in ("min_funnel_margin", "max_abs_actuator_output", "control_energy"):
        assert batch[key][1] == pytest.approx(single.metrics[key], rel=1e-12), key
    with pytest.raises(ScenarioError, match="not both"):
        mtnftc.simulate_many([sc, ex1.with_options(t_final=1.0)])


# -- the export ------------------------------------------------------------------------


def test_export_reproduces_the_sampled_commands(ex1, tmp_path):
    T = 0.01
    sc = _with(_gains(ex1), sample_time=T, saturation=40.0).with_options(t_final=1.0, output_dt=T)
    res = mtnftc.simulate(sc, engine="compiled")
    folder = mtnftc.export(sc, "python", tmp_path / "py")  # --sample-time: the scenario's
    spec = importlib.util.spec_from_file_location("ctrl", folder / "paper_example_1.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.SAMPLE_TIME == T
    state = mod.init()
    assert res.t.size == 101
    for k, t in enumerate(res.t[:-1]):  # every grid point is a sample, but t_final: the end
        x = [res[f"x{i + 1}"][k] for i in range(3)]
        u = mod.step(t, x, int(res["sigma"][k]), int(res["phase"][k]), state)
        np.testing.assert_allclose(u, [res["u1"][k], res["u2"][k]], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            state.betahat, [res[f"betahat_{i + 1}"][k] for i in range(3)], rtol=1e-12
        )


# -- settings --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_without_the_table_a_run_is_what_it_was(name):
    """The committed figures' metrics (docs/paper.md's command), to libm's last bits.

    Counts, statuses and names exactly; numbers to 1e-11 relative: the figures were made
    on another machine, whose C math library may round the last bit of an exp or a cos
    otherwise (glibc picks its variants by CPU), and a 50 s adaptive run carries that to
    about 1e-13 (seen with GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA). A change of the
    model or of the integrator moves them by far more.
    """
    folder = Path(__file__).resolve().parents[1] / "docs" / "figures" / name
    committed = _flat(json.loads((folder / "metrics.json").read_text(encoding="utf-8")))
    res = _flat(json.loads(mtnftc.simulate(mtnftc.load_scenario(name)).metrics_json()))
    assert res.keys() == committed.keys()
    for key, value in committed.items():
        if isinstance(value, float) and not isinstance(res[key], bool):
            assert res[key] == pytest.approx(value, rel=1e-11, abs=0.0), key
        else:
            assert res[key] == value, key


def _flat(data, prefix: str = "") -> dict:
    """Return a JSON document's leaves by their paths (``a.b[0]``)."""
    if isinstance(data, dict):
        items = [(f"{prefix}.{k}", v) for k, v in data.items()]
    elif isinstance(data, list):
        items = [(f"{prefix}[{i}]", v) for i, v in enumerate(data)]
    else:
        return {prefix: data}
    return {k: v for path, value in items for k, v in _flat(value, path).items()}


def test_defaults_change_nothing_and_round_trip(ex1):
    assert "implementation" not in scenario_to_dict(ex1)
    assert ClosedLoop(ex1).dim == 7
    sc = _with(ex1, sample_time=0.001, saturation=[20.0, 15.0], rate_limit=300.0)
    data = scenario_to_dict(sc)
    assert data["implementation"] == {
        "sample_time": 0.001,
        "saturation": [20.0, 15.0],
        "rate_limit": 300.0,
    }
    assert scenario_from_dict(data).implementation == sc.implementation
    assert "[implementation]" in scenario_to_toml(sc)
    assert ClosedLoop(sc).state_names[-3:] == ["v0_held", "u1_held", "u2_held"]


@pytest.mark.parametrize(
    ("setting", "key", "word"),
    [
        ("implementation.sample_time=0", "implementation.sample_time", "must be > 0"),
        ("implementation.sample_time=60", "implementation.sample_time", "longer than"),
        ("implementation.sample_time=1e-5", "implementation.sample_time", "max_steps"),
        ("implementation.saturation=-1", "implementation.saturation", "must be > 0"),
        ("implementation.saturation=[50, 5]", "implementation.saturation", "locked at 10"),
        ("implementation.saturation=[5, 50, 9]", "implementation.saturation", "one per"),
        ("implementation.rate_limit=100", "implementation.rate_limit", "sample_time"),
        ("implementation.sample_tme=0.1", "implementation", "unknown key 'sample_tme'"),
        ("implementation.noise=0.1", "implementation.noise", "sample_time"),
        ("implementation.noise_seed=-1", "implementation.noise_seed", "must be >= 0"),
        (
            "implementation.sample_time=0.01,implementation.quantisation=[0.1, 0.2]",
            "implementation.quantisation",
            "one number or 3 (one per state)",
        ),
        (
            "implementation.sample_time=0.01,implementation.measurement_delay=0.015",
            "implementation.measurement_delay",
            "not a multiple",
        ),
    ],
)
def test_bad_settings_are_one_line_errors(setting, key, word, tmp_path):
    settings = setting.split(",implementation.")
    settings[1:] = [f"implementation.{text}" for text in settings[1:]]
    with pytest.raises(ScenarioError, match=re.escape(word)) as err:
        mtnftc.load_scenario("paper-example-1", settings)
    assert key in str(err.value) and "\n" not in str(err.value)
    out = tmp_path / "out"
    sets = [arg for text in settings for arg in ("--set", text)]
    res = CliRunner().invoke(cli, ["run", "paper-example-1", *sets, "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert len(res.stderr.splitlines()) == 1 and key in res.stderr
    assert not out.exists()
