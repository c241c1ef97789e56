"""The MTN middle layer's ``S^T S`` (13) as exported code, one emitter per basis.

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


#: basis kind (:data:`mtnftc.taylor.BASES`) -> emitter ``(lang, order) -> source``
EMITTERS: dict[str, Callable[[str, int], str]] = {"pure": _pure, "full": _full}


def norm_sq_code(kind: str, lang: str, order: int) -> str:
    """Return the ``norm_sq`` function of basis ``kind`` in ``lang``."""
    try:
        emit = EMITTERS[kind]
    except KeyError:
        raise NotImplementedError(f"no exported code for the {kind!r} basis") from None
    return emit(lang, order)
