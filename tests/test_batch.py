"""simulate_many: one compiled, parallel call over many variants of one structure."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import mtnftc
from mtnftc.errors import ScenarioError
from mtnftc.simulation.batch import BatchResult

SAME = (
    "t_end",
    "min_funnel_margin",
    "rms_tracking_error",
    "max_abs_tracking_error",
    "control_energy",
    "max_abs_state",
    "max_betahat",
)


@pytest.fixture(scope="module")
def example1():
    return mtnftc.load_scenario("paper-example-1").with_options(t_final=6.0)


def _check_against_simulate(batch: BatchResult, index: int, sc) -> None:
    res = mtnftc.simulate(sc, engine="compiled")
    m = res.metrics
    assert batch["status"][index] == m["status"]
    assert batch["message"][index] == m["message"]
    assert batch["funnel_kept"][index] == m["funnel_kept"]
    for key in ("n_steps", "n_rejected", "n_rhs"):
        assert batch[key][index] == m[key]
    for key in SAME:
        assert batch[key][index] == pytest.approx(m[key], rel=1e-9, abs=1e-12, nan_ok=True), key
    np.testing.assert_allclose(batch["max_abs_input"][index], m["max_abs_input"], rtol=1e-12)


def test_parameter_arrays_match_single_runs(example1):
    params = {
        "actuators.faults[0].time": [1.0, 2.5, 4.0],
        "actuators.faults[1].value": [10.0, -3.0, 4.0],
        "switching.dwell": [4.0, 1.5, 0.7],
    }
    batch = mtnftc.simulate_many(example1, params, threads=2)
    assert len(batch) == 3
    assert batch.engine == "compiled (RK45)"
    for i in range(3):
        faults = (
            mtnftc.LossOfEffectiveness(1, params["actuators.faults[0].time"][i], 0.5),
            mtnftc.LockInPlace(
                2, example1.actuators.faults[1].time, params["actuators.faults[1].value"][i]
            ),
        )
        sc = replace(
            example1,
            actuators=replace(example1.actuators, faults=faults),
            switching=mtnftc.PeriodicSwitching(params["switching.dwell"][i], (1, 2)),
        )
        _check_against_simulate(batch, i, sc)


def test_fields_of_one_object_change_together(example1):
    # Both fields of fault 1 and a controller gain: each object is copied once per variant.
    params = {
        "actuators.faults[0].time": [2.25, 3.75],
        "controller.mu[1]": [6.5, 9.5],
        "actuators.faults[0].w": [0.35, 0.65],
    }
    batch = mtnftc.simulate_many(example1, params)
    for i in range(2):
        fault = mtnftc.LossOfEffectiveness(
            1, params["actuators.faults[0].time"][i], params["actuators.faults[0].w"][i]
        )
        mu = (example1.controller.mu[0], params["controller.mu[1]"][i], example1.controller.mu[2])
        sc = replace(
            example1,
            actuators=replace(example1.actuators, faults=(fault, example1.actuators.faults[1])),
            controller=replace(example1.controller, mu=mu),
        )
        _check_against_simulate(batch, i, sc)
    bad = mtnftc.simulate_many(
        example1, {"actuators.faults[0].time": [2.25], "actuators.faults[0].w": [1.5]}
    )
    assert bad["status"][0] == "invalid" and "actuators.faults[0].w" in bad["message"][0]


def test_list_of_scenarios_and_a_bad_variant(example1):
    violating = replace(
        example1,
        funnel=replace(example1.funnel, a=10.0, xi_inf=0.01),
        controller=replace(example1.controller, mu=(0.1, 0.1, 0.1)),
        plant=replace(example1.plant, x0=(1.0, 2.0, 2.0)),
    )
    scs = [example1, violating, example1.with_options(max_steps=10)]
    batch = mtnftc.simulate_many(scs)
    assert list(batch["status"]) == ["completed", "funnel_violated", "solver_failed"]
    for i, sc in enumerate(scs):
        _check_against_simulate(batch, i, sc)
    assert batch["event_time"][1] == pytest.approx(
        mtnftc.simulate(violating, engine="reference").event["time"], rel=1e-9
    )


def test_invalid_values_mark_only_their_variant(example1):
    batch = mtnftc.simulate_many(
        example1, {"actuators.faults[0].w": [0.5, 2.0], "plant.x0[0]": [0.0, 0.0]}
    )
    assert list(batch["status"]) == ["completed", "invalid"]
    assert "actuators.faults[0].w" in batch["message"][1]
    records = batch.records()
    assert records[1]["status"] == "invalid"
    assert records[0]["actuators.faults[0].w"] == 0.5
    outside = mtnftc.simulate_many(example1, {"plant.x0[0]": [50.0]})
    assert outside["status"][0] == "invalid"
    assert "outside the funnel" in outside["message"][0]


def test_random_switching_seeds(example1):
    sc = replace(example1, switching=mtnftc.RandomSwitching(0.5, 2.0, seed=0))
    batch = mtnftc.simulate_many(sc, {"switching.seed": np.arange(6)})
    assert set(batch["status"]) == {"completed"}
    assert len(set(batch["n_steps"].tolist())) > 1  # the seeds do change the runs
    _check_against_simulate(
        batch, 4, replace(example1, switching=mtnftc.RandomSwitching(0.5, 2.0, seed=4))
    )


def test_mixed_structures_are_rejected(example1):
    with pytest.raises(ScenarioError, match="another structure"):
        mtnftc.simulate_many([example1, mtnftc.load_scenario("paper-example-2")])
    with pytest.raises(ScenarioError, match="numbers only"):
        mtnftc.simulate_many(example1, {"reference.y_d": ["sin(t)", "cos(t)"]})
    with pytest.raises(ScenarioError, match="threads"):
        mtnftc.simulate_many(example1, threads=0)


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"controller.nope": [1.0]}, "no such parameter"),
        ({"controller.mu[7]": [1.0]}, "index out of range"),
        ({"a..b": [1.0]}, "not a valid parameter path"),
        ({"funnel.a": [1.0, 2.0], "funnel.xi_0": [3.0]}, "one length"),
    ],
)
def test_bad_parameter_arrays(example1, params, match):
    with pytest.raises(ScenarioError, match=match):
        mtnftc.simulate_many(example1, params)


def test_fixed_step_batch(example1):
    sc = example1.with_options(t_final=2.0)
    batch = mtnftc.simulate_many(sc, {"controller.mu[0]": [15.0, 10.0]}, method="RK4", dt=0.005)
    assert batch.engine == "compiled (RK4, fixed dt = 0.005)"
    assert list(batch["n_steps"]) == [400, 400]
    single = mtnftc.simulate(sc, engine="compiled", method="RK4", dt=0.005)
    assert batch["min_funnel_margin"][0] == pytest.approx(
        single.metrics["min_funnel_margin"], rel=1e-12
    )


@pytest.mark.parametrize(
    ("values", "word"),
    [
        ([3.0, None], "got None"),
        ([3.0, True], "expected a number, got True"),
        ([3.0, "4"], "expected a number"),
    ],
)
def test_bad_values_are_invalid_variants(example1, values, word):
    batch = mtnftc.simulate_many(example1.with_options(t_final=0.5), {"funnel.xi_0": values})
    assert batch["status"][0] == "completed"
    assert batch["status"][1] == "invalid"
    assert "funnel.xi_0" in batch["message"][1]
    assert word in batch["message"][1]


def test_huge_integer_is_an_invalid_variant(example1):
    batch = mtnftc.simulate_many(
        example1.with_options(t_final=0.5), {"controller.mu[0]": [15, 2**70]}
    )
    assert list(batch["status"]) == ["completed", "invalid"]
    assert "too large" in batch["message"][1]


def test_a_seed_past_2_53_is_a_seed(example1):
    # A sweep's variant seeds are 63-bit: an integer field takes them as they are.
    sc = replace(example1, switching=mtnftc.RandomSwitching(0.5, 2.0, seed=3))
    seed = 2**62 + 12345
    batch = mtnftc.simulate_many(sc.with_options(t_final=2.0), {"switching.seed": [seed]})
    assert batch["status"][0] == "completed"
    single = replace(sc, switching=mtnftc.RandomSwitching(0.5, 2.0, seed=seed))
    _check_against_simulate(batch, 0, single.with_options(t_final=2.0))


def test_nan_right_hand_side_at_a_segment_start_is_diverged(example1):
    # E = sqrt(x1) is NaN once x1 < 0 when the external fault starts: no hang, a status.
    sc = mtnftc.load_scenario("paper-example-1", ["plant.external_fault.E=sqrt(x1)"])
    batch = mtnftc.simulate_many(sc, {"controller.mu[0]": [15.0]})
    assert batch["status"][0] == "diverged"
    assert "not finite at t = 25" in batch["message"][0]
