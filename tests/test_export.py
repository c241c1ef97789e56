"""The exported controllers (C99 and Python) against the simulator's controller.

Each scenario is simulated for a short horizon (its fault times and switching moved
early, its gains made other than 1, so that every mode, fault phase and term shows);
the recorded trajectory (t, x, betahat, mode, fault phase) is fed to each export's
``control`` and the commands and the estimates' rates are compared with
:func:`mtnftc.control.backstepping.control_law` to 1e-12. ``step`` is compared with the
zero-order-hold formula computed here.
"""

from __future__ import annotations

import ast
import ctypes
import importlib.util
import itertools
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import cli
from mtnftc.control.backstepping import Controller, control_law
from mtnftc.control.taylor import MTNBasis
from mtnftc.errors import ScenarioError
from mtnftc.export.core import controller_data, export
from mtnftc.output import OutputFolderError, OutputWriteError
from mtnftc.simulation.engines._layout import SAMPLE_TOL
from mtnftc.simulation.engines.closed_loop import ClosedLoop

CC = shutil.which("cc") or shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on the PATH")
RTOL = 1e-12

GAINS = [  # values other than 1, so that c vs c^2, Lambda vs 1, a vs 1... show
    "funnel.a=1.3",
    "funnel.s_max=1.15",
    "controller.c_F=1.3",
    "controller.Lambda_F=0.6",
    "controller.betahat_F0=0.4",
]
SCENARIOS = {
    # errors, pure: Example 1 with both faults at 0.5 s, switching every 0.3 s
    "ex1": (
        "paper-example-1",
        [
            *GAINS,
            "controller.c=[1.2, 0.9, 1.1]",
            "controller.Lambda=[0.7, 1.4, 2.1]",
            "controller.betahat0=[0.3, 0.2, 0.1]",
            "actuators.rho=[1.2, 0.8]",
            "actuators.faults[0].time=0.5",
            "actuators.faults[1].time=0.5",
            "plant.external_fault.time=0.8",
            "switching.dwell=0.3",
            "simulation.t_final=1.2",
        ],
    ),
    # states, pure, order 3, fault_aware = false: Example 2
    "ex2": (
        "paper-example-2",
        [
            *GAINS,
            "controller.c=[1.2, 0.8]",
            "controller.Lambda=[0.7, 1.9]",
            "controller.fault_aware=false",
            "controller.mtn.inputs='states'",
            "controller.mtn.order=3",
            "actuators.rho=[0.9, 1.1]",
            "actuators.faults[0].time=0.4",
            "actuators.faults[1].time=0.6",
            "switching.dwell=0.35",
            "simulation.t_final=1.0",
        ],
    ),
    # states+reference, full, order 3, y_d with pi and E: demo-4state, 4 fault phases
    "demo": (
        "demo-4state",
        [
            *GAINS,
            "controller.mu=[3, 2, 2, 2]",  # the default gains make this variant stiff
            "controller.c=[1.2, 0.9, 1.1, 1.3]",
            "controller.Lambda=[0.7, 1.4, 2.1, 0.9]",
            "controller.mtn.inputs='states+reference'",
            "controller.mtn.basis='full'",
            "controller.mtn.order=3",
            "reference.y_d='0.3*sin(pi*t/4) + 0.05*E*cos(0.5*t)'",
            "actuators.rho=[1.2, 0.8, 1.1]",
            "actuators.faults[0].time=0.2",
            "actuators.faults[1].time=0.4",
            "actuators.faults[2].time=0.6",
            "switching.min_dwell=0.2",
            "switching.max_dwell=0.4",
            "simulation.t_final=0.8",
        ],
    ),
    # a Gaussian RBF network and no external-fault term: Example 1
    "rbf": (
        "paper-example-1",
        [
            *GAINS,
            "controller.c=[1.2, 0.9, 1.1]",
            "controller.Lambda=[0.7, 1.4, 2.1]",
            "controller.external_fault_term=false",
            'controller.approximator={kind="rbf", centres=[-2.5, -0.75, 0.4, 2.0], '
            'width=1.3, inputs="states"}',
            "actuators.faults[0].time=0.5",
            "actuators.faults[1].time=0.5",
            "plant.external_fault.time=0.8",
            "switching.dwell=0.3",
            "simulation.t_final=1.2",
        ],
    ),
    # fuzzy basis functions with the reference, no locked-actuator sum: Example 2
    "fuzzy": (
        "paper-example-2",
        [
            *GAINS,
            "controller.c=[1.2, 0.8]",
            "controller.Lambda=[0.7, 1.9]",
            "controller.locked_compensation=false",
            'controller.approximator={kind="fuzzy", centres={low=-2, high=2.5, num=4}, '
            'width=0.9, inputs="errors+reference"}',
            "actuators.faults[0].time=0.4",
            "actuators.faults[1].time=0.6",
            "switching.dwell=0.35",
            "simulation.t_final=1.0",
        ],
    ),
}
GRID = ("rbf", "fuzzy")  # scenarios whose approximator replaces the MTN's table


class Recorded:
    """A simulated trajectory and the simulator's controller along it."""

    def __init__(self, sc, result):
        self.sc, self.result = sc, result
        n = sc.n
        self.t = result.t
        self.x = np.array([result[f"x{i + 1}"] for i in range(n)])
        self.b = np.array([result[f"betahat_{i + 1}"] for i in range(n)])
        self.bF = result["betahat"]
        self.mode = result["sigma"].astype(int)
        self.phase = result["phase"].astype(int)

    def expected(self, ctrl: Controller | None = None):
        """Return the simulator's u (p, T), rates (n + 1, T) and signals, per point."""
        sc = self.sc
        ctrl = sc.controller if ctrl is None else ctrl
        loop = ClosedLoop(sc)
        known = {(s.mode, s.phase): (s.ctrl_h_prime, s.ctrl_locked_sum) for s in loop.segments()}
        u = np.empty((sc.p, self.t.size))
        rates = np.empty((sc.n + 1, self.t.size))
        signals = []
        for k, t in enumerate(self.t):
            hp, ls = known[self.mode[k], self.phase[k]]
            sig = control_law(
                ctrl, sc.funnel, t, self.x[:, k], self.b[:, k], self.bF[k],
                loop.reference(t), hp, ls,
            )  # fmt: skip
            u[:, k] = np.asarray(sc.actuators.rho) * sig.v0
            rates[:, k] = [*sig.betahat_dot, sig.betahat_F_dot]
            signals.append(sig)
        return u, rates, signals


@pytest.fixture(scope="module")
def recorded():
    out = {}
    for key, (name, overrides) in SCENARIOS.items():
        unset = ["controller.mtn"] if key in GRID else []
        sc = mtnftc.load_scenario(name, overrides, unset)
        result = mtnftc.simulate(sc)
        assert result.success, (key, result.status, result.message)
        out[key] = Recorded(sc, result)
    return out


def _load_python(folder, prefix):
    path = folder / f"{prefix}.py"
    spec = importlib.util.spec_from_file_location(f"exported_{prefix}_{id(folder)}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class CController:
    """An exported C controller built as a shared library, called through ctypes."""

    def __init__(self, folder, prefix, n, p, stuck=0):
        lib = folder / f"lib{prefix}.so"
        cmd = [CC, *CFLAGS, "-shared", "-fPIC", str(folder / f"{prefix}.c"), "-o", str(lib)]
        proc = subprocess.run([*cmd, "-lm"], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        self.lib = ctypes.CDLL(str(lib))
        self.n, self.p, self.stuck = n, p, stuck

        class State(ctypes.Structure):
            _fields_ = [("betahat", ctypes.c_double * n), ("betahat_F", ctypes.c_double)]
            if stuck:  # the stuck slots' values, after the estimates
                _fields_ = [*_fields_, ("stuck", ctypes.c_double * stuck)]

        self.State = State
        dp, d, i = ctypes.POINTER(ctypes.c_double), ctypes.c_double, ctypes.c_int
        self._control = getattr(self.lib, f"{prefix}_control")
        self._control.argtypes = [d, dp, dp, d, i, i, *([dp] if stuck else []), dp, dp]
        self._step = getattr(self.lib, f"{prefix}_step")
        self._step.argtypes = [d, dp, i, i, ctypes.POINTER(State), dp]
        getattr(self.lib, f"{prefix}_init").argtypes = [ctypes.POINTER(State)]
        self._init = getattr(self.lib, f"{prefix}_init")
        if stuck:
            self._set_stuck = getattr(self.lib, f"{prefix}_set_stuck")
            self._set_stuck.argtypes = [ctypes.POINTER(State), i, d]

    @staticmethod
    def _vec(values):
        return (ctypes.c_double * len(values))(*values)

    def control(self, t, x, betahat, betahat_F, mode, phase, stuck=None):
        u, rates = self._vec([0.0] * self.p), self._vec([0.0] * (self.n + 1))
        given = [self._vec(stuck)] if self.stuck else []
        status = self._control(
            t, self._vec(x), self._vec(betahat), betahat_F, mode, phase, *given, u, rates
        )
        return status, list(u), list(rates)

    def set_stuck(self, state, slot, value):
        return self._set_stuck(ctypes.byref(state), slot, value)

    def init(self):
        state = self.State()
        self._init(ctypes.byref(state))
        return state

    def step(self, t, x, mode, phase, state):
        u = self._vec([0.0] * self.p)
        status = self._step(t, self._vec(x), mode, phase, ctypes.byref(state), u)
        return status, list(u)


def _assert_close(got, want, what):
    """Equal to RTOL relative to the series' peak (the commands cross zero).

    A series that is 0 throughout (betahat_F's rate without the external-fault term)
    must be exactly 0.
    """
    got, want = np.asarray(got), np.asarray(want)
    scale = np.max(np.abs(want), axis=-1, keepdims=True)
    scale = np.where(scale == 0.0, 1.0, scale)
    err = np.max(np.abs(got - want) / scale)
    assert err <= RTOL, f"{what}: max error {err:.3g} of the peak"


def _python_outputs(module, rec):
    u, rates = [], []
    for k, t in enumerate(rec.t):
        uk, rk = module.control(
            float(t), list(rec.x[:, k]), list(rec.b[:, k]), float(rec.bF[k]),
            int(rec.mode[k]), int(rec.phase[k]),
        )  # fmt: skip
        u.append(uk)
        rates.append(rk)
    return np.array(u).T, np.array(rates).T


@pytest.mark.parametrize("key", list(SCENARIOS))
def test_python_export_matches_the_simulator(key, recorded, tmp_path):
    rec = recorded[key]
    prefix = f"ctrl_{key}"
    export(rec.sc, "python", tmp_path, prefix=prefix, force=True)
    module = _load_python(tmp_path, prefix)
    u_want, rates_want, _ = rec.expected()
    # the simulator's own recorded commands are the same law
    _assert_close(u_want, [rec.result[f"u{j + 1}"] for j in range(rec.sc.p)], "simulator u")
    u, rates = _python_outputs(module, rec)
    _assert_close(u, u_want, f"{key}: python u")
    _assert_close(rates, rates_want, f"{key}: python dbetahat")
    # every mode and fault phase of the scenario was exercised
    assert set(rec.phase) == set(range(module.PHASES)), set(rec.phase)
    assert len(set(rec.mode)) >= 2


@needs_cc
@pytest.mark.parametrize("key", list(SCENARIOS))
def test_c_export_matches_the_simulator(key, recorded, tmp_path):
    rec = recorded[key]
    prefix = f"ctrl_{key}"
    export(rec.sc, "c", tmp_path / "c", prefix=prefix)
    lib = CController(tmp_path / "c", prefix, rec.sc.n, rec.sc.p)
    u_want, rates_want, _ = rec.expected()
    u, rates = [], []
    for k, t in enumerate(rec.t):
        status, uk, rk = lib.control(
            float(t), rec.x[:, k], rec.b[:, k], float(rec.bF[k]),
            int(rec.mode[k]), int(rec.phase[k]),
        )  # fmt: skip
        assert status == 0, (k, status)
        u.append(uk)
        rates.append(rk)
    _assert_close(np.array(u).T, u_want, f"{key}: C u")
    _assert_close(np.array(rates).T, rates_want, f"{key}: C dbetahat")


@pytest.mark.parametrize("inputs", ["errors+reference", "states"])
def test_other_inputs_on_a_recorded_trajectory(inputs, recorded, tmp_path):
    """The MTN input kinds not simulated above, on Example 1's trajectory."""
    rec = recorded["ex1"]
    base = rec.sc.controller
    ctrl = Controller(
        base.q_m, base.mu, base.c, base.Lambda, base.c_F, base.Lambda_F,
        MTNBasis("full", 2), inputs, base.fault_aware, base.betahat0, base.betahat_F0,
    )  # fmt: skip
    sc = mtnftc.Scenario(
        rec.sc.name, rec.sc.plant, rec.sc.actuators, rec.sc.reference, rec.sc.funnel, ctrl,
        rec.sc.switching, rec.sc.simulation,
    )  # fmt: skip
    other = Recorded.__new__(Recorded)
    other.__dict__.update(rec.__dict__, sc=sc)
    # the code is compared, not the loop: force past a failing sampled check ("states")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        export(sc, "python", tmp_path, prefix="other", force=True)
    u, rates = _python_outputs(_load_python(tmp_path, "other"), other)
    u_want, rates_want, _ = other.expected()
    _assert_close(u, u_want, f"{inputs}: python u")
    _assert_close(rates, rates_want, f"{inputs}: python dbetahat")


def test_tables_are_what_the_controller_knows(recorded):
    rec = recorded["ex1"]
    data = controller_data(rec.sc)
    # by hand, mode 1 (hbar = [4, 2]), rho = [1.2, 0.8]: healthy 4*1.2 + 2*0.8 = 6.4;
    # from 0.5 s, w_1 = 0.5 and actuator 2 locked at 10: 0.5*4*1.2 = 2.4, locked 2*10 = 20
    assert data.h_prime[0] == pytest.approx((6.4, 2.4), rel=1e-15)
    assert data.locked_sum[0] == pytest.approx((0.0, 20.0), rel=1e-15)
    assert data.h_prime[1] == pytest.approx((2 * 1.2 + 0.8, 2 * 0.5 * 1.2), rel=1e-15)
    for seg in ClosedLoop(rec.sc).segments():
        assert data.h_prime[seg.mode - 1][seg.phase] == seg.ctrl_h_prime
        assert data.locked_sum[seg.mode - 1][seg.phase] == seg.ctrl_locked_sum
    # fault_aware = false (Example 2's variant): the healthy h' and no locked sum throughout
    unaware = controller_data(recorded["ex2"].sc)
    assert unaware.h_prime[0] == pytest.approx((2 * 0.9 + 2 * 1.1,) * 3, rel=1e-15)
    assert unaware.locked_sum == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _zoh_expected(rec, sig, k, T):
    """b(k+1) = e^(-Lambda T) b + (1 - e^(-Lambda T)) / Lambda * z^2 S^T S / (2 c^2)."""
    ctrl = rec.sc.controller
    lam = np.array([*ctrl.Lambda, ctrl.Lambda_F])
    c = np.array([*ctrl.c, ctrl.c_F])
    z = np.array([*sig.z, sig.z[-1]])
    ss = np.array([*sig.norm_sq, sig.norm_sq[-1]])
    forcing = z**2 * ss / (2 * c**2)
    b = np.array([*rec.b[:, k], rec.bF[k]])
    return np.exp(-lam * T) * b + (1 - np.exp(-lam * T)) / lam * forcing


@pytest.mark.parametrize("key", ["ex1", "demo"])
def test_step_is_the_zero_order_hold_update(key, recorded, tmp_path):
    rec = recorded[key]
    T = 0.004
    u_want, _, signals = rec.expected()
    export(rec.sc, "python", tmp_path / "py", prefix="zoh", sample_time=T)
    module = _load_python(tmp_path / "py", "zoh")
    assert module.SAMPLE_TIME == T
    lib = None
    if CC is not None:
        export(rec.sc, "c", tmp_path / "c", prefix="zoh", sample_time=T)
        lib = CController(tmp_path / "c", "zoh", rec.sc.n, rec.sc.p)
        assert f"#define ZOH_SAMPLE_TIME {T!r}" in (tmp_path / "c" / "zoh.h").read_text()
    for k in range(0, rec.t.size, max(1, rec.t.size // 12)):
        want = _zoh_expected(rec, signals[k], k, T)
        args = (float(rec.t[k]), list(rec.x[:, k]), int(rec.mode[k]), int(rec.phase[k]))
        state = module.State(rec.b[:, k], rec.bF[k])
        u = module.step(*args[:2], *args[2:], state)
        got = np.array([*state.betahat, state.betahat_F])
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))
        np.testing.assert_allclose(u, u_want[:, k], rtol=RTOL, atol=RTOL * np.abs(u_want).max())
        if lib is not None:
            cstate = lib.State((ctypes.c_double * rec.sc.n)(*rec.b[:, k]), rec.bF[k])
            status, cu = lib.step(*args[:2], *args[2:], cstate)
            assert status == 0
            cgot = np.array([*cstate.betahat, cstate.betahat_F])
            np.testing.assert_allclose(cgot, want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))
            np.testing.assert_allclose(cu, u, rtol=RTOL, atol=RTOL * np.abs(u_want).max())
    # init: the scenario's betahat(0)
    state = module.init()
    assert state.betahat == list(rec.sc.controller.betahat0)
    assert state.betahat_F == 0.4
    if lib is not None:
        cstate = lib.init()
        assert list(cstate.betahat) == list(rec.sc.controller.betahat0)
        assert cstate.betahat_F == 0.4


@pytest.mark.parametrize(("kind", "order"), [("pure", 3), ("full", 3), ("full", 1)])
def test_exported_norm_sq_is_the_basis(kind, order, tmp_path):
    """The exported S^T S against MTNBasis.norm_sq (products of features) for q = 1..6."""
    from mtnftc.export.basis import norm_sq_code

    (tmp_path / "basis.py").write_text(norm_sq_code(kind, "python", order), encoding="utf-8")
    norm_sq = _load_python(tmp_path, "basis")._norm_sq
    rng = np.random.default_rng(3)
    basis = MTNBasis(kind, order)
    for q in range(1, 7):
        chi = rng.uniform(-1.7, 1.7, size=q)
        want = float(basis.norm_sq(chi))
        assert norm_sq(list(chi)) == pytest.approx(want, rel=1e-13)


def test_python_export_imports_only_math(recorded, tmp_path):
    export(recorded["demo"].sc, "python", tmp_path, prefix="only_math")
    tree = ast.parse((tmp_path / "only_math.py").read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module)
    assert imported == {"math"}
    code = "import sys; sys.path.insert(0, '.'); import only_math; only_math.init(); "
    code += "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'mtnftc')))"
    proc = subprocess.run(
        [sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@needs_cc
@pytest.mark.skipif(shutil.which("make") is None, reason="no make on the PATH")
def test_makefile_builds_library_and_example(recorded, tmp_path):
    folder = tmp_path / "ex"
    CliRunner().invoke(cli, ["export", "paper-example-2", "--lang", "c", "--out", str(folder)])
    flags = "CFLAGS=" + " ".join(CFLAGS)
    proc = subprocess.run(["make", flags], cwd=folder, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (folder / "libpaper_example_2.a").is_file()
    run = subprocess.run(["./paper_example_2_example"], cwd=folder, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert len(lines) == 10 and lines[0].startswith("t = 0.0000")
    # an export over its own built folder is accepted with --force
    res = CliRunner().invoke(
        cli, ["export", "paper-example-2", "--lang", "c", "--out", str(folder), "--force"]
    )
    assert res.exit_code == 0, res.output
    assert not (folder / "libpaper_example_2.a").exists()  # replaced as a whole


@needs_cc
def test_c_rejects_bad_mode_phase_and_funnel(recorded, tmp_path):
    rec = recorded["ex1"]
    export(rec.sc, "c", tmp_path, prefix="bad")
    lib = CController(tmp_path, "bad", 3, 2)
    x, b = [0.01, 0.1, 0.1], [0.3, 0.2, 0.1]
    assert lib.control(0.0, x, b, 0.4, 1, 0)[0] == 0
    assert lib.control(0.0, x, b, 0.4, 3, 0)[0] == 1  # modes are 1..2
    assert lib.control(0.0, x, b, 0.4, 0, 0)[0] == 1
    assert lib.control(0.0, x, b, 0.4, 1, 2)[0] == 2  # phases are 0..1
    assert lib.control(0.0, [3.5, 0.1, 0.1], b, 0.4, 1, 0)[0] == 3  # upper edge 3 at t = 0
    assert lib.control(0.0, [float("nan"), 0.1, 0.1], b, 0.4, 1, 0)[0] == 3
    state = lib.init()
    status, _ = lib.step(0.0, [3.5, 0.1, 0.1], 1, 0, state)
    assert status == 3 and list(state.betahat) == b  # kept (the initial estimates)
    message = lib.lib.bad_status_message
    message.restype = ctypes.c_char_p
    assert message(3) == b"tracking error outside the funnel"


def _cli(*args):
    return CliRunner().invoke(cli, ["export", *args])


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--lang", "fortran"], ["--lang", "fortran"]),
        (["--lang", "c", "--prefix", "9lives"], ["prefix", "not a C identifier"]),
        (["--lang", "c", "--prefix", "my-ctrl"], ["prefix", "not a C identifier"]),
        (["--lang", "python", "--prefix", "while"], ["prefix", "reserved"]),
        (["--lang", "c", "--prefix", "_Ctrl"], ["prefix", "reserved in C"]),
        (["--lang", "c", "--sample-time", "0"], ["sample_time", "> 0"]),
        (["--lang", "c", "--sample-time", "60"], ["sample_time", "horizon"]),
        (["--lang", "c", "--set", "controller.q_m=-1"], ["controller.q_m"]),
    ],
)
def test_cli_rejects_bad_input(args, words, tmp_path):
    out = tmp_path / "out"
    res = _cli("paper-example-1", "--out", str(out), *args)
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtnftc: error: "), res.stderr
    assert all(word in lines[0] for word in words), lines[0]
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_cli_refuses_a_non_empty_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    res = _cli("paper-example-1", "--lang", "c", "--out", str(out))
    assert res.exit_code == 2 and "not empty" in res.stderr, res.output
    res = _cli("paper-example-1", "--lang", "c", "--out", str(out), "--force")
    assert res.exit_code == 2 and "notes.txt" in res.stderr, res.output
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    res = _cli("paper-example-1", "--lang", "python", "--out", str(tmp_path / "new"))
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == [
        "export.json",
        "paper_example_1.py",
        "scenario.toml",
    ]


def test_nothing_half_written(tmp_path, monkeypatch, example2):
    """A write failing midway leaves an earlier export as it was, and no stage behind."""
    out = export(example2, "python", tmp_path / "out")
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    class Failing(str):
        def encode(self, *args):
            raise OSError(28, "No space left on device")

    module = sys.modules["mtnftc.export.core"]  # (the attribute mtnftc.export is the function)
    real = module.export_files
    monkeypatch.setattr(module, "export_files", lambda *a: {**real(*a), "zz.py": Failing("x")})
    with pytest.raises((OSError, OutputWriteError)):
        export(example2, "python", out, force=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_library_rejections(example1, tmp_path):
    with pytest.raises(ScenarioError, match="lang: must be one of c, python"):
        export(example1, "rust", tmp_path / "a")
    with pytest.raises(ScenarioError, match="sample_time: must be finite"):
        export(example1, "c", tmp_path / "a", sample_time=float("inf"))
    with pytest.raises(ScenarioError, match="prefix: expected a string"):
        export(example1, "c", tmp_path / "a", prefix=3)
    (tmp_path / "file").write_text("x", encoding="utf-8")
    with pytest.raises(OutputFolderError, match="not a folder"):
        export(example1, "c", tmp_path / "file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    assert mtnftc.export is export


def test_a_broken_line_is_caught(recorded, tmp_path):
    """c_F^2 printed as c_F in the Python export: the comparison above must fail."""
    rec = recorded["ex1"]
    export(rec.sc, "python", tmp_path, prefix="broken")
    path = tmp_path / "broken.py"
    text = path.read_text(encoding="utf-8")
    c_F = rec.sc.controller.c_F
    line = f"_C_F2, _TWO_C_F2 = {c_F**2!r}, {2 * c_F**2!r}"
    assert line in text
    path.write_text(text.replace(line, f"_C_F2, _TWO_C_F2 = {c_F!r}, {2 * c_F!r}"), "utf-8")
    u, rates = _python_outputs(_load_python(tmp_path, "broken"), rec)
    u_want, rates_want, _ = rec.expected()
    with pytest.raises(AssertionError, match="max error"):
        _assert_close(u, u_want, "broken u")
    with pytest.raises(AssertionError, match="max error"):
        _assert_close(rates, rates_want, "broken dbetahat")


def test_default_prefix_and_deterministic_output(example1, tmp_path):
    from mtnftc.export.core import default_prefix

    assert default_prefix("paper-example-1") == "paper_example_1"
    assert default_prefix("4 state!") == "mtn_4_state"
    assert default_prefix("int") == "mtn_int"
    a = export(example1, "c", tmp_path / "a")
    b = export(example1, "c", tmp_path / "b")
    for name in ("paper_example_1.c", "paper_example_1.h", "Makefile", "export.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert not list(itertools.islice((tmp_path).glob(".*partial"), 1))


def test_reference_derivatives_and_the_two_printers(tmp_path):
    """A y_d with most functions, on states+reference: both printers, the simulator's y_d."""
    y_d = "0.1*sin(t) + exp(-t)*atan(t)/sqrt(2 + t) + 0.1*tanh(t)*cosh(t)*log(3 + t) + pi/40"
    sc = mtnftc.load_scenario(
        "paper-example-2",
        [f"reference.y_d='{y_d}'", "controller.mtn.inputs='states+reference'"],
    )
    # this y_d leaves the funnel sampled at 0.01 s; the printers are what is compared
    with pytest.warns(UserWarning, match="exported although the sampled simulation"):
        export(sc, "python", tmp_path / "py", prefix="ref", force=True)
    module = _load_python(tmp_path / "py", "ref")
    times = np.array([0.0, 0.37, 1.9, 4.25])
    for k in range(3):  # y_d, y_d', y_d'' (n = 2)
        want = sc.reference.evaluate(times, k)
        got = [module._reference(float(t))[k] for t in times]
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
    if CC is None:
        return
    with pytest.warns(UserWarning, match="exported although"):
        export(sc, "c", tmp_path / "c", prefix="ref", force=True)
    lib = CController(tmp_path / "c", "ref", 2, 2)
    for t in times:
        x = [float(sc.reference.evaluate(t)) + 0.05, -0.3]
        args = (float(t), x, [0.2, 0.7], 0.4, 2, 1)
        status, cu, crates = lib.control(*args)
        u, rates = module.control(*args)
        assert status == 0
        np.testing.assert_allclose(cu, u, rtol=1e-13)
        np.testing.assert_allclose(crates, rates, rtol=1e-13)


def test_scenario_name_never_reaches_the_code_as_text(tmp_path, example1_dict):
    """A name that would close a C comment or a docstring is printed made safe."""
    example1_dict["name"] = 'evil */ int x; /* """ import os'
    sc = mtnftc.scenario_from_dict(example1_dict)
    export(sc, "python", tmp_path / "py", prefix="evil")
    text = (tmp_path / "py" / "evil.py").read_text(encoding="utf-8")
    assert "import os" not in text and text.count('"""') % 2 == 0
    _load_python(tmp_path / "py", "evil")
    export(sc, "c", tmp_path / "c", prefix="evil")
    assert "*/ int x" not in (tmp_path / "c" / "evil.c").read_text(encoding="utf-8")
    if CC is not None:
        CController(tmp_path / "c", "evil", 3, 2)  # compiles without a warning


def test_python_rejects_bad_mode_phase_and_funnel(example1, tmp_path):
    export(example1, "python", tmp_path, prefix="badpy")
    m = _load_python(tmp_path, "badpy")
    x, b = [0.01, 0.1, 0.1], [0.3, 0.2, 0.1]
    m.control(0.0, x, b, 0.4, 2, 1)
    for mode, phase, word in ((3, 0, "mode 3 outside 1..2"), (1, 2, "phase 2 outside 0..1")):
        with pytest.raises(ValueError, match=word):
            m.control(0.0, x, b, 0.4, mode, phase)
    state = m.init()
    with pytest.raises(ValueError, match="outside the funnel"):
        m.step(0.0, [-2.5, 0.1, 0.1], 1, 0, state)  # lower edge -0.8 * 3 = -2.4 at t = 0
    assert state.betahat == [0.0, 0.0, 0.0] and state.betahat_F == 0.0


# -- a gradual loss of effectiveness (ramp) and stuck actuators ---------------------------

_LOE = '{{actuator={}, kind="loss_of_effectiveness", time={}, w={}{}}}'
TIME_VARYING = {
    # two overlapping ramps: on [0.45, 0.8) actuator 1's has ended (the clip at 1) while
    # actuator 2's goes on
    "ramp": (
        "paper-example-1",
        [
            *GAINS,
            "controller.c=[1.2, 0.9, 1.1]",
            "controller.Lambda=[0.7, 1.4, 2.1]",
            "controller.betahat0=[0.3, 0.2, 0.1]",
            "actuators.rho=[1.2, 0.8]",
            "actuators.faults[0]=" + _LOE.format(1, 0.2, 0.5, ", ramp=0.25"),
            "actuators.faults[1]=" + _LOE.format(2, 0.3, 0.6, ", ramp=0.5"),
            "plant.external_fault.time=0.8",
            "switching.dwell=0.3",
            "simulation.t_final=1.0",
        ],
    ),
    # two stuck slots: actuator 1 (after a loss of effectiveness, so v1 != u1) on
    # [0.4, 0.5), actuator 2 from 0.55
    "stuck": (
        "paper-example-2",
        [
            *GAINS,
            "controller.c=[1.2, 0.8]",
            "controller.Lambda=[0.7, 1.9]",
            "actuators.rho=[0.9, 1.1]",
            "actuators.faults=[" + _LOE.format(1, 0.2, 0.5, "") + ", "
            '{actuator=1, kind="stuck", time=0.4, until=0.5}, '
            '{actuator=2, kind="stuck", time=0.55}]',
            "plant.external_fault.time=0.3",
            "switching.dwell=0.35",
            "simulation.t_final=1.0",
        ],
    ),
    # both: actuator 2 sticks at 0.5 while actuator 1's ramp runs (0.3 to 0.7)
    "both": (
        "paper-example-1",
        [
            *GAINS,
            "controller.c=[1.2, 0.9, 1.1]",
            "controller.Lambda=[0.7, 1.4, 2.1]",
            "actuators.rho=[1.2, 0.8]",
            "actuators.faults[0]=" + _LOE.format(1, 0.3, 0.5, ", ramp=0.4"),
            'actuators.faults[1]={actuator=2, kind="stuck", time=0.5}',
            "plant.external_fault.time=0.8",
            "switching.dwell=0.3",
            "simulation.t_final=1.2",
        ],
    ),
}


def _segment_of(segments, t, mode, phase):
    """Return the segment a recorded point lies on (a breakpoint's two points: by phase, mode)."""
    return next(
        s for s in segments if s.start <= t <= s.end and (s.mode, s.phase) == (mode, phase)
    )


def _simulator_law(rec):
    """Return the simulator's u (p, T) and rates (n + 1, T): ClosedLoop.law at each point."""
    sc, loop = rec.sc, ClosedLoop(rec.sc)
    segments = loop.segments()
    u = np.empty((sc.p, rec.t.size))
    rates = np.empty((sc.n + 1, rec.t.size))
    for k, t in enumerate(rec.t):
        seg = _segment_of(segments, t, rec.mode[k], rec.phase[k])
        _, v0, r, _ = loop.law(t, rec.y[:, k], seg)
        u[:, k] = np.asarray(sc.actuators.rho) * v0
        rates[:, k] = r
    return u, rates


@pytest.fixture(scope="module")
def time_varying():
    out = {}
    for key, (name, overrides) in TIME_VARYING.items():
        sc = mtnftc.load_scenario(name, overrides)
        result = mtnftc.simulate(sc)
        assert result.success, (key, result.status, result.message)
        rec = Recorded(sc, result)
        loop = ClosedLoop(sc)
        rec.y = np.array([result[name] for name in loop.state_names])
        rec.stuck = rec.y[loop.stuck_start :]  # the simulator's v<j>_stuck series
        rec.want = _simulator_law(rec)
        _assert_close(rec.want[0], [result[f"u{j + 1}"] for j in range(sc.p)], "simulator u")
        out[key] = rec
    return out


def _tv_python(module, rec):
    """The Python export's control and step along ``rec``, the stuck slots set from the run."""
    stuck = getattr(module, "STUCK", 0)
    u, rates, u_step = [], [], []
    for k, t in enumerate(rec.t):
        args = [float(t), list(rec.x[:, k]), list(rec.b[:, k]), float(rec.bF[k])]
        extra = [list(rec.stuck[:, k])] if stuck else []
        uk, rk = module.control(*args, int(rec.mode[k]), int(rec.phase[k]), *extra)
        state = module.State(rec.b[:, k], rec.bF[k])
        for slot in range(stuck):
            module.set_stuck(state, slot, float(rec.stuck[slot, k]))
        u_step.append(module.step(float(t), args[1], int(rec.mode[k]), int(rec.phase[k]), state))
        u.append(uk)
        rates.append(rk)
    return np.array(u).T, np.array(rates).T, np.array(u_step).T


@pytest.mark.parametrize("key", list(TIME_VARYING))
def test_python_export_of_ramps_and_stuck_actuators(key, time_varying, tmp_path):
    rec = time_varying[key]
    export(rec.sc, "python", tmp_path, prefix=f"tv_{key}")
    module = _load_python(tmp_path, f"tv_{key}")
    u, rates, u_step = _tv_python(module, rec)
    u_want, rates_want = rec.want
    _assert_close(u, u_want, f"{key}: python u")
    _assert_close(rates, rates_want, f"{key}: python dbetahat")
    _assert_close(u_step, u_want, f"{key}: python step's u")
    assert set(rec.phase) == set(range(module.PHASES))
    assert hasattr(module, "set_stuck") == (key != "ramp")
    assert hasattr(module, "h_prime") == (key != "stuck")
    if key != "ramp":  # the stuck values were there to use: nonzero where a slot is in force
        assert np.all(np.abs(rec.stuck[:, -1]) > 0.1)


@needs_cc
@pytest.mark.parametrize("key", list(TIME_VARYING))
def test_c_export_of_ramps_and_stuck_actuators(key, time_varying, tmp_path):
    rec, sc = time_varying[key], time_varying[key].sc
    export(sc, "c", tmp_path, prefix=f"tv_{key}")
    slots = len(sc.actuators.stuck_faults)
    lib = CController(tmp_path, f"tv_{key}", sc.n, sc.p, slots)
    u, rates, u_step = [], [], []
    for k, t in enumerate(rec.t):
        x, b, mode, phase = rec.x[:, k], rec.b[:, k], int(rec.mode[k]), int(rec.phase[k])
        status, uk, rk = lib.control(
            float(t), x, b, float(rec.bF[k]), mode, phase, rec.stuck[:, k]
        )
        assert status == 0, (k, status)
        state = lib.State((ctypes.c_double * sc.n)(*b), rec.bF[k])
        for slot in range(slots):
            assert lib.set_stuck(state, slot, float(rec.stuck[slot, k])) == 0
        status, us = lib.step(float(t), x, mode, phase, state)
        assert status == 0, (k, status)
        u.append(uk)
        rates.append(rk)
        u_step.append(us)
    u_want, rates_want = rec.want
    _assert_close(np.array(u).T, u_want, f"{key}: C u")
    _assert_close(np.array(rates).T, rates_want, f"{key}: C dbetahat")
    _assert_close(np.array(u_step).T, u_want, f"{key}: C step's u")


def test_ramp_and_stuck_tables(time_varying, tmp_path):
    """The tables by hand, and the exported h'(t) against PhaseInputs.h_prime at any t."""
    sc = time_varying["ramp"].sc
    data = controller_data(sc)
    assert data.stuck_slot is None and data.stuck == 0
    ramps = data.ramps
    # actuator 1 ramps to 0.5 on [0.2, 0.45), actuator 2 to 0.6 on [0.3, 0.8); on [0.45, 0.8)
    # actuator 1's ramp has ended but the phase ramps: its row keeps the ramp (clipped)
    assert ramps.w == ((1.0, 1.0), (0.5, 1.0), (0.5, 0.6), (0.5, 0.6), (0.5, 0.6))
    assert ramps.start == ((0.0, 0.0), (0.2, 0.0), (0.2, 0.3), (0.2, 0.3), (0.0, 0.0))
    assert ramps.end == ((0.0, 0.0), (0.45, 0.0), (0.45, 0.8), (0.45, 0.8), (0.0, 0.0))
    export(sc, "python", tmp_path / "ramp", prefix="ramp")
    module = _load_python(tmp_path / "ramp", "ramp")
    # mode 1 (hbar 4, 2), rho 1.2, 0.8, t = 0.6: w = 0.5 and 1 - 0.4 * 0.3 / 0.5 = 0.76
    assert module.h_prime(0.6, 1, 3) == pytest.approx(0.5 * 4 * 1.2 + 0.76 * 2 * 0.8, rel=1e-14)
    # mode 2 (hbar 2, 1), t = 0.25: w_1 = 1 - 0.5 * 0.05 / 0.25 = 0.9
    assert module.h_prime(0.25, 2, 1) == pytest.approx(0.9 * 2 * 1.2 + 1 * 0.8, rel=1e-14)
    phases, rho = sc.actuators.phases(), sc.actuators.rho
    for t in np.linspace(0.0, 1.2, 61):  # before, on and after each phase: the clip both ways
        for q, phase in enumerate(phases):
            for mode, m in enumerate(sc.plant.modes, start=1):
                want = phase.h_prime(m.hbar, rho, t)
                assert module.h_prime(float(t), mode, q) == pytest.approx(want, rel=1e-14)
    # unaware of faults, with a ramp from t = 0: phase 0's ramp in every phase
    unaware = mtnftc.load_scenario(
        "paper-example-1",
        ["actuators.faults[0]=" + _LOE.format(1, 0.0, 0.5, ", ramp=0.25"),
         "controller.fault_aware=false"],
    )  # fmt: skip
    ramps = controller_data(unaware).ramps
    assert ramps.w == ((0.5, 1.0),) * 3 and ramps.end == ((0.25, 0.0),) * 3
    # the same loss at once: no ramp anywhere
    assert controller_data(mtnftc.load_scenario("paper-example-1")).ramps is None
    # stuck: slots per phase as the controller compensates them
    stuck = controller_data(time_varying["stuck"].sc)
    assert stuck.ramps is None
    assert stuck.stuck_slot == ((-1, -1), (-1, -1), (0, -1), (-1, -1), (-1, 1))
    assert stuck.stuck_notes == (
        "actuator 1 (v1_stuck), from t = 0.4 s until 0.5 s",
        "actuator 2 (v2_stuck), from t = 0.55 s",
    )
    assert stuck.locked_sum == ((0.0,) * 5,) * 2  # the values are the host's
    name, overrides = TIME_VARYING["stuck"]
    quiet = mtnftc.load_scenario(name, [*overrides, "controller.locked_compensation=false"])
    assert controller_data(quiet).stuck_slot == ((-1, -1),) * 5


def test_exports_without_ramps_or_stuck_are_unchanged(recorded, tmp_path):
    """No ramp and no stuck fault: the constant tables, no h'(t), no stuck slots."""
    for key, rec in recorded.items():
        data = controller_data(rec.sc)
        assert (data.ramps, data.stuck_slot, data.stuck) == (None, None, 0), key
        export(rec.sc, "c", tmp_path / key / "c", prefix="same")
        export(rec.sc, "python", tmp_path / key / "py", prefix="same")
        c = (tmp_path / key / "c" / "same.c").read_text(encoding="utf-8")
        c += (tmp_path / key / "c" / "same.h").read_text(encoding="utf-8")
        py = (tmp_path / key / "py" / "same.py").read_text(encoding="utf-8")
        assert "static const double H_PRIME[MODES][PHASES] = {{" in c
        assert "hp = H_PRIME[mode - 1][phase];" in c and "H_PRIME = ((" in py
        for word in ("stuck", "STUCK", "HBAR", "RAMP_", "h_prime(", "ramp"):
            assert word not in c and word not in py, (key, word)
        assert "int same_control(double t, const double *x, const double *betahat, double " in c
        assert "def control(t, x, betahat, betahat_F, mode, phase):" in py


@needs_cc
def test_c_set_stuck_rejects_a_bad_slot_or_value(time_varying, tmp_path):
    sc = time_varying["stuck"].sc
    export(sc, "c", tmp_path, prefix="bads")
    lib = CController(tmp_path, "bads", sc.n, sc.p, 2)
    header = (tmp_path / "bads.h").read_text(encoding="utf-8")
    assert "#define BADS_STUCK 2" in header
    assert " *   slot 1: actuator 2 (v2_stuck), from t = 0.55 s" in header
    state = lib.init()
    assert list(state.stuck) == [0.0, 0.0]  # 0 until set
    for slot, value, status in ((2, 1.5, 5), (-1, 1.5, 5), (0, float("nan"), 6)):
        assert lib.set_stuck(state, slot, value) == status
    assert lib.set_stuck(state, 1, float("inf")) == 6
    assert list(state.stuck) == [0.0, 0.0]  # nothing set
    assert lib.set_stuck(state, 1, -2.75) == 0 and list(state.stuck) == [0.0, -2.75]
    message = lib.lib.bads_status_message
    message.restype = ctypes.c_char_p
    assert message(5) == b"stuck slot outside 0..BADS_STUCK - 1"
    assert message(6) == b"stuck value not finite"


def test_python_set_stuck_rejects_a_bad_slot_or_value(time_varying, tmp_path):
    export(time_varying["stuck"].sc, "python", tmp_path, prefix="badsp")
    m = _load_python(tmp_path, "badsp")
    state = m.init()
    assert m.STUCK == 2 and state.stuck == [0.0, 0.0]
    with pytest.raises(ValueError, match=r"stuck slot 2 outside 0\.\.1"):
        m.set_stuck(state, 2, 1.5)
    with pytest.raises(ValueError, match=r"stuck slot -1 outside 0\.\.1"):
        m.set_stuck(state, -1, 1.5)
    with pytest.raises(TypeError, match="stuck slot must be an int, got float"):
        m.set_stuck(state, 1.0, 1.5)
    with pytest.raises(ValueError, match="stuck value nan for slot 0 is not finite"):
        m.set_stuck(state, 0, float("nan"))
    assert state.stuck == [0.0, 0.0]
    m.set_stuck(state, 1, -2.75)
    assert state.stuck == [0.0, -2.75]
    with pytest.raises(ValueError, match="1 stuck values, expected STUCK = 2"):
        m.control(0.0, [0.01, 0.1], [0.2, 0.1], 0.4, 1, 0, [1.0])
    assert "slot 0: actuator 1 (v1_stuck), from t = 0.4 s until 0.5 s" in m.__doc__


_BREAKS = {  # (scenario, line, broken line) per language: the clip, the stuck term
    ("python", "ramp"): (
        "frac = min(max((t - a) / (b - a), 0.0), 1.0)",
        "frac = (t - a) / (b - a)",
    ),
    ("python", "stuck"): (
        "total += HBAR[mode - 1][j] * stuck[slot]",
        "total += HBAR[mode - 1][j] * 0.0 * stuck[slot]",
    ),
    ("c", "ramp"): (
        "frac = frac < 0.0 ? 0.0 : (frac > 1.0 ? 1.0 : frac);",
        "frac = frac < 0.0 ? 0.0 : frac;",
    ),
    ("c", "stuck"): (
        "if (slot >= 0) total += HBAR[mode - 1][j] * stuck[slot];",
        "if (slot >= 0) total += HBAR[mode - 1][j] * 0.0 * stuck[slot];",
    ),
}


@pytest.mark.parametrize(("lang", "key"), list(_BREAKS))
def test_a_broken_clip_or_stuck_term_is_caught(lang, key, time_varying, tmp_path):
    if lang == "c" and CC is None:
        pytest.skip("no C compiler (cc or gcc) on the PATH")
    rec = time_varying[key]
    export(rec.sc, lang, tmp_path, prefix="broken")
    path = tmp_path / ("broken.py" if lang == "python" else "broken.c")
    line, broken = _BREAKS[lang, key]
    text = path.read_text(encoding="utf-8")
    assert text.count(line) == 1
    path.write_text(text.replace(line, broken), encoding="utf-8")
    if lang == "python":
        u = _tv_python(_load_python(tmp_path, "broken"), rec)[0]
    else:
        slots = len(rec.sc.actuators.stuck_faults)
        lib = CController(tmp_path, "broken", rec.sc.n, rec.sc.p, slots)
        u = np.array(
            [
                lib.control(
                    float(t), rec.x[:, k], rec.b[:, k], float(rec.bF[k]),
                    int(rec.mode[k]), int(rec.phase[k]), rec.stuck[:, k],
                )[1]
                for k, t in enumerate(rec.t)
            ]
        ).T  # fmt: skip
    with pytest.raises(AssertionError, match="max error"):
        _assert_close(u, rec.want[0], "broken u")


def test_a_sampled_host_sets_the_stuck_value_once(tmp_path):
    """A host loop: step every sample, set_stuck once at the onset; as the simulator.

    The sampled run of "both" (the ramp, then actuator 2 stuck at 0.5 s): the commands and
    estimates after each sample equal the simulator's. At a breakpoint the sample is the
    last record there (after the jump, on the new segment).
    """
    T = 0.01
    name, overrides = TIME_VARYING["both"]
    sc = mtnftc.load_scenario(
        name, [*overrides, f"implementation.sample_time={T}", f"simulation.output_dt={T}"]
    )
    res = mtnftc.simulate(sc)
    assert res.success, res.message
    k = np.floor(res.t / T + 0.5)
    last = np.flatnonzero((np.diff(k, append=np.inf) != 0) & (res.t < sc.simulation.t_final))
    assert np.all(np.abs(res.t[last] - k[last] * T) <= SAMPLE_TOL * T)  # each a sample
    assert last.size == 120
    export(sc, "python", tmp_path / "py", prefix="host")
    module = _load_python(tmp_path / "py", "host")
    libs = [module]
    if CC is not None:
        export(sc, "c", tmp_path / "c", prefix="host")
        libs.append(CController(tmp_path / "c", "host", sc.n, sc.p, 1))
    for lib in libs:
        state, told = lib.init(), False
        for i in last:
            t, mode, phase = float(res.t[i]), int(res["sigma"][i]), int(res["phase"][i])
            if not told and t >= 0.5 - SAMPLE_TOL * T:  # the host learns the stuck value
                assert res["v2_stuck"][i] != 0.0 and res["v2_stuck"][i - 1] == 0.0
                assert lib.set_stuck(state, 0, float(res["v2_stuck"][i])) in (None, 0)
                told = True
            x = [float(res[f"x{j + 1}"][i]) for j in range(sc.n)]
            u = lib.step(t, x, mode, phase, state)
            if lib is not module:
                assert u[0] == 0, (t, u[0])
                u = u[1]
            want = [res[f"u{j + 1}"][i] for j in range(sc.p)]
            np.testing.assert_allclose(u, want, rtol=1e-12, atol=1e-12 * 40)
            got = [*state.betahat, state.betahat_F]
            want = [*(res[f"betahat_{j + 1}"][i] for j in range(sc.n)), res["betahat"][i]]
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
