"""The compiled engine's array layouts, status codes and numeric constants, by name.

Every array the driver (:mod:`mtnftc.simulation.engines._driver`) reads or writes is laid out
here once; the driver and the Python side (:mod:`mtnftc.simulation.engines._packing`,
:mod:`mtnftc.simulation.engines.compiled`, :mod:`mtnftc.simulation.batch`) index it with
these names.
The enums are :class:`~enum.IntEnum`, which numba compiles as integer constants.

Per-step vectors (``mu``, ``c``, ``Lambda``) and per-actuator vectors are rows of 2-D
arrays, so the layouts do not depend on n or p.
"""

from __future__ import annotations

from enum import IntEnum

from scipy.integrate import OdeSolver

__all__ = [
    "BUFFER_STEPS",
    "CONTROLLER_CODES",
    "FUNNEL_EVENT_MARGIN",
    "INNER_EDGE_CODES",
    "MESSAGES",
    "SAMPLE_TOL",
    "Act",
    "Counter",
    "Drive",
    "Fpar",
    "Gain",
    "Info",
    "Ipar",
    "Metric",
    "ModelFlag",
    "Opt",
    "Seg",
    "Status",
    "message_for",
]

# The run stops as funnel_violated when the margin (distance to the nearer edge over
# the width) falls to this value: the transform is undefined at the edge itself.
FUNNEL_EVENT_MARGIN = 1e-9
# A step-size underflow this close to the edge is the funnel's doing, not the solver's.
STALL_MARGIN = 1e-6
# Brent's method on the step's interpolant (SciPy's brentq defaults for the event).
BRENT_XTOL = 1e-14
BRENT_RTOL = 4 * 2.220446049250313e-16
BRENT_MAXITER = 100
# Step controller (SciPy's rk.py).
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
# First size of the accepted-step buffer; it grows (x4) until a run fits.
BUFFER_STEPS = 16_384
# Seconds after a fault over which the peak tracking error is reported.
FAULT_WINDOW = 10.0
# A sample instant this close (times the sample time) to a segment boundary is taken at it.
SAMPLE_TOL = 1e-6


class Fpar(IntEnum):
    """Scalar controller and funnel numbers, ``fpar[...]``."""

    XI_0 = 0
    XI_INF = 1
    A = 2
    S_MIN = 3
    S_MAX = 4
    Q_M = 5
    C_F = 6
    LAMBDA_F = 7
    Z_OFFSET = 8  # ln(s_min / s_max) / 2, (14)
    WIDTH = 9  # a grid network's common width w (RBF, fuzzy)
    KP = 10  # the PID baseline's gains and derivative filter time constant
    KI = 11
    KD = 12
    TF = 13
    INV_CF2 = 14  # 1 / c_F^2 where it is exact, else 0 (see Gain.INV_2C2)
    INV_2CF2 = 15  # 1 / (2 c_F^2) likewise
    CENTRES = 16  # a grid network's M centres from here on: fpar is len(Fpar) - 1 + M long


class Gain(IntEnum):
    """Columns of the per-step gains ``gains[i, ...]`` (one row per backstepping step)."""

    MU = 0
    C = 1
    LAMBDA = 2
    K = 3  # the PPC baseline's k_i, and its step-i funnel rho_i (rows 1..n-1)
    RHO0 = 4
    RHO_INF = 5
    DECAY = 6
    # 1 / (2 c_i^2) where it is exact (2 c_i^2 a power of two, as for c_i = 1), else 0:
    # the law multiplies by it instead of dividing, to the same bits (law.over).
    INV_2C2 = 7


class Ipar(IntEnum):
    """Integer settings, ``ipar[...]``."""

    N = 0  # plant states
    P = 1  # actuators
    BASIS = 2  # 0 MTN pure powers, 1 MTN full multinomial, 2 RBF grid, 3 fuzzy grid
    ORDER = 3  # MTN order m; a grid network's number of centres M
    ON_STATES = 4  # 1: MTN inputs are states, 0: error coordinates
    WITH_REF = 5  # 1: y_d and its derivatives appended to the MTN inputs
    METHOD = 6  # the method's kind (see _tableau.Kind)
    STAGES = 7  # stages of one step (the FSAL evaluation not counted)
    ERROR_KIND = 8  # 0 none (fixed step), 1 one embedded estimate, 2 DOP853's two
    DENSE_KIND = 9  # 0 polynomial Q = K^T P, 1 DOP853's extra stages and F rows
    DENSE_STAGES = 10  # extra evaluations the dense output needs (DOP853: 3)
    DENSE_ORDER = 11  # columns of P (polynomial) or rows of F (DOP853)
    FIXED = 12  # 1: fixed steps of opt[DT]
    EXTERNAL_TERM = 13  # 1: the external-fault term v_F (46) and its estimator (48)
    CONTROLLER = 14  # 0 the paper's (mtn-ftc), 1 the PPC baseline, 2 the PID baseline
    STATES = 15  # the controller's own states: the closed-loop state is n + STATES long
    REGIONS = 16  # state-dependent switching: its R conditions (0: a time-driven signal)
    MODES = 17  # segment-table rows per time segment: s with state switching, else 1
    MAX_SWITCHES = 18
    INITIAL_REGION = 19  # the region in force at x(0)
    STUCK = 20  # the stuck faults' slots: the state's last STUCK entries (faults.Stuck)
    REGION_MODE = 21  # the R + 1 regions' modes from here on: ipar is len(Ipar) + R long


# Ipar.CONTROLLER of each controller kind.
CONTROLLER_CODES = {"mtn-ftc": 0, "ppc": 1, "pid": 2}


class Opt(IntEnum):
    """Integration settings, ``opt[...]``."""

    RTOL = 0
    ATOL = 1
    MAX_STEP = 2
    MAX_STEPS = 3
    DIVERGENCE_BOUND = 4
    DT = 5  # fixed step (0: adaptive)
    GRID_COUNT = 6  # output grid np.linspace(0, t_final, count + 1)
    T_FINAL = 7
    SETTLE_TIME = 8
    ERROR_EXPONENT = 9  # -1 / (error estimator order + 1)
    ERROR_ORDER = 10  # the error estimator's order (initial-step rule)
    # -- sampled-data control and actuator limits (implementation.py) --
    SAMPLE_TIME = 11  # the controller's sample time T (0: continuous)
    SATURATED = 12  # 1: the actuators' outputs are clipped (Act.SAT)
    FRESH_STEP = 13  # 1: a fresh initial step at every sample (for measurements only)
    MEASURED = 14  # 1: the controller sees noisy, quantised or delayed states
    NOISE_SEED = 15  # the noise generator's seed
    DELAY = 16  # the measurement delay in samples
    # -- state-dependent switching (StateSwitching) --
    HYSTERESIS = 17
    MIN_DWELL = 18
    # 1: the rate limiter starts at the first sample's command (0: at rest, u = 0)
    RATE_FROM_COMMAND = 19
    # From here on: the controller states' zero-order-hold gains (dim - n - held of them),
    # then the noise std of x_1..x_n, then their quantisation steps (0: none).
    TAIL = 20


class Seg(IntEnum):
    """Columns of the segment table ``segs[s, ...]`` (:class:`~.closed_loop.Segment`)."""

    START = 0
    END = 1
    MODE = 2  # 1-based
    GROUP = 3  # the mode's expression group in the generated model
    OFFSET = 4  # where the mode's constants start in the model parameters
    EXTERNAL = 5  # 1.0 if the external fault is on
    H_PRIME = 6  # the plant's h'_{n,k}, (8)
    LOCKED_SUM = 7  # the plant's locked sum, (8)
    CTRL_H_PRIME = 8  # what the controller uses
    CTRL_LOCKED_SUM = 9
    PHASE = 10  # actuator-fault phase index
    H_PRIME_RATE = 11  # a ramp: h'(t) = H_PRIME + H_PRIME_RATE (t - START)
    CTRL_H_PRIME_RATE = 12  # and the controller's
    STUCK_AT = 13  # where the stuck slots' values start in the state (0: no stuck fault)
    # From here on the mode's hbar_{n_j,k}, j = 1..p, then the stuck slot (-1: none) whose
    # value the controller adds to its locked sum for actuator j: segs is HBAR + 2 p wide.
    HBAR = 14


class Act(IntEnum):
    """Columns of the actuator table ``act[phase, j, ...]``: ``u = rho v0``, ``v = w u + lock``.

    ``w(t) = W + W_RATE (t - T0)`` (a ramp); a stuck actuator's lock adds the value of
    its slot ``SLOT`` (the state's entry ``Seg.STUCK_AT + SLOT``). The saturation
    clips ``v`` (``sat(w u + lock)``), or with ``SAT_ON_COMMAND`` the command
    (``w sat(u) + lock``).
    """

    RHO = 0
    W = 1  # effectiveness at T0 (0 where locked)
    LOCK = 2  # lock value (0 where not locked, and where stuck)
    SAT = 3  # saturation level of v (inf: none)
    RATE = 4  # rate limit of the held command u, per second (inf: none)
    W_RATE = 5  # dw/dt on the phase (a ramp; 0: none)
    T0 = 6  # the phase's start
    SLOT = 7  # the stuck slot whose value the actuator delivers (-1: not stuck)
    CAPTURE = 8  # the slot that takes v(start^-) at the phase's start (-1: none)
    SAT_ON_COMMAND = 9  # 1: the saturation clips the command u, before the fault acts


class Drive(IntEnum):
    """How the plant's input is formed, ``sg[7]`` of a right-hand side's segment tuple."""

    PLAIN = 0  # (8): h' v0 + the locked sum, v0 from the control law
    SATURATED = 1  # sum_j hbar_j sat(w_j rho_j v0 + lock_j), v0 from the control law
    HELD = 2  # sampled: sum_j hbar_j sat(w_j u_j + lock_j) of the held commands u_j


class ModelFlag(IntEnum):
    """What the generated model function fills besides ``y_d``."""

    REF_DERIVS = 1  # y_d', ..., y_d^(n)
    PLANT = 2  # h_{i,k}, l_{i,k}
    EXTERNAL = 4  # E(x)
    REGIONS = 8  # the state-dependent switching's conditions g_r(x)


class Counter(IntEnum):
    """``counters[...]`` (int64)."""

    STATUS = 0
    STEPS = 1
    REJECTED = 2
    RHS = 3
    OUT = 4  # output points stored
    STORED = 5  # accepted steps stored
    ATTEMPTS = 6  # step attempts (accepted and rejected): every loop has a bound
    REGION = 7  # state-dependent switching: the region in force,
    SWITCHES = 8  # the switches so far,
    SWITCHED = 9  # 1 if the last piece ended at a switch,
    NEXT_REGION = 10  # and the region it goes to


class Info(IntEnum):
    """``info[...]`` (float)."""

    T_END = 0
    EVENT = 1
    BAD_SIGNAL = 2  # index of the closed-loop state that went non-finite (-1: none)
    SWITCH_T = 3  # the last switch's time (-inf: none yet)
    # A failed PPC run whose inner error was at its funnel's edge at the last step: the
    # step (2..n; 0: none), whose funnel the message names.
    INNER_STEP = 4


class Metric(IntEnum):
    """Scalar metrics ``metrics[...]``; per-actuator, per-fault and per-step blocks follow them.

    The blocks: ``max |u_j|`` at ``COUNT + j``, ``max |v_j|`` at ``COUNT + p + j``, the
    smallest margin of the PPC's inner funnel of step ``i + 2`` at ``COUNT + 2 p + i``
    (``n - 1`` of them, unused by the other controllers), the peak ``|gamma|`` after
    fault ``w`` at ``COUNT + 2 p + n - 1 + w`` (see :func:`metric_size`; a batch pads
    the fault times, so they come last). A sampled run's held commands fold into an array of
    the first ``COUNT + 2 p`` entries (``kernel.metrics.fold_sample``).
    """

    MIN_MARGIN = 0
    NONFINITE = 1
    SETTLED = 2
    SUM_G2 = 3
    MAX_G = 4
    ENERGY = 5
    PREV_T = 6
    PREV_U2 = 7
    MAX_X = 8
    MAX_B = 9
    POINTS = 10
    COUNT = 11


def metric_size(p: int, windows: int, n: int) -> int:
    """Return a metrics array's length: ``p`` actuators, ``windows`` faults, ``n`` states.

    ``n - 1`` entries for the PPC's inner funnels (steps 2..n), for every controller.
    """
    return int(Metric.COUNT) + 2 * p + (n - 1) + windows


class Status(IntEnum):
    """How a compiled run ended (``counters[Counter.STATUS]``)."""

    COMPLETED = 0
    FUNNEL = 1
    NONFINITE = 2
    BOUND = 3
    MAX_STEPS = 4
    TOO_SMALL = 5
    FUNNEL_STALL = 6
    NONFINITE_START = 7
    FULL = 8  # a buffer is full: the caller runs again with larger ones
    ZENO = 9  # state-dependent switching: more than max_switches switches
    NOT_RUN = -1


# The failures (not the output funnel's) that a PPC's inner funnel can cause: a run that
# ends so with an inner error at its funnel's edge says so (Info.INNER_STEP).
INNER_EDGE_CODES = tuple(
    int(code)
    for code in (
        Status.NONFINITE,
        Status.BOUND,
        Status.MAX_STEPS,
        Status.TOO_SMALL,
        Status.NONFINITE_START,
    )
)

# (Trajectory status, message template) of each Status; both engines format these.
MESSAGES = {
    Status.COMPLETED: ("completed", "the run reached t_final"),
    Status.FUNNEL: (
        "funnel_violated",
        "the tracking error reached the funnel edge at t = {t:.6g}",
    ),
    Status.NONFINITE: ("diverged", "non-finite state at t = {t:.6g}"),
    Status.BOUND: ("diverged", "|state| exceeded {bound:g} at t = {t:.6g}"),
    Status.MAX_STEPS: (
        "solver_failed",
        "more than max_steps = {max_steps} step attempts at t = {t:.6g}",
    ),
    Status.TOO_SMALL: ("solver_failed", f"{OdeSolver.TOO_SMALL_STEP} at t = {{t:.6g}}"),
    Status.FUNNEL_STALL: (
        "funnel_violated",
        "the tracking error reached the funnel edge at t = {t:.6g} (the integrator could not"
        f" go on inside it: {OdeSolver.TOO_SMALL_STEP})",
    ),
    Status.NONFINITE_START: (
        "diverged",
        "the closed-loop right-hand side is not finite at t = {t:.6g} ({signal})",
    ),
    Status.ZENO: (
        "zeno",
        "more than max_switches = {switches} switches by t = {t:.6g}: the state-dependent "
        "switching chatters (Zeno); set switching.hysteresis or switching.min_dwell",
    ),
}


def message_for(
    code: int,
    *,
    t: float,
    bound: float,
    max_steps: int,
    signal: str = "",
    switches: int = 0,
    inner: int = 0,
) -> tuple:
    """Return ``(status, message)`` of a status code.

    ``inner`` (2..n; 0: none) names the PPC's inner funnel at whose edge the run failed
    (``Info.INNER_STEP``).
    """
    status, template = MESSAGES[Status(code)]
    message = template.format(
        t=t, bound=bound, max_steps=max_steps, signal=signal, switches=switches
    )
    if inner >= 2 and int(code) in INNER_EDGE_CODES:  # the margin: in the metrics
        message += f", with the PPC's inner error e{inner} at the edge of its funnel rho{inner}"
    return status, message
