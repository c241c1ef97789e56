"""The C99 export: ``NAME.h``, ``NAME.c``, ``NAME_example.c`` and a ``Makefile``.

The code includes only ``<math.h>`` (and ``<stdio.h>`` in the example), and compiles
with ``-std=c99 -Wall -Wextra -Werror -pedantic``. Every number is printed with
Python's ``repr`` (the shortest text that reads back as the same double).
"""

from __future__ import annotations

import sympy as sp
from sympy.printing.c import C99CodePrinter, get_math_macros

from mtnftc._version import __version__
from mtnftc.export.basis import norm_sq_code
from mtnftc.export.data import ControllerData

__all__ = ["c_files"]


class _Printer(C99CodePrinter):
    """C99 without the POSIX constants of ``<math.h>`` (``M_PI``, ``M_SQRT2``, ``M_LN2``...).

    ``-std=c99`` does not define them, so every constant SymPy would print as one of
    these macros (:func:`sympy.printing.c.get_math_macros`: e, pi, pi/2, sqrt(2),
    log(2), log(10), ...) is printed as its double, with ``repr``.
    """

    def __init__(self, settings=None) -> None:
        super().__init__({**(settings or {}), "math_macros": _macro_literals()})


def _macro_literals() -> dict:
    """Map each expression SymPy prints as a ``M_...`` macro to its double's ``repr``."""
    macros = get_math_macros()
    values = {}
    for expr, name in macros.items():
        # Some keys (codegen's Sqrt(2), log2(E)) do not evaluate; a twin of theirs does.
        try:
            values.setdefault(name, float(expr))
        except TypeError:
            continue
    return {expr: repr(values[name]) for expr, name in macros.items()}


def _num(x: float) -> str:
    return repr(float(x))


def _array(values) -> str:
    return "{" + ", ".join(_num(x) for x in values) + "}"


def _table(rows) -> str:
    return "{" + ", ".join(_array(row) for row in rows) + "}"


def _int_table(rows) -> str:
    return "{" + ", ".join("{" + ", ".join(str(k) for k in row) + "}" for row in rows) + "}"


def _reference_code(data: ControllerData) -> str:
    """``reference(t, yd)``: y_d and its derivatives, with common subexpressions once."""
    printer = _Printer()
    temps, exprs = sp.cse(list(data.reference), symbols=sp.numbered_symbols("r"))
    t_used = any(e.free_symbols for e in data.reference)
    lines = [
        "/* y_d(t) and the derivatives the MTN inputs need (Assumption 2). */",
        f"static void reference(double t, double yd[{len(data.reference)}])",
        "{",
    ]
    if not t_used:
        lines.append("    (void)t;")
    lines += [f"    const double {s} = {printer.doprint(e)};" for s, e in temps]
    lines += [f"    yd[{k}] = {printer.doprint(e)};" for k, e in enumerate(exprs)]
    return "\n".join([*lines, "}", ""])


def _inputs_code(data: ControllerData) -> str:
    """``mtn_inputs(i, x, z, yd, chi)``: step i's MTN inputs; returns how many."""
    base = "z" if data.inputs.startswith("errors") else "x"
    unused = "x" if base == "z" else "z"
    ref = ", then y_d, y_d', ..., y_d^(i+1)" if data.inputs.endswith("+reference") else ""
    lines = [
        f"/* The inputs of step i's MTN ({data.inputs}): {base}_1..{base}_(i+1){ref}. */",
        "static int mtn_inputs(int i, const double *x, const double *z, const double *yd, "
        "double *chi)",
        "{",
        "    int k, q = 0;",
        f"    (void){unused};",
    ]
    if data.inputs.endswith("+reference"):
        lines += [
            f"    for (k = 0; k <= i; ++k) chi[q++] = {base}[k];",
            "    for (k = 0; k <= i + 1; ++k) chi[q++] = yd[k];",
        ]
    else:
        lines += ["    (void)yd;", f"    for (k = 0; k <= i; ++k) chi[q++] = {base}[k];"]
    return "\n".join([*lines, "    return q;", "}", ""])


def _stuck_comment(data: ControllerData, prefix: str) -> str:
    """Return the header's words on the ramps and the stuck slots ("" without either)."""
    lines = []
    if data.ramps is not None:
        lines += [
            " * On a ramp its h' follows the effectiveness, w_j(t) = 1 + (w_j - 1)",
            " * clip((t - start) / (end - start), 0, 1): pass the true t.",
        ]
    if data.stuck:
        lines += [
            " * Stuck actuators: their values are known only at run time, so the host sets each",
            f" * with {prefix}_set_stuck(state, slot, value) (0 until set); in a phase where",
            " * actuator j is stuck at slot k the locked sum adds hbar_(n_j,mode) * value[k]:",
            *(f" *   slot {k}: {note}" for k, note in enumerate(data.stuck_notes)),
        ]
    return "".join(line + "\n" for line in lines)


def _stuck_declarations(data: ControllerData, prefix: str) -> dict[str, str]:
    """Return the header's pieces for the stuck slots (all "" without stuck faults)."""
    if not data.stuck:
        return dict.fromkeys(("define", "status", "member", "param", "params", "set"), "")
    P = prefix.upper()
    return {
        "define": f"#define {P}_STUCK {data.stuck}\n",
        "status": f"#define {P}_BAD_SLOT 5          /* a stuck slot outside 0..{P}_STUCK - 1 */\n"
        f"#define {P}_BAD_VALUE 6         /* a stuck value that is not finite */\n",
        "member": f"    double stuck[{P}_STUCK]; "
        f"/* the stuck slots' values: {prefix}_set_stuck */\n",
        "param": " const double *stuck,",
        "params": f", and stuck[{P}_STUCK] the stuck slots' values",
        "set": f"""
/* Set stuck slot `slot` (0..{P}_STUCK - 1, listed above) to `value`, what its actuator is
 * stuck at: {P}_BAD_SLOT or {P}_BAD_VALUE (not finite), and nothing set, if bad. */
int {prefix}_set_stuck({prefix}_state *s, int slot, double value);
""",
    }


def _header(data: ControllerData, prefix: str) -> str:
    P = prefix.upper()
    phases = "\n".join(
        f" *   phase {q}: from t = {start:g} s, {note}"
        for q, (start, note) in enumerate(zip(data.phase_starts, data.phase_notes, strict=True))
    )
    knows = data.knowledge
    stuck, comment = _stuck_declarations(data, prefix), _stuck_comment(data, prefix)
    init = "the estimates to their initial values" + (
        ", the stuck values to 0" if data.stuck else ""
    )
    return f"""\
/* {prefix}.h: the MTN fault-tolerant controller of scenario "{data.name}",
 * exported by mtnftc {__version__} (generated: regenerate rather than edit).
 *
 * States n = {data.n}, actuators p = {data.p}, modes s = {data.s}, fault phases {data.phases}
 * (0 = healthy, as faults.phases() numbers them):
{phases}
 * The controller uses {knows}.
{comment} * Sample time of {prefix}_step (the estimates' update): T = {data.sample_time!r} s.
 *
 * mode is 1-based (1..{data.s}), fault_phase 0-based (0..{data.phases - 1}).
 * Each function returns {P}_OK or an error status; on an error nothing is written
 * and the state is kept.
 */
#ifndef {P}_H
#define {P}_H

#ifdef __cplusplus
extern "C" {{
#endif

#define {P}_N {data.n}
#define {P}_P {data.p}
#define {P}_MODES {data.s}
#define {P}_PHASES {data.phases}
#define {P}_SAMPLE_TIME {data.sample_time!r}
{stuck["define"]}
#define {P}_OK 0
#define {P}_BAD_MODE 1          /* mode outside 1..{P}_MODES */
#define {P}_BAD_PHASE 2         /* fault_phase outside 0..{P}_PHASES - 1 */
#define {P}_OUTSIDE_FUNNEL 3    /* x_1 - y_d(t) not inside the funnel (or not a number) */
#define {P}_NOT_FINITE 4        /* a command or an estimate's rate is not finite */
{stuck["status"]}
/* The controller's state: the estimates betahat_1..n (49) and betahat_F (48). */
typedef struct {{
    double betahat[{P}_N];
    double betahat_F;
{stuck["member"]}}} {prefix}_state;

/* Set {init}. */
void {prefix}_init({prefix}_state *s);

/* The commands u_j = rho_j v0 at t from x_measured[{P}_N] into u_out[{P}_P], then the
 * estimates advanced over {P}_SAMPLE_TIME by the exact zero-order-hold solution of (48), (49):
 * b <- e^(-Lambda T) b + (1 - e^(-Lambda T)) / Lambda * z^2 S^T S / (2 c^2). */
int {prefix}_step(double t, const double *x_measured, int mode, int fault_phase,
    {prefix}_state *s, double *u_out);

/* The continuous-time law, no update: u_out[{P}_P], and dbetahat_out[{P}_N + 1] the rates of
 * betahat_1..n (49) then of betahat_F (48){stuck["params"]}. */
int {prefix}_control(double t, const double *x, const double *betahat, double betahat_F,
    int mode, int phase,{stuck["param"]} double *u_out, double *dbetahat_out);
{stuck["set"]}
/* A short text for a status. */
const char *{prefix}_status_message(int status);

#ifdef __cplusplus
}}
#endif

#endif /* {P}_H */
"""


def _knowledge(data: ControllerData) -> str:
    """Return the tables of what the controller knows (8), a ramp's and stuck slots' too."""
    ramps, lines = data.ramps, []
    if ramps is None:
        lines += [
            "/* What the controller knows (8): h'_(n,k) and the locked sum, "
            "[mode - 1][fault phase]. */",
            f"static const double H_PRIME[MODES][PHASES] = {_table(data.h_prime)};",
        ]
    else:
        lines += [
            "/* What the controller knows (8): h'_(n,k)(t) = sum_j w_j(t) HBAR[mode - 1][j]",
            " * RHO[j] (h_prime) with w_j(t) = W[fault phase][j], or where RAMP_END > RAMP_START",
            " * (a ramp in force, [fault phase][j]) from 1 at RAMP_START to W at RAMP_END; and",
            " * the locked sum, [mode - 1][fault phase]. */",
            f"static const double HBAR[MODES][P] = {_table(data.hbar)};",
            f"static const double W[PHASES][P] = {_table(ramps.w)};",
            f"static const double RAMP_START[PHASES][P] = {_table(ramps.start)};",
            f"static const double RAMP_END[PHASES][P] = {_table(ramps.end)};",
        ]
    lines.append(f"static const double LOCKED_SUM[MODES][PHASES] = {_table(data.locked_sum)};")
    if data.stuck:
        if ramps is None:
            lines.append(f"static const double HBAR[MODES][P] = {_table(data.hbar)};")
        lines += [
            "/* The stuck slot whose value adds HBAR[mode - 1][j] * stuck[slot] to the locked",
            " * sum, [fault phase][j] (-1: none). */",
            f"static const int STUCK_SLOT[PHASES][P] = {_int_table(data.stuck_slot)};",
        ]
    return "\n".join(lines)


def _constants(data: ControllerData) -> str:
    xi_0, xi_inf, a, s_min, s_max = data.funnel
    knowledge = _knowledge(data)
    nref = len(data.reference)
    return f"""\
enum {{ N = {data.n}, P = {data.p}, MODES = {data.s}, PHASES = {data.phases}, NREF = {nref}, \
QMAX = {data.max_inputs} }};

/* The funnel (9)-(11) and the offset of z_1 (14). */
static const double XI_0 = {_num(xi_0)}, XI_INF = {_num(xi_inf)}, A = {_num(a)};
static const double S_MIN = {_num(s_min)}, S_MAX = {_num(s_max)};
static const double Z_OFFSET = {_num(data.z_offset)};
/* Gains: q_m, mu_i, 2 c_i^2, Lambda_i, c_F^2, 2 c_F^2, Lambda_F, rho_j. */
static const double Q_M = {_num(data.q_m)};
static const double MU[N] = {_array(data.mu)};
static const double TWO_C2[N] = {_array(2.0 * c**2 for c in data.c)};
static const double LAMBDA[N] = {_array(data.Lambda)};
static const double C_F2 = {_num(data.c_F**2)}, TWO_C_F2 = {_num(2.0 * data.c_F**2)};
static const double LAMBDA_F = {_num(data.Lambda_F)};
/* 1: the external-fault term v_F (46) and its estimate's law (48); 0: neither (then
 * LAMBDA_F is 0 and betahat_F keeps its value: controller.external_fault_term = false). */
static const int EXTERNAL_TERM = {int(data.external_fault_term)};
static const double RHO[P] = {_array(data.rho)};
{knowledge}
/* The update over T = {data.sample_time!r} s: e^(-Lambda T), (1 - e^(-Lambda T)) / Lambda,
 * for betahat_1..n then betahat_F. */
static const double DECAY[N + 1] = {_array(data.decay)};
static const double GAIN[N + 1] = {_array(data.gain)};
static const double BETAHAT0[N] = {_array(data.betahat0)};
static const double BETAHAT_F0 = {_num(data.betahat_F0)};
"""


_H_PRIME = """\
/* h'_(n,k)(t) (8): each actuator's w_j(t) (a ramp clipped to its ends) hbar_(n_j,k) rho_j. */
static double h_prime(double t, int mode, int phase)
{
    double total = 0.0;
    int j;
    for (j = 0; j < P; ++j) {
        const double a = RAMP_START[phase][j], b = RAMP_END[phase][j];
        double w = W[phase][j];
        if (b > a) {
            double frac = (t - a) / (b - a);
            frac = frac < 0.0 ? 0.0 : (frac > 1.0 ? 1.0 : frac);
            w = 1.0 + (w - 1.0) * frac;
        }
        total += w * HBAR[mode - 1][j] * RHO[j];
    }
    return total;
}
"""

_STUCK_SUM = """\
/* The stuck actuators' part of the locked sum (8): hbar_(n_j,k) times their slots' values. */
static double stuck_sum(int mode, int phase, const double *stuck)
{
    double total = 0.0;
    int j;
    for (j = 0; j < P; ++j) {
        const int slot = STUCK_SLOT[phase][j];
        if (slot >= 0) total += HBAR[mode - 1][j] * stuck[slot];
    }
    return total;
}
"""


def _law(data: ControllerData, P: str) -> str:
    h_prime, locked = "H_PRIME[mode - 1][phase]", "LOCKED_SUM[mode - 1][phase]"
    param = declare = locked_line = helpers = ""
    if data.ramps is not None:
        h_prime, helpers = "h_prime(t, mode, phase)", _H_PRIME + "\n"
    if data.stuck:  # the stuck values join the locked sum (8), once per call
        param, declare = " const double *stuck,", ", locked"
        locked_line = f"    locked = {locked} + stuck_sum(mode, phase, stuck); /* (8) */\n"
        locked = "locked"
        helpers += _STUCK_SUM + "\n"
    return (
        helpers
        + f"""\
/* The law (14), (20), (28), (36), (45), (46), (6): the commands u[P] and the forcing terms
 * z_i^2 S_i^T S_i / (2 c_i^2) (49) and z_n^2 S_n^T S_n / (2 c_F^2) (48) into forcing[N + 1]. */
static int evaluate(double t, const double *x, const double *betahat, double betahat_F,
    int mode, int phase,{param} double *u, double *forcing)
{{
    double yd[NREF], z[N], ss[N], chi[QMAX];
    double xi, lam, lo, hi, zeta, eta, hp, g, v_n = 0.0, v_F, v0, zn, ssn{declare};
    int i, j;
    if (mode < 1 || mode > MODES) return {P}_BAD_MODE;
    if (phase < 0 || phase >= PHASES) return {P}_BAD_PHASE;
    reference(t, yd);
    xi = (XI_0 - XI_INF) * exp(-A * t) + XI_INF; /* (9) */
    lam = (x[0] - yd[0]) / xi;
    lo = lam + S_MIN;
    hi = S_MAX - lam;
    if (!(lo > 0.0 && hi > 0.0)) return {P}_OUTSIDE_FUNNEL;
    zeta = 0.5 * log(lo / hi); /* (11) */
    eta = 0.5 / xi * (1.0 / lo + 1.0 / hi); /* (12) */
    hp = {h_prime};
{locked_line}    z[0] = zeta - Z_OFFSET; /* (14) */
    for (i = 0; i < N; ++i) {{
        ss[i] = norm_sq(chi, mtn_inputs(i, x, z, yd, chi));
        g = MU[i] * z[i] + z[i] * betahat[i] * ss[i] / TWO_C2[i];
        if (i == N - 1) {{
            v_n = -(g + {locked}) / hp; /* (45) */
        }} else {{
            const double alpha = i == 0 ? -g / (Q_M * eta) : -g / Q_M; /* (20), (28), (36) */
            z[i + 1] = x[i + 1] - alpha; /* (14) */
        }}
    }}
    zn = z[N - 1];
    ssn = ss[N - 1];
    v_F = EXTERNAL_TERM ? -(zn + zn * betahat_F * ssn / C_F2) / (2.0 * hp) : 0.0; /* (46) */
    v0 = v_n + v_F;
    for (j = 0; j < P; ++j) {{
        u[j] = RHO[j] * v0; /* (6) */
        if (!isfinite(u[j])) return {P}_NOT_FINITE;
    }}
    for (i = 0; i < N; ++i) {{
        forcing[i] = z[i] * z[i] * ss[i] / TWO_C2[i];
    }}
    forcing[N] = EXTERNAL_TERM ? zn * zn * ssn / TWO_C_F2 : 0.0;
    for (i = 0; i <= N; ++i) {{
        if (!isfinite(forcing[i])) return {P}_NOT_FINITE;
    }}
    return {P}_OK;
}}
"""
    )


def _set_stuck(prefix: str) -> str:
    P = prefix.upper()
    return f"""
int {prefix}_set_stuck({prefix}_state *s, int slot, double value)
{{
    if (slot < 0 || slot >= {P}_STUCK) return {P}_BAD_SLOT;
    if (!isfinite(value)) return {P}_BAD_VALUE;
    s->stuck[slot] = value;
    return {P}_OK;
}}
"""


def _public(data: ControllerData, prefix: str) -> str:
    P = prefix.upper()
    param, given, init, set_stuck, messages = "", "", "", "", ""
    step_tail = " u,\n        forcing);"
    if data.stuck:
        param, step_tail, given = (
            " const double *stuck,",
            "\n        s->stuck, u, forcing);",
            " stuck,",
        )
        init = f"""    for (i = 0; i < {P}_STUCK; ++i) {{
        s->stuck[i] = 0.0;
    }}
"""
        set_stuck = _set_stuck(prefix)
        messages = f"""    case {P}_BAD_SLOT: return "stuck slot outside 0..{P}_STUCK - 1";
    case {P}_BAD_VALUE: return "stuck value not finite";
"""
    return f"""\
void {prefix}_init({prefix}_state *s)
{{
    int i;
    for (i = 0; i < N; ++i) {{
        s->betahat[i] = BETAHAT0[i];
    }}
    s->betahat_F = BETAHAT_F0;
{init}}}
{set_stuck}
int {prefix}_control(double t, const double *x, const double *betahat, double betahat_F,
    int mode, int phase,{param} double *u_out, double *dbetahat_out)
{{
    double u[P], forcing[N + 1];
    int i, status = evaluate(t, x, betahat, betahat_F, mode, phase,{given} u, forcing);
    if (status != {P}_OK) return status;
    for (i = 0; i < P; ++i) {{
        u_out[i] = u[i];
    }}
    for (i = 0; i < N; ++i) {{
        dbetahat_out[i] = -LAMBDA[i] * betahat[i] + forcing[i]; /* (49) */
    }}
    dbetahat_out[N] = -LAMBDA_F * betahat_F + forcing[N]; /* (48) */
    return {P}_OK;
}}

int {prefix}_step(double t, const double *x_measured, int mode, int fault_phase,
    {prefix}_state *s, double *u_out)
{{
    double u[P], forcing[N + 1];
    int i, status = evaluate(t, x_measured, s->betahat, s->betahat_F, mode, fault_phase,{step_tail}
    if (status != {P}_OK) return status;
    for (i = 0; i < N; ++i) {{ /* (49), forcing held over the sample */
        s->betahat[i] = DECAY[i] * s->betahat[i] + GAIN[i] * forcing[i];
    }}
    s->betahat_F = DECAY[N] * s->betahat_F + GAIN[N] * forcing[N]; /* (48) */
    for (i = 0; i < P; ++i) {{
        u_out[i] = u[i];
    }}
    return {P}_OK;
}}

const char *{prefix}_status_message(int status)
{{
    switch (status) {{
    case {P}_OK: return "ok";
    case {P}_BAD_MODE: return "mode outside 1..{P}_MODES";
    case {P}_BAD_PHASE: return "fault phase outside 0..{P}_PHASES - 1";
    case {P}_OUTSIDE_FUNNEL: return "tracking error outside the funnel";
    case {P}_NOT_FINITE: return "a command or an estimate's rate is not finite";
{messages}    default: return "unknown status";
    }}
}}
"""


def _source(data: ControllerData, prefix: str) -> str:
    head = f"""\
/* {prefix}.c: the MTN fault-tolerant controller of scenario "{data.name}",
 * exported by mtnftc {__version__}; equations numbered as in the paper (docs/paper.md). */
#include <math.h>

#include "{prefix}.h"
"""
    parts = [
        head,
        _constants(data),
        _reference_code(data),
        _inputs_code(data),
        norm_sq_code(data.basis, "c", data.order, data.network),
        _law(data, prefix.upper()),
        _public(data, prefix),
    ]
    return "\n".join(parts)


def _example(data: ControllerData, prefix: str) -> str:
    P = prefix.upper()
    x = ", ".join(_num(value) for value in data.x0)
    return f"""\
/* {prefix}_example.c: call {prefix}_step ten times at x(0) (no plant is simulated). */
#include <stdio.h>

#include "{prefix}.h"

int main(void)
{{
    {prefix}_state s;
    double x[{P}_N] = {{{x}}}, u[{P}_P];
    int k, j;
    {prefix}_init(&s);
    for (k = 0; k < 10; ++k) {{
        const double t = k * {P}_SAMPLE_TIME;
        const int status = {prefix}_step(t, x, 1, 0, &s, u);
        if (status != {P}_OK) {{
            fprintf(stderr, "t = %g: %s\\n", t, {prefix}_status_message(status));
            return 1;
        }}
        printf("t = %.4f  betahat_F = %.6g  u =", t, s.betahat_F);
        for (j = 0; j < {P}_P; ++j) printf(" %.9g", u[j]);
        printf("\\n");
    }}
    return 0;
}}
"""


def _makefile(prefix: str) -> str:
    return f"""\
# Builds lib{prefix}.a (the controller) and {prefix}_example (a tiny program that calls it).
# Generated by mtnftc {__version__}. Use: make; ./{prefix}_example
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -pedantic
AR ?= ar

all: lib{prefix}.a {prefix}_example

{prefix}.o: {prefix}.c {prefix}.h
\t$(CC) $(CFLAGS) -c {prefix}.c -o $@

lib{prefix}.a: {prefix}.o
\t$(AR) rcs $@ {prefix}.o

{prefix}_example: {prefix}_example.c {prefix}.h lib{prefix}.a
\t$(CC) $(CFLAGS) {prefix}_example.c lib{prefix}.a -lm -o $@

clean:
\trm -f {prefix}.o lib{prefix}.a {prefix}_example

.PHONY: all clean
"""


def c_files(data: ControllerData, prefix: str) -> dict[str, str]:
    """Return the C export's files, name -> text."""
    return {
        f"{prefix}.h": _header(data, prefix),
        f"{prefix}.c": _source(data, prefix),
        f"{prefix}_example.c": _example(data, prefix),
        "Makefile": _makefile(prefix),
    }
