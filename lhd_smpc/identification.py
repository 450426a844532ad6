"""
Online identification of the articulation actuator: its lag and dead time, from the streams.

The data: the commands the controller sent, with their stamps, and the articulation rate the
hinge turned at (``joint_states`` velocity: the mean over the interval that ends at its stamp).
The model is the one of :mod:`lhd_smpc.actuator`: the valve gets ``c(t) = u(t - d)`` and the
rate follows ``dr/dt = (c - r) / tau``. Over an interval ``h`` with ``c`` held at ``c_k`` the
exact solution gives, for the mean rates ``m_k`` of consecutive intervals (unit static gain),

``m_k - c_{k-1} = a (m_{k-1} - c_{k-1}) + b (c_k - c_{k-1})``,  ``a = e^(-h / tau)``,

with ``c_k`` the mean of the delayed command over interval ``k`` (exact where the command is
constant over the interval; it changes only every control period). For each dead time on a grid
the two coefficients come from linear least squares over a sliding window; the dead time of the
smallest residual wins, and ``tau = -h / ln(a)`` with ``h`` the median interval. ``a <= 0`` is a
lag faster than the samples resolve (``tau = 0``). Dead times that fit equally well (to
:data:`TIE`) give the shortest of them.
A lag beyond ``max_time_constant`` (``a >= 1`` included) or too little excitation in the
commands gives no estimate. A sample taken with the hinge on an articulation bound
(``constrained``) says nothing of the lag: the hinge stopped because of the bound, whatever the
valve did. The equations of the intervals it ends or starts are left out of the fit.

:class:`OnlineIdentification` is the identification as a controller runs it, one code for the
switching MPC and pure pursuit: it takes the commands sent and the measured rates, fits every
:data:`IDENTIFICATION_PERIOD` and hands over the identified actuator when it moved from the one
in use by more than :data:`RETUNE_SHARE` (or :data:`RETUNE_LAG`) or :data:`RETUNE_DELAY`.
:class:`IdentifiesActuator` is the controllers' side of it: with the identified actuator in use
(``actuator_identification``) and no estimate yet, a due fit runs in the control step, before
its command (:meth:`IdentifiesActuator.first_fit`), so that the first estimate acts at once;
every other fit runs in :meth:`IdentifiesActuator.after_step`, which the loop (or node) calls
once the step's command is out, and what it identifies acts from the next step on.
"""

import bisect
from dataclasses import dataclass
import functools
import math
from typing import Optional

from lhd_smpc.actuator import ActuatorParams, CommandBuffer, MAX_DELAY, MAX_TIME_CONSTANT
from lhd_smpc.validation import finite_number
import numpy as np


#: Residual energy, relative to the rates', within which two dead times fit equally well.
TIE = 1e-12
#: Time between two fits of the online identification [s].
IDENTIFICATION_PERIOD = 1.0
#: An identified lag this share (or RETUNE_LAG seconds) away from the one in use retunes.
RETUNE_SHARE, RETUNE_LAG = 0.1, 0.02
#: An identified dead time this far from the one in use retunes [s].
RETUNE_DELAY = 0.015
#: An articulation this close to a bound counts as on it for the identification [rad] (a
#: hinge held by its bound shows no lag; the margin covers the encoder's noise).
BOUND_MARGIN = 0.02


@dataclass(frozen=True)
class IdentificationSettings:
    """
    The sliding window and the dead-time grid of :class:`ActuatorIdentifier`.

    :param window: length of the window of samples [s]
    :param max_delay: largest dead time tried [s]
    :param delay_step: step of the dead-time grid [s]
    :param min_excitation: smallest standard deviation of the commands in the window that
        gives an estimate [rad/s]
    :param min_samples: fewest samples in the window that give an estimate (and fewest
        equations but two: a sample on a bound takes its equations away)
    :param max_time_constant: longest lag a fit may give [s]; a longer one (a window where the
        hinge sat on a bound and stopped following the commands, say) gives no estimate
    :raises ValueError: naming the field
    """

    window: float = 8.0
    max_delay: float = 0.4
    delay_step: float = 0.01
    min_excitation: float = 0.005
    min_samples: int = 20
    max_time_constant: float = 2.0

    def __post_init__(self):
        for name in ('window', 'delay_step', 'max_time_constant'):
            finite_number(name, getattr(self, name), 0.0, strict=True)
        for name in ('max_delay', 'min_excitation'):
            finite_number(name, getattr(self, name), 0.0)
        # A fit the controller cannot use would fail its retune, after the command was sent.
        if self.max_time_constant > MAX_TIME_CONSTANT:
            raise ValueError(f'max_time_constant: must be <= {MAX_TIME_CONSTANT} s (the '
                             f"actuator model's), got {self.max_time_constant!r}")
        if self.max_delay > MAX_DELAY:
            raise ValueError(f"max_delay: must be <= {MAX_DELAY} s (the actuator model's), got "
                             f'{self.max_delay!r}')
        if isinstance(self.min_samples, bool) or not isinstance(self.min_samples, int) \
                or self.min_samples < 3:
            raise ValueError(f'min_samples: expected an integer >= 3, got {self.min_samples!r}')


@dataclass(frozen=True)
class ActuatorEstimate:
    """
    One fit of :class:`ActuatorIdentifier`.

    :param time_constant: identified lag ``tau`` [s]
    :param delay: identified dead time ``d`` [s]
    :param residual: RMS of the fit's residual [rad/s]
    :param samples: samples in the fit
    :param stamp: stamp of the newest sample [s]
    """

    time_constant: float
    delay: float
    residual: float
    samples: int
    stamp: float


class ActuatorIdentifier:
    """
    Least squares on a sliding window, one fit per dead time of a grid.

    :param settings: :class:`IdentificationSettings`
    """

    def __init__(self, settings=None):
        self.settings = settings if settings is not None else IdentificationSettings()
        s = self.settings
        self.commands = CommandBuffer(keep=s.window + s.max_delay + 1.0)
        self.delays = np.arange(0.0, s.max_delay + 0.5 * s.delay_step, s.delay_step)
        self.stamps = []
        self.rates = []
        self.free = []  # per sample: not taken on an articulation bound
        self.estimate: Optional[ActuatorEstimate] = None

    def command(self, stamp, command):
        """Record the command sent at ``stamp``."""
        self.commands.push(stamp, command)

    def sample(self, stamp, rate, constrained=False):
        """
        Record the mean articulation rate over the interval that ends at ``stamp``.

        :param constrained: the hinge was on an articulation bound at ``stamp``; the
            intervals next to it are left out of the fit

        A stamp not after the newest is ignored; non-finite values are ignored.
        """
        if not (math.isfinite(stamp) and math.isfinite(rate)):
            return
        if self.stamps and stamp <= self.stamps[-1]:
            return
        self.stamps.append(float(stamp))
        self.rates.append(float(rate))
        self.free.append(not constrained)
        old = bisect.bisect_left(self.stamps, stamp - self.settings.window)
        if old > 0:
            del self.stamps[:old], self.rates[:old], self.free[:old]

    def _command_integral(self, times):
        """Return the integral of the command from the buffer's first stamp to ``times``."""
        buffer = self.commands
        stamps = np.asarray(buffer.stamps)
        values = np.asarray(buffer.commands)
        cumulative = np.concatenate(([0.0], np.cumsum(values[:-1] * np.diff(stamps))))
        # Before the first stamp the command is buffer.initial; after the last, the last.
        before = np.minimum(times - stamps[0], 0.0) * buffer.initial
        after = np.maximum(times - stamps[-1], 0.0) * values[-1]
        inside = np.interp(np.clip(times, stamps[0], stamps[-1]), stamps, cumulative)
        return inside + before + after

    def fit(self):
        """
        Fit the window now; return the :class:`ActuatorEstimate` or ``None``.

        ``None`` (the last estimate kept in :attr:`estimate`) while the window has too few
        samples or commands, too little excitation, or no dead time gives a lag.
        """
        s = self.settings
        if len(self.stamps) < s.min_samples or len(self.commands) < 2:
            return None
        stamps = np.asarray(self.stamps)
        rates = np.asarray(self.rates)
        h = np.diff(stamps)
        times = stamps[None, :] - self.delays[:, None]          # (delays, samples)
        integral = self._command_integral(times)
        means = np.diff(integral, axis=1) / h                     # c_k of intervals 1..n-1
        if means.shape[1] < 3 or float(np.std(means[0])) < s.min_excitation:
            return None
        m = rates[1:]                                             # m_k of the same intervals
        # The equation of m_k holds where no sample from the start of interval k - 1 to the
        # end of interval k is on a bound.
        free = np.asarray(self.free)
        rows = free[:-2] & free[1:-1] & free[2:]
        if int(rows.sum()) < s.min_samples - 2:
            return None
        m_k, m_before = m[1:][rows], m[:-1][rows]
        c_k, c_before = means[:, 1:][:, rows], means[:, :-1][:, rows]
        y = m_k - c_before                                        # m_k - c_{k-1}
        x1 = m_before - c_before                                  # m_{k-1} - c_{k-1}
        x2 = c_k - c_before                                       # c_k - c_{k-1}
        step = float(np.median(h))
        slowest = math.exp(-step / s.max_time_constant)  # a of the longest lag accepted
        a = lag_coefficient(x1, x2, y, slowest)
        residual = y - a[:, None] * x1 - step_coefficient(a)[:, None] * x2
        cost = np.where(np.isfinite(a), (residual ** 2).mean(1), np.inf)
        if not math.isfinite(float(cost.min())):
            return None
        # The shortest dead time among the fits equal to rounding (TIE of the rates' energy):
        # which of them is smallest would be decided by the rounding.
        best = int(np.flatnonzero(cost <= cost.min() + TIE * float(np.mean(m_k * m_k)))[0])
        tau = 0.0 if a[best] <= 0.0 else -step / math.log(a[best])
        self.estimate = ActuatorEstimate(time_constant=float(tau),
                                         delay=float(self.delays[best]),
                                         residual=float(math.sqrt(cost[best])),
                                         samples=int(y.shape[1]), stamp=float(stamps[-1]))
        return self.estimate


def step_coefficient(a):
    """
    Return ``b = 1 - (1 - a) / (-ln a)`` of the lag coefficient ``a`` (``b(0) = 1``).

    The mean of the lag's output over an interval of ``h`` with ``c`` held is ``c + (r_0 - c)
    g``, ``g = (tau / h) (1 - a) = (1 - a) / (-ln a)``; two consecutive means then give the
    equation of the module's docstring with ``b = 1 - g``: one unknown per dead time, so that a
    dead time shorter than the samples cannot hide in a free ``b`` (at 5 Hz joint_states a
    0.1 s dead time fits exactly as ``a = 0``, ``b = 1/2`` with no dead time at all).
    """
    a = np.asarray(a, dtype=float)
    inside = (a > 0.0) & (a < 1.0)
    safe = np.where(inside, a, 0.5)
    return np.where(inside, _step_in_g(-1.0 / np.log(safe), safe),
                    np.where(a <= 0.0, 1.0, 0.0))


def _step_in_g(g, a):
    """Return :func:`step_coefficient`'s ``b = 1 - g (1 - a)`` from ``g = -1 / ln a`` and ``a``."""
    return 1.0 - g * (1.0 - a)


#: Points of the grid on which :func:`lag_coefficient` brackets the least cost; points and
#: levels of the finer grids (in ``g = tau / h``) across the bracket, each narrowing it to two
#: of its 64 steps: the last grid's step is ``2 / 64^2`` of the first bracket, the final
#: bracket ``4 / 64^2`` of it.
LAG_GRID, LAG_POINTS, LAG_LEVELS = 256, 65, 2
#: The ``a`` that stands for ``a = 0`` in ``g = -1 / ln a`` (where ``g(0) = 0`` has no
#: logarithm), as a share of the first grid step: about ``4.8e-6`` (half the 24th power of the
#: golden ratio's inverse), the smallest lag coefficient above 0 the fit resolves.
LAG_RESOLUTION = 0.5 * (0.5 * (math.sqrt(5.0) - 1.0)) ** 24
_FRACTIONS = np.linspace(0.0, 1.0, LAG_POINTS)


@functools.lru_cache(maxsize=8)
def _lag_grid(slowest):
    """Return the grid ``a`` of ``[0, slowest]``, its ``b(a)`` and its ``g = -1 / ln a``."""
    a = np.linspace(0.0, slowest, LAG_GRID)
    g = -1.0 / np.log(np.maximum(a, LAG_RESOLUTION * a[1]))
    return a, step_coefficient(a), g


def lag_coefficient(x1, x2, y, slowest):
    """
    Return per row the ``a`` in ``[0, slowest]`` of least ``sum (y - a x1 - b(a) x2)^2``.

    Every row (dead time) at once, on the sums of the products (``b``: :func:`step_coefficient`):
    the least cost on a grid of :data:`LAG_GRID` points of ``a`` brackets it (its two
    neighbours); :data:`LAG_LEVELS` grids of :data:`LAG_POINTS` points across the bracket narrow
    it the same way, in ``g = tau / h = -1 / ln a`` (``a = e^(-1/g)``, ``b = 1 - g (1 - a)``,
    smooth down to ``a = 0``, where ``b`` climbs to 1 steeper than a grid in ``a`` follows; a
    bracket from 0 starts at the ``a`` of :data:`LAG_RESOLUTION` of it), and the vertex of the
    parabola through the finest grid's least cost and its neighbours gives the least (where it
    costs less). The least cost at ``a = 0`` is no lag the samples resolve (0), at the upper
    end a lag longer than the limit (no fit: nan).
    """
    s11, s12, s22 = (x1 * x1).sum(1), (x1 * x2).sum(1), (x2 * x2).sum(1)
    r1, r2 = (x1 * y).sum(1), (x2 * y).sum(1)
    columns = [s[:, None] for s in (s11, s12, s22, r1, r2)]

    def cost(g):
        lag = np.exp(-1.0 / g)
        step = _step_in_g(g, lag)
        q11, q12, q22, p1, p2 = columns if g.ndim == 2 else (c[:, 0] for c in columns)
        return (lag * lag * q11 + 2.0 * lag * step * q12 + step * step * q22
                - 2.0 * lag * p1 - 2.0 * step * p2)

    grid, steps, lags = _lag_grid(float(slowest))
    costs = (np.outer(s11, grid * grid) + np.outer(2.0 * s12, grid * steps)
             + np.outer(s22, steps * steps) - np.outer(2.0 * r1, grid) - np.outer(2.0 * r2, steps))
    least = np.argmin(costs, axis=1)
    low, high = lags[np.maximum(least - 1, 0)], lags[np.minimum(least + 1, LAG_GRID - 1)]
    rows = np.arange(least.size)
    for _ in range(LAG_LEVELS):
        points = low[:, None] + (high - low)[:, None] * _FRACTIONS
        values = cost(points)
        index = np.argmin(values, axis=1)
        low = points[rows, np.maximum(index - 1, 0)]
        high = points[rows, np.minimum(index + 1, LAG_POINTS - 1)]
    found, least_cost = points[rows, index], values[rows, index]
    # The vertex of the parabola through the least cost and its two neighbours.
    middle = np.clip(index, 1, LAG_POINTS - 2)
    left, centre, right = (values[rows, middle - 1], values[rows, middle],
                           values[rows, middle + 1])
    curvature = left - 2.0 * centre + right
    bent = (index == middle) & (curvature > 0.0)
    shift = 0.25 * (left - right) / np.where(bent, curvature, 1.0)  # of high - low
    vertex = np.where(bent, found + np.clip(shift, -0.5, 0.5) * (high - low), found)
    vertex_cost = cost(vertex)
    better = vertex_cost < least_cost
    best, best_cost = np.where(better, vertex, found), np.where(better, vertex_cost, least_cost)
    best_a = np.where(costs[:, 0] <= best_cost, 0.0, np.exp(-1.0 / best))
    # The least cost lies at the upper end at every resolution: at the limit or beyond.
    return np.where((least == LAG_GRID - 1) & (best >= lags[-1]), np.nan, best_a)


class OnlineIdentification:
    """
    The actuator identification of a controller: its streams, the fits, the retune decision.

    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (the articulation bounds)
    :param settings: :class:`IdentificationSettings` of the identifier
    """

    def __init__(self, params, settings=None):
        self.params = params
        self.identifier = ActuatorIdentifier(settings)
        self._next_fit = -math.inf

    def command(self, stamp, command):
        """Record the command sent at ``stamp``."""
        self.identifier.command(stamp, command)

    def observe_rate(self, stamp, rate, gamma=None):
        """
        Take the measured articulation rate (``joint_states`` velocity) at ``stamp``.

        :param gamma: the articulation then [rad]; within :data:`BOUND_MARGIN` of a bound the
            sample tells the identification nothing of the lag (the bound stopped the hinge)
        """
        p = self.params
        constrained = gamma is not None and not (
            p.gamma_min + BOUND_MARGIN < gamma < p.gamma_max - BOUND_MARGIN)
        self.identifier.sample(stamp, rate, constrained)

    def retune(self, now, current):
        """
        Fit if a fit is due at ``now``; return the identified actuator if it should be used.

        :param current: the :class:`~lhd_smpc.actuator.ActuatorParams` in use
        :return: :class:`~lhd_smpc.actuator.ActuatorParams`, or ``None`` (no fit due, no
            estimate, or one within the retune thresholds of ``current``)
        """
        if now < self._next_fit:
            return None
        self._next_fit = now + IDENTIFICATION_PERIOD
        estimate = self.identifier.fit()
        if estimate is None:
            return None
        lag_moved = abs(estimate.time_constant - current.time_constant) > max(
            RETUNE_LAG, RETUNE_SHARE * current.time_constant)
        if not lag_moved and abs(estimate.delay - current.delay) <= RETUNE_DELAY:
            return None
        return ActuatorParams(estimate.time_constant, estimate.delay)

    def reset(self):
        """Forget the streams and the estimate."""
        self.identifier = ActuatorIdentifier(self.identifier.settings)
        self._next_fit = -math.inf


class IdentifiesActuator:
    """
    The online identification of a controller (the switching MPC's, pure pursuit's).

    The controller keeps ``identification`` (:class:`OnlineIdentification`, which its step gives
    every command sent) and ``compensation`` (the
    :class:`~lhd_smpc.actuator.DelayCompensation` of the actuator in use), and defines
    ``identifying`` (it uses the identified actuator: ``actuator_identification``) and
    ``use_actuator``.
    """

    @property
    def identifier(self):
        """Return the :class:`ActuatorIdentifier` of the commands (its ``estimate``)."""
        return self.identification.identifier

    def observe_rate(self, stamp, rate, gamma=None):
        """Take the measured articulation rate at ``stamp`` (:class:`OnlineIdentification`)."""
        self.identification.observe_rate(stamp, rate, gamma)

    def first_fit(self, now):
        """
        Fit in the step, before its command, while identifying and no fit gave an estimate.

        The controller starts on what it was told (told nothing: the ideal actuator), which a
        slow valve with dead time does not forgive for long: pure pursuit on tau 0.5 s with
        0.2 s dead time diverged when its first estimate acted one step later than its fit. So
        the first estimate acts at once, on the command of the step whose fit gives it (the few
        fits before it find too few samples and cost next to nothing); every later fit refines
        an estimate and waits until the command is out (:meth:`after_step`). The controller's
        step calls this before it predicts.

        :return: whether the actuator in use changed
        """
        if not self.identifying or self.identifier.estimate is not None:
            return False
        return self.after_step(now)

    def after_step(self, now):
        """
        Fit if a fit is due at ``now``, the instant of the step whose command is out.

        Called once that command is sent (no step waits for a fit, but for the first estimate:
        :meth:`first_fit`); with ``identifying`` an identified actuator that moved past the
        retune thresholds is used from the next step on. Without, the fit still runs at its
        cadence, for the diagnostics (``identifier.estimate``).

        :return: whether the actuator in use changed
        """
        identified = self.identification.retune(now, self.compensation.params)
        if identified is None or not self.identifying:
            return False
        self.use_actuator(identified)
        return True
