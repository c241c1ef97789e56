"""Sampled-data control, one rule set for both engines: instants, limits, measurements.

The controller runs at ``t_k = k T`` (the float ``k * T``). A sample instant within
``SAMPLE_TOL * T`` of a segment boundary or of a state-dependent switch is taken *at*
the boundary (at the start of the later piece, once: :func:`take_sample`), so no
integration piece is shorter than that. Plain scalar
Python: numba compiles it inside the driver, and the reference engine calls it as it is.

The measurement noise is counter-based: the normal number of state ``i`` at sample
``k`` is a function of ``(seed, k, i)`` alone (:func:`gauss`), so both engines, any
order of evaluation and any restart draw the same numbers. The hash is murmur3's
32-bit finaliser, written with products below 2^48 so that Python's integers and
numba's int64 compute the same bits.
"""

import math

from mtnftc.engines._layout import SAMPLE_TOL


def sample_due(t, T):
    """Return whether a sample instant ``k T`` lies within the tolerance of ``t``."""
    k = math.floor(t / T + 0.5)
    return abs(k * T - t) <= SAMPLE_TOL * T


def sample_index(t, T):
    """Return ``k`` of the sample instant ``k T`` nearest ``t``."""
    return math.floor(t / T + 0.5)


def take_sample(t, T, last):
    """Return whether a piece starting at ``t`` samples there, marking the sample taken.

    It does if a sample instant lies within the tolerance of ``t`` (:func:`sample_due`)
    and that sample is not taken yet: ``last[0]`` holds the index of the last sample
    taken (``-1``: none). A state-dependent switch (or a breakpoint) within the
    tolerance after a sample, or two of them within it, does not sample twice.
    """
    k = sample_index(t, T)
    if k <= last[0] or abs(k * T - t) > SAMPLE_TOL * T:
        return False
    last[0] = k
    return True


def next_stop(t, end, T):
    """Return the first sample instant after ``t`` (past the tolerance), or ``end``.

    A sample within the tolerance before ``end`` is left to the next segment's start.
    """
    tol = SAMPLE_TOL * T
    k = math.floor(t / T)
    for _ in range(4):  # k T rounds to either side of t: at most two steps
        if k * T > t + tol:
            break
        k += 1
    stop = k * T
    if stop >= end - tol:
        return end
    return stop


def slew(previous, target, rate, T):
    """Return the held command after a rate limit ``rate`` per second over one sample.

    ``previous + clip(target - previous, -rate T, rate T)``; with no limit (``rate``
    infinite) the target itself, to the bit.
    """
    if rate == math.inf:
        return target
    step, most = target - previous, rate * T
    if step > most:
        step = most
    elif step < -most:
        step = -most
    return previous + step


def saturate(value, level):
    """Return ``value`` clipped to ``[-level, level]`` (NaN stays NaN)."""
    if value > level:
        return level
    if value < -level:
        return -level
    return value


MASK32 = 0xFFFFFFFF


def mul32(x, c):
    """Return ``x c mod 2^32`` for ``x, c < 2^32``, every product below 2^48 (exact in int64)."""
    low = x * (c & 0xFFFF)
    high = ((x * (c >> 16)) & 0xFFFF) << 16
    return (low + high) & MASK32


def fmix32(h):
    """Return murmur3's finaliser of the 32-bit ``h``: a bijection that mixes every bit."""
    h ^= h >> 16
    h = mul32(h, 0x85EBCA6B)
    h ^= h >> 13
    h = mul32(h, 0xC2B2AE35)
    h ^= h >> 16
    return h


def gauss(seed, k, i):
    """Return the standard normal number of state ``i`` at sample ``k`` (Box-Muller).

    ``seed``, ``k``, ``i`` are integers in ``[0, 2^32)``; two 32-bit uniforms,
    ``u1`` in ``(0, 1]`` and ``u2`` in ``[0, 1)``, give ``sqrt(-2 ln u1) cos(2 pi u2)``.
    """
    h1 = fmix32((fmix32((fmix32(seed & MASK32) ^ (k & MASK32)) & MASK32) ^ i) & MASK32)
    h2 = fmix32(h1 ^ 0x68E31DA4)
    u1 = (h1 + 1) / 4294967296.0
    u2 = h2 / 4294967296.0
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def measure(value, std, step, seed, k, i):
    """Return what the controller sees of state ``i`` at sample ``k``: noise, then quantiser.

    ``std`` the noise's standard deviation (0: none), ``step`` the quantisation step
    (0: none): ``step * floor((value + std * N) / step + 1/2)``.
    """
    if std > 0.0:
        value = value + std * gauss(seed, k, i)
    if step > 0.0:
        value = step * math.floor(value / step + 0.5)
    return value
