"""Starter scenario files (``mtnftc init``): every key, its meaning and its default.

:func:`starter_toml` writes a scenario as a TOML file that explains itself: each key
is preceded by a comment saying what it means and what its default is (or that it is
required); the optional tables and keys the scenario does not use are written as
commented-out examples. The file loads back to the same scenario. The meanings are
those of ``docs/scenario-files.md``, in short.
"""

from __future__ import annotations

from pathlib import Path

from mtnftc._base.files import atomic_write_text
from mtnftc.scenario.core import Scenario
from mtnftc.scenario.text import _toml_value, scenario_to_dict

__all__ = ["default_starter", "starter_toml", "write_starter"]

REQUIRED = "required"

# (key, meaning, default): per table, in file order.
KEYS: dict[str, list[tuple[str, str, str]]] = {
    "": [
        ("name", "short name, used in titles and output folder names", '"scenario"'),
        ("description", "free text", '""'),
    ],
    "plant": [
        ("x0", "initial state x(0), n numbers; x1(0) - y_d(0) strictly inside the funnel", ""),
        ("names", "the states' names, n strings, for figures and tables", "x1..xn"),
        ("units", 'the states\' units, n strings ("" for none)', "none"),
        ("input_names", "the inputs' (actuators') names, p strings", "u1..up"),
        ("input_units", "the inputs' units, p strings", "none"),
        ("mode_names", "the modes' names, s strings", "1..s"),
    ],
    "plant.modes": [
        (
            "h",
            "h_{1,k}..h_{n-1,k}: n - 1 expressions, h_i in x1..xi; Assumption 1: "
            "0 < q_m <= h_{i,k}",
            "",
        ),
        ("l", "l_{1,k}..l_{n,k}: n expressions, l_i in x1..xi, with l(0) = 0", ""),
        ("hbar", "known input gains hbar_{n_1,k}..hbar_{n_p,k}, p numbers", ""),
    ],
    "plant.external_fault": [
        ("E", "E(x), an expression in x1..xn", ""),
        ("time", "onset T in s", ""),
    ],
    "actuators": [("rho", "command gains u_j = rho_j v0 (6), p numbers > 0", "all 1")],
    "actuators.faults": [
        ("actuator", "which actuator, 1..p", ""),
        (
            "kind",
            '"loss_of_effectiveness" (3), "lock_in_place" (4), "stuck" (locked at what it '
            'delivered just before), "float" (v_j = 0) or "bias" (v_j = w_j u_j + value)',
            "",
        ),
        ("time", "onset t_j in s", ""),
        (
            "w",
            "remaining effectiveness w_j in (0, 1] (loss of effectiveness; bias: default 1)",
            "",
        ),
        ("value", "the stuck output vbar_j (lock-in-place); the bias b_j (bias)", ""),
        ("ramp", "loss of effectiveness: w_j goes linearly from 1 to w over ramp s", "at once"),
        ("until", "the fault ends then, s > time: in force on [time, until)", "never"),
        ("period", "it recurs every period s > until - time (needs until)", "once"),
        ("repeat", "occurrences of a periodic fault, 1..1000", "1"),
    ],
    "reference": [("y_d", "the reference y_d(t), an expression in t", "")],
    "funnel": [
        ("xi_0", "xi(0) > xi_inf; xi(t) = (xi_0 - xi_inf) exp(-a t) + xi_inf", ""),
        ("xi_inf", "steady-state width > 0", ""),
        ("a", "decay rate > 0, 1/s", ""),
        ("s_min", "funnel: -s_min xi < gamma < s_max xi", ""),
        ("s_max", "(s_min, s_max > 0)", ""),
    ],
    "controller": [
        (
            "kind",
            '"mtn-ftc" (the paper\'s), or the baselines "ppc", "pid" (docs/controllers.md)',
            '"mtn-ftc"',
        ),
        ("q_m", "lower bound of every h_{i,k} (Assumption 1), used in (20), (28), (36)", ""),
        ("mu", "gains mu_1..mu_n > 0", ""),
        ("c", "c_1..c_n > 0 (a number or n numbers)", "1"),
        ("Lambda", "Lambda_1..Lambda_n > 0 of (49) (a number or n numbers)", "1"),
        ("c_F", "the paper's c in (46), (48)", "1"),
        ("Lambda_F", "the paper's Lambda in (48)", "1"),
        ("fault_aware", "the controller knows the fault phase's h' and locked sum", "true"),
        ("betahat0", "betahat_j(0) >= 0 (a number or n numbers)", "0"),
        ("betahat_F0", "betahat(0) >= 0", "0"),
        (
            "external_fault_term",
            "the term v_F (46) and its estimator (48); false: neither",
            "true",
        ),
        (
            "locked_compensation",
            "(45) cancels the locked actuators' sum; false: it does not",
            "true",
        ),
        ("k", "ppc: gains k_1..k_n > 0 (a number or n numbers)", ""),
        ("rho0", "ppc: rho_i(0) of steps 2..n, each > |e_i(0)|", "2 |e_i(0)| + rho_inf"),
        ("rho_inf", "ppc: rho_i(oo) > 0 of steps 2..n", "2"),
        ("decay", "ppc: decay rates >= 0 of rho_2..rho_n, 1/s", "0.5"),
        ("kp", "pid: proportional gain > 0", ""),
        ("ki", "pid: integral gain >= 0", "0"),
        ("kd", "pid: derivative gain >= 0", "0"),
        ("tf", "pid: the derivative filter's time constant > 0, s", "0.01"),
    ],
    "controller.mtn": [
        ("basis", '"pure" (the paper\'s pure powers) or "full" (every monomial)', '"pure"'),
        ("order", "the MTN order m, 1..12", "2"),
        (
            "inputs",
            'step i\'s inputs: "errors" (z_1..z_i), "states" (x_1..x_i), '
            '"errors+reference", "states+reference"',
            '"errors"',
        ),
    ],
    "controller.approximator": [
        ("kind", '"rbf" (Gaussian RBF network) or "fuzzy" (fuzzy basis functions)', ""),
        ("centres", "the centres on every input: a list, or {low, high, num}", ""),
        ("width", "the common width w > 0 of the Gaussians", "the centres' mean spacing"),
        (
            "inputs",
            'step i\'s inputs: "errors" (z_1..z_i), "states" (x_1..x_i), '
            '"errors+reference", "states+reference"',
            '"errors"',
        ),
    ],
    "switching": [
        ("kind", '"periodic", "schedule", "random" or "state"; the other keys depend on it', ""),
        ("dwell", "seconds in each mode (periodic)", ""),
        ("sequence", "the modes cycled through (periodic)", "1..s"),
        ("times", "switching times, from 0, increasing (schedule)", ""),
        ("modes", "modes[i] from times[i] on (schedule)", ""),
        ("min_dwell", "shortest dwell time, s (random; state: none sooner after a switch)", ""),
        ("max_dwell", "longest dwell time, s (random)", ""),
        ("seed", "integer >= 0: the same seed, the same signal (random)", ""),
        ("initial_mode", "the mode at t = 0 (random)", "1"),
        (
            "regions",
            'state: [{mode, when = "x1 > 0.2"}, ..., {mode}], the first whose condition holds',
            "",
        ),
        ("hysteresis", "state: leave a region only this far past its threshold", "0"),
        ("max_switches", "state: the run stops as zeno past this many switches", "10000"),
    ],
    "simulation": [
        ("t_final", "horizon, s", "50"),
        ("rtol", "relative tolerance of the integrator", "1e-6"),
        ("atol", "absolute tolerance of the integrator", "1e-9"),
        (
            "method",
            '"RK45", "DOP853", "RK4" (needs dt) or a SciPy method (reference engine)',
            '"RK45"',
        ),
        ("output_dt", "output grid spacing, s", "0.01"),
        ("max_step", "largest integrator step, s", "no limit"),
        ("max_steps", "step attempts after which the run stops as solver_failed", "500000"),
        ("divergence_bound", "|state| beyond which the run stops as diverged", "1e8"),
        ("settle_time", "steady-state metrics are taken after this time, s", "ln(100)/a"),
        ("dt", "a fixed step (compiled engine), s", "adaptive steps"),
    ],
    "implementation": [
        # -- fault detection (docs/faults.md) --
        (
            "detection_delay",
            "s >= 0 from an actuator fault (onset or end) until the controller knows it",
            "0",
        ),
        (
            "lock_estimate_error",
            "additive error of the controller's lock values (a number or p numbers)",
            "0",
        ),
    ],
}

# Written, commented out, where the scenario has none.
EXAMPLES = {
    "plant.external_fault": {"E": "x1*x2", "time": 25.0},
    "actuators.faults": {"actuator": 1, "kind": "loss_of_effectiveness", "time": 15.0, "w": 0.5},
    "simulation": {"settle_time": 5.0, "dt": 0.001},
    "implementation": {"detection_delay": 0.1, "lock_estimate_error": 0.5},
}
OTHER_CONTROLLERS = {
    "ppc": {"k": 2.0},
    "pid": {"kp": 10.0, "ki": 1.0, "kd": 2.0},
}
OTHER_SWITCHING = {
    "periodic": {"dwell": 4.0, "sequence": [1, 2]},
    "schedule": {"times": [0.0, 10.0], "modes": [1, 2]},
    "random": {"min_dwell": 0.5, "max_dwell": 2.0, "seed": 1, "initial_mode": 1},
    "state": {"regions": [{"mode": 2, "when": "x1 > 0.2"}, {"mode": 1}], "hysteresis": 0.02},
}


def _comment(table: str, key: str) -> str:
    meaning, default = next((m, d) for k, m, d in KEYS[table] if k == key)
    return f"# {meaning} ({'default ' + default if default else REQUIRED})"


def _keys(lines: list[str], table: str, data: dict, commented: bool = False) -> None:
    """Write ``data``'s plain keys of ``table``, each after its comment, in KEYS order."""
    for key, _, _ in KEYS[table]:
        if key in data and not isinstance(data[key], dict):
            prefix = "# " if commented else ""
            lines.extend([_comment(table, key), f"{prefix}{key} = {_toml_value(data[key])}"])


def _header(lines: list[str], name: str, note: str, array: bool = False) -> None:
    brackets = ("[[", "]]") if array else ("[", "]")
    lines.extend(["", f"# {note}", f"{brackets[0]}{name}{brackets[1]}"])


def _plant(lines: list[str], plant: dict) -> None:
    _header(lines, "plant", "the switched plant (1); n, p and s are read from the modes")
    _keys(lines, "plant", plant)
    n, p, s = len(plant["x0"]), len(plant["modes"][0]["hbar"]), len(plant["modes"])
    examples = {
        "names": [f"state {i}" for i in range(1, n + 1)],
        "units": [""] * n,
        "input_names": [f"actuator {j}" for j in range(1, p + 1)],
        "input_units": [""] * p,
        "mode_names": [f"mode {k}" for k in range(1, s + 1)],
    }
    _keys(lines, "plant", {k: v for k, v in examples.items() if k not in plant}, commented=True)
    for k, mode in enumerate(plant["modes"], start=1):
        _header(lines, "plant.modes", f"mode {k} (one [[plant.modes]] per mode)", array=True)
        _keys(lines, "plant.modes", mode)
    ext = plant.get("external_fault")
    note = "the external fault K(t - T) E(x) (optional; default none)"
    if ext is not None:
        _header(lines, "plant.external_fault", note)
        _keys(lines, "plant.external_fault", ext)
    else:
        lines.extend(["", f"# {note}:", "# [plant.external_fault]"])
        _keys(lines, "plant.external_fault", EXAMPLES["plant.external_fault"], commented=True)


def _actuators(lines: list[str], actuators: dict) -> None:
    _header(lines, "actuators", "actuators and their faults (3)-(8)")
    _keys(lines, "actuators", actuators)
    note = "an actuator fault (any number, any actuators; optional, default none)"
    for fault in actuators["faults"]:
        _header(lines, "actuators.faults", note, array=True)
        _keys(lines, "actuators.faults", fault)
        if fault.get("kind") == "loss_of_effectiveness" and "ramp" not in fault:  # gradual
            _keys(lines, "actuators.faults", {"ramp": 2.0}, commented=True)
    if not actuators["faults"]:
        lines.extend(["", f"# {note}:", "# [[actuators.faults]]"])
        _keys(lines, "actuators.faults", EXAMPLES["actuators.faults"], commented=True)
    if not any("until" in fault for fault in actuators["faults"]):  # an intermittent fault
        last = actuators["faults"][-1]["time"] if actuators["faults"] else 15.0
        _keys(lines, "actuators.faults", {"until": last + 5.0}, commented=True)


def _controller(lines: list[str], controller: dict) -> None:
    _header(lines, "controller", "the controller (20)-(49)")
    _keys(lines, "controller", controller)
    kind = controller.get("kind", "mtn-ftc")
    if kind != "mtn-ftc":
        return
    for other, keys in OTHER_CONTROLLERS.items():
        text = ", ".join(f"{k} = {_toml_value(v)}" for k, v in keys.items())
        lines.append(f'# or kind = "{other}" with {text} (in place of the keys above)')
    if "mtn" in controller:
        note = "the MTN middle layer (13); or [controller.approximator], docs/controllers.md"
        _header(lines, "controller.mtn", note)
        _keys(lines, "controller.mtn", controller["mtn"])
    else:
        note = "the approximator in place of the MTN (docs/controllers.md)"
        _header(lines, "controller.approximator", note)
        _keys(lines, "controller.approximator", controller["approximator"])


def _switching(lines: list[str], switching: dict) -> None:
    _header(lines, "switching", "the switching signal sigma(t)")
    _keys(lines, "switching", switching)
    for kind, keys in OTHER_SWITCHING.items():
        if kind != switching["kind"]:
            text = ", ".join(f"{k} = {_toml_value(v)}" for k, v in keys.items())
            lines.append(f'# or kind = "{kind}" with {text}')


def starter_toml(sc: Scenario, like: str | None = None) -> str:
    """Return ``sc`` as a self-explaining TOML scenario file (it loads back to ``sc``).

    Parameters
    ----------
    sc
        The scenario to write.
    like
        The name it was made from, for the file's first line.
    """
    data = scenario_to_dict(sc)
    origin = f", like {like}" if like else ""
    lines = [
        f"# An mtnftc scenario file (written by `mtnftc init`{origin}).",
        "# Every key is listed with its meaning and its default; a key marked (required)",
        "# must be given. Optional keys left out below are shown commented out.",
        "# Check the file with `mtnftc validate FILE`, run it with `mtnftc run FILE`;",
        "# the full reference is docs/scenario-files.md.",
        "",
    ]
    _keys(lines, "", data)
    _plant(lines, data["plant"])
    _actuators(lines, data["actuators"])
    _header(lines, "reference", "the reference y_d(t) (smooth, bounded derivatives)")
    _keys(lines, "reference", data["reference"])
    _header(lines, "funnel", "the prescribed performance (9)-(12)")
    _keys(lines, "funnel", data["funnel"])
    _controller(lines, data["controller"])
    _switching(lines, data["switching"])
    _header(lines, "simulation", "how to integrate (all optional)")
    _keys(lines, "simulation", data["simulation"])
    unset = {k: v for k, v in EXAMPLES["simulation"].items() if k not in data["simulation"]}
    _keys(lines, "simulation", unset, commented=True)
    _implementation(lines, data.get("implementation", {}))
    return "\n".join(lines) + "\n"


def _implementation(lines: list[str], given: dict) -> None:
    """Write ``[implementation]``: its given keys, the others commented out (examples)."""
    note = "the effects of a real implementation (optional; all off by default)"
    if given:
        _header(lines, "implementation", note)
        _keys(lines, "implementation", given)
    else:
        lines.extend(["", f"# {note}:", "# [implementation]"])
    unset = {k: v for k, v in EXAMPLES["implementation"].items() if k not in given}
    _keys(lines, "implementation", unset, commented=True)


def default_starter() -> Scenario:
    """Return the starter system of ``mtnftc init``: n = 2, p = 2, s = 2, two faults."""
    from mtnftc.scenario.files import scenario_from_dict

    data = {
        "name": "my-system",
        "description": "a starter system: edit it (mtnftc init)",
        "plant": {
            "x0": [0.1, 0.0],
            "modes": [
                {"h": ["1 + 0.1*sin(x1)"], "l": ["0.1*x1", "x1*x2"], "hbar": [2.0, 1.0]},
                {"h": ["1.2"], "l": ["-0.2*x1", "0.5*x2**2"], "hbar": [1.0, 1.0]},
            ],
            "external_fault": {"E": "0.5*x1*x2", "time": 8.0},
        },
        "actuators": {
            "rho": [1.0, 1.0],
            "faults": [
                {"actuator": 1, "kind": "loss_of_effectiveness", "time": 5.0, "w": 0.6},
                {"actuator": 2, "kind": "lock_in_place", "time": 6.0, "value": 0.5},
            ],
        },
        "reference": {"y_d": "0.5*sin(t)"},
        "funnel": {"xi_0": 2.0, "xi_inf": 0.1, "a": 1.0, "s_min": 1.0, "s_max": 1.0},
        "controller": {"q_m": 0.8, "mu": [10.0, 10.0]},
        "switching": {"kind": "random", "min_dwell": 0.5, "max_dwell": 2.0, "seed": 1},
        "simulation": {"t_final": 15.0},
    }
    return scenario_from_dict(data, "<mtnftc init>")


def write_starter(path: str | Path, sc: Scenario, *, like: str | None = None) -> Path:
    """Write :func:`starter_toml` of ``sc`` to ``path`` (atomically) and return the path."""
    return atomic_write_text(Path(path), starter_toml(sc, like))
