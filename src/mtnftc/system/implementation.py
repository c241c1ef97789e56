"""The effects of a real implementation of the controller (issue 10), ``[implementation]``.

Every setting is off by default, so a scenario without the table runs as the paper's
continuous-time controller with unbounded actuators, which knows each fault the instant
it happens.

Fault detection (docs/faults.md):

* ``detection_delay`` ``d >= 0``: the controller learns of each change of the actuators
  (a fault's onset, and the end of an intermittent one) ``d`` seconds after it happens.
  Until then it keeps the ``h'_{n,k}`` and locked sum (8) of the phase before: on
  ``[t_q + d, t_{q+1} + d)`` it uses phase q's, while the plant is in phase q from
  ``t_q`` on. ``d >= t_final`` is ``controller.fault_aware = false`` (for faults after
  t = 0; a fault at t = 0 belongs to the initial set-up, which the controller knows).
* ``lock_estimate_error`` ``e``: the controller's lock values are ``vbar_j + e_j``
  (an additive error; one number for every actuator, or one per actuator), so its
  locked sum in (45) is ``sum_{j locked} hbar_{n_j,k} (vbar_j + e_j)`` while the plant
  gets ``vbar_j``. It applies to lock-in-place faults only.

Sampled-data control and actuator limits (docs/engines.md, "Sampled-data control"):

* ``sample_time`` ``T > 0``: the controller runs at ``t_k = k T`` (``t = 0`` included);
  its command ``v0`` is held (zero-order hold) while the plant evolves continuously,
  and its own states (the estimates ``betahat``) are held between samples and jump at
  each sample by the exact zero-order-hold solution of their laws (48), (49) with the
  forcing held over the sample, ``b_{k+1} = e^{-Lambda T} b_k + (1 - e^{-Lambda T}) /
  Lambda f_k = b_k + (1 - e^{-Lambda T}) / Lambda b'_k`` (:func:`zoh`, the update
  ``mtnftc export`` writes too).
* ``saturation`` ``s > 0`` (one number, or one per actuator): what actuator j delivers,
  ``v_j`` of (5), is clipped to ``[-s_j, s_j]``: ``v_j = sat(w_j u_j + V_j)``. A locked
  actuator delivers its lock value, which must lie inside. The controller does not
  know the limits.
* ``saturation_on`` (needs ``saturation``): ``"output"`` (the default, as above: the
  saturation acts after the fault) or ``"command"``: the command saturates and the
  fault acts on what passes, ``v_j = w_j sat(u_j) + V_j`` (a 50 %-effective actuator
  then delivers at most half its limit).
* ``rate_limit`` ``r > 0`` per second (one number, or one per actuator; needs
  ``sample_time``): a slew limit per sample on each actuator's held command,
  ``u_{j,k} = u_{j,k-1} + clip(rho_j v0_k - u_{j,k-1}, -r_j T, r_j T)``, kept within the
  commands whose effect the saturation passes (``[(-s_j - V_j) / w_j, (s_j - V_j) /
  w_j]`` on the output, ``[-s_j, s_j]`` on the command: no wind-up), from
  ``u_{j,-1} = 0`` (``rate_limit_start = "rest"``, the default: the actuators start at
  rest) or from the first command (``"first_command"``: ``u_{j,0} = rho_j v0_0``); the
  actuator then delivers ``v_j = sat(w_j u_j + V_j)`` (or its lock value).

Measurement, at the samples (each needs ``sample_time``):

* ``noise`` (std per state, ``>= 0``; one number or n) and ``noise_seed``: the
  controller sees ``x_i + std_i N_{k,i}``, ``N`` a standard normal number drawn by a
  counter-based generator keyed by ``(seed, k, i)``
  (:func:`mtnftc.simulation.engines.kernel.sampling.gauss`), the same in both engines.
* ``quantisation`` (step per state, ``> 0``; one number or n): the reading is rounded to
  the nearest multiple of the step (after the noise), ``q floor(x / q + 1/2)``.
* ``measurement_delay`` ``d`` (a multiple ``m T`` of the sample time): at ``t_k`` the
  controller sees the reading taken at ``t_{k-m}``; before ``m`` samples have passed,
  the reading of ``t = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError

__all__ = [
    "FIRST_SAMPLE_FACTOR",
    "MAX_SAMPLES",
    "RATE_LIMIT_STARTS",
    "SATURATION_ON",
    "Implementation",
    "estimate_updates",
    "zoh",
]

MAX_SAMPLES = 10_000_000
"""Most controller samples a run may ask for (``t_final / sample_time``)."""
MAX_DELAY_SAMPLES = 100_000
"""Most samples a measurement may be delayed by (the driver keeps that many readings)."""
FIRST_SAMPLE_FACTOR = 10.0
"""The reach of the first sample's command change above which a sampled run warns.

:meth:`~.closed_loop.ClosedLoop.first_sample_change`: the change, held for one
sample, would drive the last state more than 10 times ``|z_n|``, five times the
stability limit 2 of a held first-order loop (``z_{k+1} = (1 - m) z_k``). Measured
(docs/implementation.md): Example 1 at 100 Hz reaches 3.4 and completes, at 50 Hz 13
and diverges; Example 2 starts on ``y_d`` (0); demo-4state reaches 0.26 at 10 kHz and
completes, 27 at 1 kHz and diverges.
"""
GAUSS_MAX = math.sqrt(-2.0 * math.log(2.0**-32))
"""The largest ``|N|`` the noise generator draws (Box-Muller on a uniform ``u1 >= 2^-32``)."""
NO_NOISE = "seeds the sensor noise, and there is none: give implementation.noise too"
SATURATION_ON = ("output", "command")
"""Where the saturation acts: on what the actuator delivers (after the fault), or its command."""
RATE_LIMIT_STARTS = ("rest", "first_command")
"""Where the rate limiter starts: at rest (``u = 0``), or at the first sample's command."""


def zoh(rate: float, T: float) -> tuple[float, float]:
    """Return ``e^{-rate T}`` and ``(1 - e^{-rate T}) / rate`` (``T`` for ``rate = 0``).

    The exact solution of ``b' = -rate b + f`` over ``[t_k, t_k + T]`` with ``f``
    held is ``b_{k+1} = decay b_k + gain f_k``, i.e. ``b_k + gain b'_k`` (expm1: no
    cancellation for a small ``rate T``).
    """
    if rate == 0.0:
        return 1.0, T
    return math.exp(-rate * T), -math.expm1(-rate * T) / rate


def estimate_updates(ctrl, T: float) -> list[tuple[float, float]]:
    """Return ``(decay, gain)`` of :func:`zoh` for each controller state over ``T``.

    The paper's: ``betahat_1..n`` with ``Lambda_1..n`` (49), then ``betahat`` with
    ``Lambda_F`` (48), or ``(1, 0)`` without the external-fault term (``betahat`` keeps
    its value). The PID: its integral (rate 0) and its filter (rate ``1 / tf``); the PPC
    has no states. The one source of the update for the simulator's sampled mode and
    ``mtnftc export``.
    """
    return [(1.0, 0.0) if d is None else zoh(d, T) for d in ctrl.state_decays()]


def _per_actuator(value: object, key: str, check=v.positive, what: str = "actuator"):
    """Return a checked number, a tuple of them, or None (the setting is off)."""
    if value is None:
        return None
    if isinstance(value, (list, tuple)):
        if not value:
            raise ScenarioError(f"expected a number or one per {what}, got []", key=key)
        return v.vector(value, key, check=check)
    return check(value, key)


@dataclass(frozen=True)
class Implementation:
    """How the controller is implemented; the defaults are the paper's ideal controller.

    Parameters
    ----------
    detection_delay
        Seconds ``>= 0`` between an actuator change and the controller's knowing of it.
    lock_estimate_error
        Additive error of the controller's lock values: one number, or one per actuator.
    sample_time
        ``T > 0``: the controller runs every ``T`` seconds with a zero-order hold;
        ``None`` (default): continuous time.
    saturation
        The magnitude limit of what each actuator delivers: one number, or one per
        actuator; ``None`` (default): none.
    saturation_on
        ``"output"`` (default): the saturation clips what the actuator delivers,
        ``sat(w u + V)``; ``"command"``: it clips the command before the fault acts,
        ``w sat(u) + V``. Needs ``saturation`` when not the default.
    rate_limit
        The slew limit (per second) of each actuator's held command: one number, or
        one per actuator; needs ``sample_time``. ``None`` (default): none.
    rate_limit_start
        ``"rest"`` (default): the limited commands start at 0; ``"first_command"``: at
        the first sample's command. Needs ``rate_limit`` when not the default.
    noise, noise_seed
        The standard deviation of the sensor noise on each state (one number, or n),
        and the generator's seed (an integer in ``[0, 2^32)``); needs ``sample_time``.
    quantisation
        The quantisation step of each state's reading (one number, or n); needs
        ``sample_time``.
    measurement_delay
        The delay of the readings, a multiple of ``sample_time``.
    """

    # -- fault detection --
    detection_delay: float = 0.0
    lock_estimate_error: float | tuple = 0.0
    # -- sampling and actuator limits --
    sample_time: float | None = None
    saturation: float | tuple | None = None
    saturation_on: str = "output"
    rate_limit: float | tuple | None = None
    rate_limit_start: str = "rest"
    # -- measurement --
    noise: float | tuple | None = None
    noise_seed: int = 0
    quantisation: float | tuple | None = None
    measurement_delay: float | None = None

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        # -- fault detection --
        set_("detection_delay", v.nonnegative(self.detection_delay, "detection_delay"))
        error = self.lock_estimate_error
        if isinstance(error, (list, tuple)):
            if not error:
                raise ScenarioError(
                    "expected a number or p numbers, got []", key="lock_estimate_error"
                )
            set_("lock_estimate_error", v.vector(error, "lock_estimate_error"))
        else:
            set_("lock_estimate_error", v.real(error, "lock_estimate_error"))
        # -- sampling and actuator limits --
        if self.sample_time is not None:
            set_("sample_time", v.positive(self.sample_time, "sample_time"))
        set_("saturation", _per_actuator(self.saturation, "saturation"))
        set_("rate_limit", _per_actuator(self.rate_limit, "rate_limit"))
        if self.rate_limit is not None and self.sample_time is None:
            raise ScenarioError(
                "a rate limit acts per sample on the held command: give "
                "implementation.sample_time too",
                key="rate_limit",
            )
        _choice(self.saturation_on, "saturation_on", SATURATION_ON, self.saturation, "saturation")
        _choice(
            self.rate_limit_start,
            "rate_limit_start",
            RATE_LIMIT_STARTS,
            self.rate_limit,
            "rate_limit",
        )
        # -- measurement --
        set_("noise", _per_actuator(self.noise, "noise", v.nonnegative, "state"))
        set_("noise_seed", v.integer(self.noise_seed, "noise_seed", low=0, high=2**32 - 1))
        if self.noise_seed != 0 and self.noise is None:
            raise ScenarioError(NO_NOISE, key="noise_seed")
        set_("quantisation", _per_actuator(self.quantisation, "quantisation", what="state"))
        if self.measurement_delay is not None:
            set_("measurement_delay", v.nonnegative(self.measurement_delay, "measurement_delay"))
        for name in ("noise", "quantisation", "measurement_delay"):
            if getattr(self, name) is not None and self.sample_time is None:
                raise ScenarioError(
                    "the controller measures at its samples: give implementation.sample_time too",
                    key=name,
                )
        if self.measurement_delay is not None:
            m = round(self.measurement_delay / self.sample_time)
            if abs(m * self.sample_time - self.measurement_delay) > 1e-9 * self.sample_time:
                raise ScenarioError(
                    f"{self.measurement_delay:g} s is not a multiple of sample_time = "
                    f"{self.sample_time:g} s",
                    key="measurement_delay",
                )
            if m > MAX_DELAY_SAMPLES:
                raise ScenarioError(
                    f"{m} samples, more than {MAX_DELAY_SAMPLES}", key="measurement_delay"
                )

    # -- fault detection --
    def lock_errors(self, p: int) -> np.ndarray:
        """Return ``e_1..e_p`` of ``lock_estimate_error`` for ``p`` actuators.

        Raises
        ------
        ScenarioError
            If a list of errors does not have ``p`` entries.
        """
        return self._kept(("lock_errors", p), lambda: self._lock_errors(p))

    def _lock_errors(self, p: int) -> np.ndarray:
        error = self.lock_estimate_error
        if isinstance(error, tuple):
            if len(error) != p:
                raise ScenarioError(
                    f"expected one number or {p} (one per actuator), got {len(error)}",
                    key="lock_estimate_error",
                )
            return np.array(error, dtype=float)
        return np.full(p, error)

    def _kept(self, key: tuple, make) -> np.ndarray | tuple:
        """Return ``make()``, made once per ``key`` (read-only: a batch's variants share it)."""
        kept = self._arrays
        if key not in kept:
            out = make()
            for a in out if isinstance(out, tuple) else (out,):
                a.flags.writeable = False
            kept[key] = out
        return kept[key]

    @cached_property
    def _arrays(self) -> dict:
        """What is made once per instance: arrays by key, and the readings checks passed."""
        return {}

    # -- sampling and actuator limits --
    @property
    def sampled(self) -> bool:
        """Whether the controller runs in discrete time (a ``sample_time`` is set)."""
        return self.sample_time is not None

    def limits(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """Return the saturation levels and rate limits of ``p`` actuators (``inf``: none).

        Raises
        ------
        ScenarioError
            If a list does not have ``p`` entries.
        """
        return self._kept(
            ("limits", p),
            lambda: (
                _broadcast(self.saturation, p, "saturation"),
                _broadcast(self.rate_limit, p, "rate_limit"),
            ),
        )

    @property
    def measured(self) -> bool:
        """Whether the controller sees noisy, quantised or delayed states."""
        return self.delay_samples > 0 or any(
            x is not None for x in (self.noise, self.quantisation)
        )

    @property
    def delay_samples(self) -> int:
        """The measurement delay in samples (0 without one)."""
        if not self.measurement_delay:
            return 0
        return round(self.measurement_delay / self.sample_time)

    def measurement(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Return the noise std and quantisation step of ``n`` states (0: none).

        Raises
        ------
        ScenarioError
            If a list does not have ``n`` entries.
        """
        return self._kept(
            ("measurement", n),
            lambda: (
                _broadcast(self.noise, n, "noise", 0.0, "state"),
                _broadcast(self.quantisation, n, "quantisation", 0.0, "state"),
            ),
        )

    def check(self, sc) -> None:
        """Check the settings against scenario ``sc`` (actuators, locks, horizon).

        Raises
        ------
        ScenarioError
            Naming the key: a list of the wrong length, a saturation below a lock
            value's magnitude, a sample time longer than the horizon, or more samples
            than :data:`MAX_SAMPLES` or than ``simulation.max_steps``.
        """
        sat, _ = self.limits(sc.p)
        self._check_readings(sc.n, sc.simulation.divergence_bound)
        for phase in sc.actuators.phases() if self.saturation is not None else ():
            for j in np.flatnonzero(phase.locked):
                if abs(phase.vbar[j]) > sat[j]:
                    raise ScenarioError(
                        f"actuator {j + 1} is locked at {phase.vbar[j]:g} from t = "
                        f"{phase.start:g}, beyond its saturation {sat[j]:g}",
                        key="saturation",
                    )
        if self.sample_time is None:
            return
        T, t_final = self.sample_time, sc.simulation.t_final
        if T > t_final:
            raise ScenarioError(
                f"{T:g} s is longer than the horizon simulation.t_final = {t_final:g} s",
                key="sample_time",
            )
        samples = t_final / T
        if samples > MAX_SAMPLES:
            raise ScenarioError(
                f"t_final / sample_time = {samples:.3g} samples, more than {MAX_SAMPLES:.0e}",
                key="sample_time",
            )
        if samples >= sc.simulation.max_steps:
            raise ScenarioError(
                f"t_final / sample_time = {samples:.6g} samples need at least as many steps, "
                f"and simulation.max_steps = {sc.simulation.max_steps}: raise "
                "simulation.max_steps",
                key="sample_time",
            )

    def _check_readings(self, n: int, bound: float) -> None:
        """Check that every reading ``q floor((x + std N) / q + 1/2)`` is a finite number.

        For ``|x|`` up to ``simulation.divergence_bound`` (where a run stops): the noisy
        value ``|x| + std |N|`` (``|N| <= GAUSS_MAX``) must be finite, and divided by the
        step it must stay finite too; a step must be a normal double (a subnormal one has
        lost its precision). Passed once for ``(n, bound)``, it is not rerun: a batch
        checks thousands of variants that share their settings.
        """
        passed = self._arrays.setdefault("readings passed", set())
        if (n, bound) in passed:
            return
        self._readings_checked(n, bound)
        passed.add((n, bound))

    def _readings_checked(self, n: int, bound: float) -> None:
        noise, step = self.measurement(n)
        with np.errstate(over="ignore"):
            reach = bound + GAUSS_MAX * noise
        for i in np.flatnonzero(~np.isfinite(reach)):
            key = f"noise[{i}]" if isinstance(self.noise, tuple) else "noise"
            raise ScenarioError(
                f"a std of {noise[i]:g} makes the noisy reading x + std N overflow "
                f"(|N| up to {GAUSS_MAX:.3g}): it must stay below "
                f"{(v.HUGE - bound) / GAUSS_MAX:.4g}",
                key=key,
            )
        lowest = np.maximum(v.TINY, reach / v.HUGE)
        for i in np.flatnonzero((step > 0) & (step < lowest)):
            key = f"quantisation[{i}]" if isinstance(self.quantisation, tuple) else "quantisation"
            if lowest[i] == v.TINY:
                why = f"is subnormal (below the smallest normal double, {v.TINY:.4g})"
            else:
                why = (
                    f"is below {lowest[i]:.4g} = {reach[i]:.4g} (simulation.divergence_bound "
                    "plus the noise's reach) / the largest double, so x / q overflows for "
                    "a state the run allows"
                )
            raise ScenarioError(
                f"a step of {step[i]:g} {why}: the reading q floor(x / q + 1/2) divides by it",
                key=key,
            )

    def non_default(self) -> dict:
        """Return the settings that differ from their defaults, by name."""
        default = Implementation()
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if getattr(self, f.name) != getattr(default, f.name)
        }


def _choice(value: object, key: str, choices: tuple, needs: object, needed: str) -> None:
    """Check a choice among ``choices``; one other than the first needs setting ``needed``."""
    if not isinstance(value, str) or value not in choices:
        raise ScenarioError(f"must be one of {', '.join(choices)}, got {value!r}", key=key)
    if value != choices[0] and needs is None:
        raise ScenarioError(
            f"{value!r} changes how implementation.{needed} acts: give {needed} too", key=key
        )


def _broadcast(
    value: float | tuple | None, p: int, key: str, off: float = math.inf, what="actuator"
) -> np.ndarray:
    if value is None:
        return np.full(p, off)
    if isinstance(value, tuple):
        if len(value) != p:
            raise ScenarioError(
                f"expected one number or {p} (one per {what}), got {len(value)}", key=key
            )
        return np.array(value, dtype=float)
    return np.full(p, float(value))
