"""The approximator's ``S^T S`` as exported code, one emitter per basis.

An emitter takes the target language (``"c"`` or ``"python"``) and the order ``m`` and
returns the source of one function, ``norm_sq``: in C ``static double norm_sq(const
double *chi, int q)``, in Python ``def _norm_sq(chi)``. A new basis (an approximator the
controller gains) is one more function in :data:`EMITTERS`.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["EMITTERS", "norm_sq_code"]


def _pure(lang: str, order: int) -> str:
    """``sum_i sum_{k=1..m} chi_i^(2k)``: the paper's pure powers."""
    if lang == "c":
        return f"""\
/* S^T S of the pure-power MTN of order {order} (13): sum_i sum_(k=1..{order}) chi_i^(2k). */
static double norm_sq(const double *chi, int q)
{{
    double total = 0.0;
    int i, k;
    for (i = 0; i < q; ++i) {{
        const double c2 = chi[i] * chi[i];
        double power = 1.0, sum = 0.0;
        for (k = 0; k < {order}; ++k) {{
            power *= c2;
            sum += power;
        }}
        total += sum;
    }}
    return total;
}}
"""
    return f'''\
def _norm_sq(chi):
    """S^T S of the pure-power MTN of order {order} (13): sum_i sum_(k=1..{order}) chi_i^(2k)."""
    total = 0.0
    for value in chi:
        c2 = value * value
        power, part = 1.0, 0.0
        for _ in range({order}):
            power *= c2
            part += power
        total += part
    return total
'''


def _full(lang: str, order: int) -> str:
    """Every monomial of degree 1..m: the complete homogeneous sums h_1..h_m of chi_i^2.

    ``S^T S = sum over monomials prod chi_i^(2 e_i) = h_1(c) + ... + h_m(c)`` with
    ``c_i = chi_i^2``, and ``h_d`` over the first k inputs is ``h_d + c_k h_(d-1)`` over
    them: O(q m) operations, however many monomials (``C(q + m, m) - 1``) there are.
    """
    if lang == "c":
        return f"""\
/* S^T S of the full MTN of order {order} (every monomial of degree 1..{order}), (13):
 * the complete homogeneous sums h_1..h_{order} of chi_i^2, built one input at a time. */
static double norm_sq(const double *chi, int q)
{{
    double h[{order + 1}], total = 0.0;
    int i, d;
    h[0] = 1.0;
    for (d = 1; d <= {order}; ++d) {{
        h[d] = 0.0;
    }}
    for (i = 0; i < q; ++i) {{
        const double c2 = chi[i] * chi[i];
        for (d = 1; d <= {order}; ++d) {{
            h[d] += c2 * h[d - 1];
        }}
    }}
    for (d = 1; d <= {order}; ++d) {{
        total += h[d];
    }}
    return total;
}}
"""
    return f'''\
def _norm_sq(chi):
    """S^T S of the full MTN of order {order} (every monomial of degree 1..{order}), (13).

    The complete homogeneous sums h_1..h_{order} of chi_i^2, built one input at a time.
    """
    h = [1.0] + [0.0] * {order}
    for value in chi:
        c2 = value * value
        for d in range(1, {order + 1}):
            h[d] += c2 * h[d - 1]
    return sum(h[1:])
'''


def _grid_constants(lang: str, network) -> str:
    centres, width = network
    values = ", ".join(repr(float(c)) for c in centres)
    if lang == "c":
        return (
            f"static const double NET_CENTRES[{len(centres)}] = {{{values}}};\n"
            f"static const double NET_WIDTH = {float(width)!r};\n"
        )
    return f"_NET_CENTRES = ({values},)\n_NET_WIDTH = {float(width)!r}\n"


def _rbf(lang: str, order: int, network) -> str:
    """Emit a Gaussian RBF network on a grid: ``prod_d sum_m exp(-2 (chi_d - c_m)^2 / w^2)``."""
    head = _grid_constants(lang, network)
    if lang == "c":
        return head + (
            f"/* S^T S of the Gaussian RBF network with {order} centres per input on a\n"
            " * grid (mtnftc.control.approximators):\n"
            " * prod_d sum_m exp(-2 (chi_d - c_m)^2 / w^2). */\n"
            "static double norm_sq(const double *chi, int q)\n"
            "{\n"
            "    const double w2 = NET_WIDTH * NET_WIDTH;\n"
            "    double total = 1.0;\n"
            "    int i, m;\n"
            "    for (i = 0; i < q; ++i) {\n"
            "        double sum = 0.0;\n"
            f"        for (m = 0; m < {order}; ++m) {{\n"
            "            const double d = chi[i] - NET_CENTRES[m];\n"
            "            sum += exp(-2.0 * (d * d / w2));\n"
            "        }\n"
            "        total *= sum;\n"
            "    }\n"
            "    return total;\n"
            "}\n"
        )
    return head + (
        "\n\ndef _norm_sq(chi):\n"
        f'    """S^T S of the Gaussian RBF network with {order} centres per input on a grid.\n'
        "\n"
        "    prod_d sum_m exp(-2 (chi_d - c_m)^2 / w^2) (mtnftc.control.approximators).\n"
        '    """\n'
        "    w2 = _NET_WIDTH * _NET_WIDTH\n"
        "    total = 1.0\n"
        "    for value in chi:\n"
        "        part = 0.0\n"
        "        for centre in _NET_CENTRES:\n"
        "            d = value - centre\n"
        "            part += math.exp(-2.0 * (d * d / w2))\n"
        "        total *= part\n"
        "    return total\n"
    )


def _fuzzy(lang: str, order: int, network) -> str:
    """Emit fuzzy basis functions on a grid: ``prod_d sum mu^2 / (prod_d sum mu)^2``.

    Each input's memberships relative to its nearest centre, as mtnftc computes them.
    """
    head = _grid_constants(lang, network)
    if lang == "c":
        return head + (
            f"/* S^T S of the fuzzy basis functions with {order} Gaussian memberships per\n"
            " * input on a grid (mtnftc.control.approximators): prod_d sum_m mu_m^2 /\n"
            " * (prod_d sum_m mu_m)^2, each input's memberships relative to its nearest\n"
            " * centre (the ratio does not change). */\n"
            "static double norm_sq(const double *chi, int q)\n"
            "{\n"
            "    const double w2 = NET_WIDTH * NET_WIDTH;\n"
            "    double num = 1.0, den = 1.0;\n"
            "    int i, m;\n"
            "    for (i = 0; i < q; ++i) {\n"
            "        double nearest = HUGE_VAL, sum2 = 0.0, sum = 0.0;\n"
            f"        for (m = 0; m < {order}; ++m) {{\n"
            "            const double d = chi[i] - NET_CENTRES[m];\n"
            "            if (d * d / w2 < nearest) nearest = d * d / w2;\n"
            "        }\n"
            f"        for (m = 0; m < {order}; ++m) {{\n"
            "            const double d = chi[i] - NET_CENTRES[m];\n"
            "            const double mu = exp(-(d * d / w2 - nearest));\n"
            "            sum2 += mu * mu;\n"
            "            sum += mu;\n"
            "        }\n"
            "        num *= sum2;\n"
            "        den *= sum;\n"
            "    }\n"
            "    return num / (den * den);\n"
            "}\n"
        )
    return head + (
        "\n\ndef _norm_sq(chi):\n"
        f'    """S^T S of the fuzzy basis functions, {order} memberships per input on a grid.\n'
        "\n"
        "    prod_d sum_m mu_m^2 / (prod_d sum_m mu_m)^2, each input's memberships relative\n"
        "    to its nearest centre (mtnftc.control.approximators).\n"
        '    """\n'
        "    w2 = _NET_WIDTH * _NET_WIDTH\n"
        "    num, den = 1.0, 1.0\n"
        "    for value in chi:\n"
        "        nearest = min((value - c) * (value - c) / w2 for c in _NET_CENTRES)\n"
        "        part2, part = 0.0, 0.0\n"
        "        for centre in _NET_CENTRES:\n"
        "            d = value - centre\n"
        "            mu = math.exp(-(d * d / w2 - nearest))\n"
        "            part2 += mu * mu\n"
        "            part += mu\n"
        "        num *= part2\n"
        "        den *= part\n"
        "    return num / (den * den)\n"
    )


#: approximator kind -> emitter ``(lang, order, network) -> source``: ``order`` is the
#: MTN's order or a grid network's number of centres, ``network`` its (centres, width).
EMITTERS: dict[str, Callable[[str, int, object], str]] = {
    "pure": lambda lang, order, _: _pure(lang, order),
    "full": lambda lang, order, _: _full(lang, order),
    "rbf": _rbf,
    "fuzzy": _fuzzy,
}


def norm_sq_code(kind: str, lang: str, order: int, network=None) -> str:
    """Return the ``norm_sq`` function of approximator ``kind`` in ``lang``."""
    try:
        emit = EMITTERS[kind]
    except KeyError:
        raise NotImplementedError(f"no exported code for the {kind!r} basis") from None
    return emit(lang, order, network)
