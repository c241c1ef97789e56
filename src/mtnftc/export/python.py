"""The Python export: one module ``NAME.py`` that imports only :mod:`math`.

The same functions as the C export: ``init()``, ``step(t, x_measured, mode,
fault_phase, state)`` and ``control(t, x, betahat, betahat_F, mode, phase)``. Numbers
are printed with ``repr`` (they read back as the same doubles).
"""

from __future__ import annotations

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from mtnftc._version import __version__
from mtnftc.export.basis import norm_sq_code
from mtnftc.export.data import ControllerData

__all__ = ["python_files"]


def _num(x: float) -> str:
    return repr(float(x))


def _tuple(values) -> str:
    items = [_num(x) for x in values]
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def _table(rows) -> str:
    items = [_tuple(row) for row in rows]
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def _int_table(rows) -> str:
    items = [
        "(" + ", ".join(str(k) for k in row) + ("," if len(row) == 1 else "") + ")" for row in rows
    ]
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def _reference_code(data: ControllerData) -> str:
    printer = PythonCodePrinter()
    temps, exprs = sp.cse(list(data.reference), symbols=sp.numbered_symbols("r"))
    lines = [
        "def _reference(t):",
        '    """Return [y_d(t), y_d\'(t), ...]: as many as the MTN inputs need (Assumption 2)."""',
    ]
    lines += [f"    {s} = {printer.doprint(e)}" for s, e in temps]
    values = ", ".join(printer.doprint(e) for e in exprs)
    return "\n".join([*lines, f"    return [{values}]", ""])


def _inputs_code(data: ControllerData) -> str:
    base = "z" if data.inputs.startswith("errors") else "x"
    ref = " + list(yd[: i + 2])" if data.inputs.endswith("+reference") else ""
    return f'''\
def _mtn_inputs(i, x, z, yd):
    """Return step i's MTN inputs ({data.inputs})."""
    return list({base}[: i + 1]){ref}
'''


_USAGE = """\
    u = {p}.step(t, x_measured, mode, fault_phase, state)  # every SAMPLE_TIME s
    u, dbetahat = {p}.control(t, x, betahat, betahat_F, mode, phase{stuck})
"""


def _time_varying_words(data: ControllerData) -> str:
    """Return the docstring's words on the ramps and the stuck slots ("" without either)."""
    lines = []
    if data.ramps is not None:
        lines += [
            "On a ramp its h' follows the effectiveness, w_j(t) = 1 + (w_j - 1)",
            "clip((t - start) / (end - start), 0, 1) (h_prime): pass the true t.",
        ]
    if data.stuck:
        lines += [
            "Stuck actuators: their values are known only at run time, so the host sets each",
            "with set_stuck(state, slot, value) (0 until set); in a phase where actuator j is",
            "stuck at slot k the locked sum adds hbar_(n_j,mode) * value[k]:",
            *(f"    slot {k}: {note}" for k, note in enumerate(data.stuck_notes)),
        ]
    return "".join(line + "\n" for line in lines)


def _knowledge(data: ControllerData) -> str:
    """Return the tables of what the controller knows (8), a ramp's and stuck slots' too."""
    ramps, lines = data.ramps, []
    if ramps is None:
        lines += [
            "# What the controller knows (8): h'_(n,k) and the locked sum, "
            "[mode - 1][fault phase].",
            f"H_PRIME = {_table(data.h_prime)}",
        ]
    else:
        lines += [
            "# What the controller knows (8): h'_(n,k)(t) = sum_j w_j(t) HBAR[mode - 1][j]",
            "# RHO[j] (h_prime) with w_j(t) = W[fault phase][j], or where RAMP_END > RAMP_START",
            "# (a ramp in force, [fault phase][j]) from 1 at RAMP_START to W at RAMP_END; and",
            "# the locked sum, [mode - 1][fault phase].",
            f"HBAR = {_table(data.hbar)}",
            f"W = {_table(ramps.w)}",
            f"RAMP_START = {_table(ramps.start)}",
            f"RAMP_END = {_table(ramps.end)}",
        ]
    lines.append(f"LOCKED_SUM = {_table(data.locked_sum)}")
    if data.stuck:
        if ramps is None:
            lines.append(f"HBAR = {_table(data.hbar)}")
        lines += [
            "# The stuck slot whose value adds HBAR[mode - 1][j] * stuck[slot] to the locked",
            "# sum, [fault phase][j] (-1: none).",
            f"STUCK_SLOT = {_int_table(data.stuck_slot)}",
        ]
    return "\n".join(lines)


def _header(data: ControllerData, prefix: str) -> str:
    xi_0, xi_inf, a, s_min, s_max = data.funnel
    usage, errors, count = _USAGE.format(p=prefix, stuck=""), "", ""
    if data.stuck:
        usage = _USAGE.format(p=prefix, stuck=", stuck")
        usage = (
            f"    {prefix}.set_stuck(state, slot, value)  # once a stuck value is known\n" + usage
        )
        errors = "\nA bad stuck slot or value raises ValueError, and nothing is set."
        count = f"STUCK = {data.stuck}\n"
    phases = "\n".join(
        f"    phase {q}: from t = {start:g} s, {note}"
        for q, (start, note) in enumerate(zip(data.phase_starts, data.phase_notes, strict=True))
    )
    knows = data.knowledge
    return f'''\
"""The MTN fault-tolerant controller of scenario "{data.name}", exported by mtnftc {__version__}.

Generated code (regenerate rather than edit); it imports only math. Equations are
numbered as in the paper (mtnftc's docs/paper.md).

States n = {data.n}, actuators p = {data.p}, modes s = {data.s}, fault phases {data.phases}
(0 = healthy, as mtnftc's faults.phases() numbers them):
{phases}
The controller uses {knows}.
{_time_varying_words(data)}
    state = {prefix}.init()
{usage}
mode is 1-based (1..{data.s}), fault_phase 0-based (0..{data.phases - 1}). ``step`` advances
the estimates over SAMPLE_TIME by the exact zero-order-hold solution of (48), (49):
b <- e^(-Lambda T) b + (1 - e^(-Lambda T)) / Lambda * z^2 S^T S / (2 c^2).
A bad mode or phase, an error outside the funnel or a non-finite result raise
ValueError, and the state is kept.{errors}
"""

import math

N = {data.n}
P = {data.p}
MODES = {data.s}
PHASES = {data.phases}
SAMPLE_TIME = {_num(data.sample_time)}
{count}
# The funnel (9)-(11) and the offset of z_1 (14).
_XI_0, _XI_INF, _A = {_num(xi_0)}, {_num(xi_inf)}, {_num(a)}
_S_MIN, _S_MAX = {_num(s_min)}, {_num(s_max)}
_Z_OFFSET = {_num(data.z_offset)}
# Gains: q_m, mu_i, 2 c_i^2, Lambda_i, c_F^2, 2 c_F^2, Lambda_F, rho_j.
_Q_M = {_num(data.q_m)}
_MU = {_tuple(data.mu)}
_TWO_C2 = {_tuple(2.0 * c**2 for c in data.c)}
_LAMBDA = {_tuple(data.Lambda)}
_C_F2, _TWO_C_F2 = {_num(data.c_F**2)}, {_num(2.0 * data.c_F**2)}
_LAMBDA_F = {_num(data.Lambda_F)}
# True: the external-fault term v_F (46) and its estimate's law (48); False: neither (then
# _LAMBDA_F is 0 and betahat_F keeps its value: controller.external_fault_term = false).
_EXTERNAL_TERM = {data.external_fault_term}
_RHO = {_tuple(data.rho)}
{_knowledge(data)}
# The update over T = SAMPLE_TIME: e^(-Lambda T) and (1 - e^(-Lambda T)) / Lambda,
# for betahat_1..n then betahat_F.
_DECAY = {_tuple(data.decay)}
_GAIN = {_tuple(data.gain)}
_BETAHAT0 = {_tuple(data.betahat0)}
_BETAHAT_F0 = {_num(data.betahat_F0)}
'''


_BODY = '''
class State:
    """The controller's state: the estimates betahat_1..n (49) and betahat_F (48)."""

    __slots__ = ("betahat", "betahat_F")

    def __init__(self, betahat, betahat_F):
        self.betahat = [float(b) for b in betahat]
        self.betahat_F = float(betahat_F)

    def __repr__(self):
        return f"State(betahat={self.betahat!r}, betahat_F={self.betahat_F!r})"


def init():
    """Return the initial state."""
    return State(_BETAHAT0, _BETAHAT_F0)


def _evaluate(t, x, betahat, betahat_F, mode, phase):
    """The law (14), (20), (28), (36), (45), (46), (6): the commands and the forcing terms."""
    if not 1 <= mode <= MODES:
        raise ValueError(f"mode {mode} outside 1..{MODES}")
    if not 0 <= phase < PHASES:
        raise ValueError(f"fault phase {phase} outside 0..{PHASES - 1}")
    yd = _reference(t)
    xi = (_XI_0 - _XI_INF) * math.exp(-_A * t) + _XI_INF  # (9)
    lam = (x[0] - yd[0]) / xi
    lo, hi = lam + _S_MIN, _S_MAX - lam
    if not (lo > 0.0 and hi > 0.0):
        raise ValueError(f"t = {t!r}: tracking error {x[0] - yd[0]!r} outside the funnel")
    zeta = 0.5 * math.log(lo / hi)  # (11)
    eta = 0.5 / xi * (1.0 / lo + 1.0 / hi)  # (12)
    hp = H_PRIME[mode - 1][phase]
    z = [zeta - _Z_OFFSET]  # (14)
    ss = []
    v_n = 0.0
    for i in range(N):
        ss.append(_norm_sq(_mtn_inputs(i, x, z, yd)))
        g = _MU[i] * z[i] + z[i] * betahat[i] * ss[i] / _TWO_C2[i]
        if i == N - 1:
            v_n = -(g + LOCKED_SUM[mode - 1][phase]) / hp  # (45)
        else:
            alpha = -g / (_Q_M * eta) if i == 0 else -g / _Q_M  # (20), (28), (36)
            z.append(x[i + 1] - alpha)  # (14)
    zn, ssn = z[N - 1], ss[N - 1]
    v_F = -(zn + zn * betahat_F * ssn / _C_F2) / (2.0 * hp) if _EXTERNAL_TERM else 0.0  # (46)
    v0 = v_n + v_F
    u = [rho * v0 for rho in _RHO]  # (6)
    forcing = [z[i] * z[i] * ss[i] / _TWO_C2[i] for i in range(N)]
    forcing.append(zn * zn * ssn / _TWO_C_F2 if _EXTERNAL_TERM else 0.0)
    if not all(math.isfinite(value) for value in (*u, *forcing)):
        raise ValueError(f"t = {t!r}: a command or an estimate's rate is not finite")
    return u, forcing


def control(t, x, betahat, betahat_F, mode, phase):
    """Return the commands u_1..p and the rates of betahat_1..n (49) and betahat_F (48)."""
    u, forcing = _evaluate(t, x, betahat, betahat_F, mode, phase)
    dbetahat = [-_LAMBDA[i] * betahat[i] + forcing[i] for i in range(N)]  # (49)
    dbetahat.append(-_LAMBDA_F * betahat_F + forcing[N])  # (48)
    return u, dbetahat


def step(t, x_measured, mode, fault_phase, state):
    """Return the commands at t, then advance state's estimates over SAMPLE_TIME."""
    u, forcing = _evaluate(t, x_measured, state.betahat, state.betahat_F, mode, fault_phase)
    state.betahat = [
        _DECAY[i] * state.betahat[i] + _GAIN[i] * forcing[i] for i in range(N)
    ]  # (49), the forcing held over the sample
    state.betahat_F = _DECAY[N] * state.betahat_F + _GAIN[N] * forcing[N]  # (48)
    return u
'''


_H_PRIME = '''
def h_prime(t, mode, phase):
    """Return h'_(n,k)(t) (8): sum_j w_j(t) hbar_(n_j,k) rho_j, ramps clipped at their ends."""
    total = 0.0
    for j in range(P):
        a, b, w = RAMP_START[phase][j], RAMP_END[phase][j], W[phase][j]
        if b > a:
            frac = min(max((t - a) / (b - a), 0.0), 1.0)
            w = 1.0 + (w - 1.0) * frac
        total += w * HBAR[mode - 1][j] * _RHO[j]
    return total

'''

_STUCK_STATE = '''
class State:
    """The controller's state: the estimates betahat_1..n (49) and betahat_F (48), and the
    stuck slots' values (set_stuck)."""

    __slots__ = ("betahat", "betahat_F", "stuck")

    def __init__(self, betahat, betahat_F, stuck=None):
        self.betahat = [float(b) for b in betahat]
        self.betahat_F = float(betahat_F)
        self.stuck = [0.0] * STUCK if stuck is None else _stuck_values(stuck)

    def __repr__(self):
        b, b_F, stuck = self.betahat, self.betahat_F, self.stuck
        return f"State(betahat={b!r}, betahat_F={b_F!r}, stuck={stuck!r})"


def _stuck_values(stuck):
    values = [float(value) for value in stuck]
    if len(values) != STUCK:
        raise ValueError(f"{len(values)} stuck values, expected STUCK = {STUCK}")
    return values


def set_stuck(state, slot, value):
    """Set stuck slot `slot` (0..STUCK - 1, listed above) of state to what its actuator is
    stuck at. A slot outside 0..STUCK - 1 or a value that is not finite raise ValueError,
    a slot that is not an int TypeError, and nothing is set."""
    if isinstance(slot, bool) or not isinstance(slot, int):
        raise TypeError(f"stuck slot must be an int, got {type(slot).__name__}")
    if not 0 <= slot < STUCK:
        raise ValueError(f"stuck slot {slot} outside 0..{STUCK - 1}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"stuck value {value!r} for slot {slot} is not finite")
    state.stuck[slot] = value


def _stuck_sum(mode, phase, stuck):
    """The stuck actuators' part of the locked sum (8): hbar_(n_j,k) times their values."""
    total = 0.0
    for j in range(P):
        slot = STUCK_SLOT[phase][j]
        if slot >= 0:
            total += HBAR[mode - 1][j] * stuck[slot]
    return total
'''


def _replaced(text: str, pairs) -> str:
    for old, new in pairs:
        if old not in text:  # pragma: no cover - a template out of step with this module
            raise AssertionError(f"export template lacks {old!r}")
        text = text.replace(old, new)
    return text


def _body(data: ControllerData) -> str:
    """Return the module's functions: the law, with a ramp's h'(t) and the stuck sum if any."""
    body, head = _BODY, ""
    if data.ramps is not None:
        head = _H_PRIME
        body = _replaced(body, [("hp = H_PRIME[mode - 1][phase]", "hp = h_prime(t, mode, phase)")])
    if not data.stuck:
        return head + body
    state_end = body.index("\n\ndef init():")
    body = _replaced(
        _STUCK_STATE + body[state_end:],
        [
            (
                "def _evaluate(t, x, betahat, betahat_F, mode, phase):",
                "def _evaluate(t, x, betahat, betahat_F, mode, phase, stuck):",
            ),
            (
                "    z = [zeta - _Z_OFFSET]  # (14)",
                "    locked = LOCKED_SUM[mode - 1][phase] + _stuck_sum(mode, phase, stuck)"
                "  # (8)\n"
                "    z = [zeta - _Z_OFFSET]  # (14)",
            ),
            ("v_n = -(g + LOCKED_SUM[mode - 1][phase]) / hp", "v_n = -(g + locked) / hp"),
            (
                "def control(t, x, betahat, betahat_F, mode, phase):",
                "def control(t, x, betahat, betahat_F, mode, phase, stuck):",
            ),
            (
                '(48)."""\n    u, forcing = _evaluate(t, x, betahat, betahat_F, mode, phase)',
                "(48).\n\n    stuck: the STUCK stuck slots' values (set_stuck sets a state's).\n"
                '    """\n    stuck = _stuck_values(stuck)\n'
                "    u, forcing = _evaluate(t, x, betahat, betahat_F, mode, phase, stuck)",
            ),
            (
                "_evaluate(t, x_measured, state.betahat, state.betahat_F, mode, fault_phase)",
                "_evaluate(\n        t, x_measured, state.betahat, state.betahat_F, mode, "
                "fault_phase, state.stuck\n    )",
            ),
        ],
    )
    return head + body


def python_files(data: ControllerData, prefix: str) -> dict[str, str]:
    """Return the Python export's file, name -> text."""
    parts = [
        _header(data, prefix),
        "",
        _reference_code(data),
        "",
        _inputs_code(data),
        "",
        norm_sq_code(data.basis, "python", data.order, data.network),
        _body(data),
    ]
    return {f"{prefix}.py": "\n".join(parts)}
