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

from mtnftc.simulation.engines._layout import SAMPLE_TOL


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


def reachable(level, w, lock, on_command):
    """Return the commands ``[low, high]`` of an actuator whose effect its saturation passes.

    ``level`` the saturation, ``w`` the effectiveness and ``lock`` the additive term of
    ``v = w u + lock`` (5). The saturation on the command (``on_command``): ``[-s, s]``.
    On the output, ``|w u + lock| <= s``: ``[(-s - lock) / w, (s - lock) / w]`` for
    ``w > 0``; with ``w = 0`` (locked, stuck) no command has an effect, and without a
    saturation every one has: ``(-inf, inf)``.
    """
    if on_command:
        return -level, level
    if level == math.inf or not w > 0.0:
        return -math.inf, math.inf
    return (-level - lock) / w, (level - lock) / w


def held_command(previous, target, rate, T, low, high):
    """Return an actuator's held command after one sample: :func:`slew`, then clamped.

    With a rate limit the held command is the actuator's own state (its position), and
    it moves only within ``[low, high]``, the commands whose effect on the output the
    saturation lets through (:func:`reachable`): beyond them it would wind up, and the
    output would answer a reversed command only once the state has slewed back. Without
    a rate limit the command has no memory: the target itself, unclamped (what the
    saturation then clips is the output).
    """
    value = slew(previous, target, rate, T)
    if rate == math.inf:
        return value
    if value > high:
        return high
    if value < low:
        return low
    return value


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


# From 2^52 on every double is an integer: its floor is itself.
INTEGRAL = 4503599627370496.0


def floor_float(x):
    """Return ``floor(x)`` as a float, for any double (inf and NaN stay as they are).

    ``math.floor`` gives an integer: numba's is an int64, which overflows past 2^63,
    and Python's raises on inf and NaN. Below 2^52 the int64 is exact; beyond, ``x``
    is its own floor.
    """
    if not abs(x) < INTEGRAL:
        return x
    return float(math.floor(x))


def quantise(value, step):
    """Return ``step * floor(value / step + 1/2)``, the nearest multiple, in floats."""
    return step * floor_float(value / step + 0.5)


def measure(value, std, step, seed, k, i):
    """Return what the controller sees of state ``i`` at sample ``k``: noise, then quantiser.

    ``std`` the noise's standard deviation (0: none), ``step`` the quantisation step
    (0: none): ``step * floor((value + std * N) / step + 1/2)`` (:func:`quantise`).
    """
    if std > 0.0:
        value = value + std * gauss(seed, k, i)
    if step > 0.0:
        value = quantise(value, step)
    return value
