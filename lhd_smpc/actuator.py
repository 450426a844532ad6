"""
The articulation actuator: dead time, first-order lag, and the stamped command buffer.

A hydraulic articulation does not turn at the commanded rate at once. The model, between the
commanded rate ``u_cmd`` [rad/s] and the rate ``r`` the hinge actually turns at:

- dead time ``d`` [s]: the command sent at ``t`` reaches the valve at ``t + d``, so the lag is
  driven by ``c(t) = u_cmd(t - d)``;
- first-order lag with the time constant ``tau`` [s]: ``dr/dt = (c - r) / tau``; with ``c`` held
  over ``h``, exactly ``r(h) = c + (r_0 - c) e^(-h / tau)``, whose mean over ``h`` is
  ``c + (r_0 - c) (tau / h) (1 - e^(-h / tau))``;
- then the existing limits of :mod:`lhd_smpc.vehicle`: the commands are clipped to
  ``|u| <= gamma_rate_max`` (so ``r``, a convex mix of them, stays within it too) and the
  articulation stops at its bounds (``dgamma/dt = r`` until ``gamma`` meets one).

``tau = d = 0`` is the paper's ideal actuator, ``dgamma/dt = u``. The same buffer of stamped
commands serves the plant (what reaches the valve when) and the controllers (the commands that
act between a measurement's stamp and the instant a new command takes effect), as Autoware's
``input_delay`` and Nav2's latency compensation keep one.
"""

import bisect
from dataclasses import dataclass
import math

from lhd_smpc.validation import finite_number

#: Longest dead time the buffer keeps commands for [s].
MAX_DELAY = 5.0
#: Longest time constant accepted [s].
MAX_TIME_CONSTANT = 10.0
# Two instants closer than this are the same (stamps are integer nanoseconds) [s].
_SAME_INSTANT = 1e-9


@dataclass(frozen=True)
class ActuatorParams:
    """
    The articulation actuator's dynamics (zero: the paper's ideal ``dgamma/dt = u``).

    :param time_constant: first-order lag ``tau`` from the valve command to the rate [s]
    :param delay: dead time ``d`` from the command to the valve [s]
    :raises ValueError: naming the field, for a negative, non-finite or too large value
    """

    time_constant: float = 0.0
    delay: float = 0.0

    def __post_init__(self):
        finite_number('time_constant', self.time_constant, 0.0)
        finite_number('delay', self.delay, 0.0)
        if self.time_constant > MAX_TIME_CONSTANT:
            raise ValueError(f'time_constant: must be <= {MAX_TIME_CONSTANT} s, got '
                             f'{self.time_constant!r}')
        if self.delay > MAX_DELAY:
            raise ValueError(f'delay: must be <= {MAX_DELAY} s, got {self.delay!r}')
        object.__setattr__(self, 'time_constant', float(self.time_constant))
        object.__setattr__(self, 'delay', float(self.delay))

    @property
    def ideal(self):
        """Return whether this is the paper's actuator (no lag, no dead time)."""
        return self.time_constant == 0.0 and self.delay == 0.0


def lag_response(rate, command, duration, time_constant):
    """
    Exact response of ``dr/dt = (c - r) / tau`` over ``duration`` with ``c`` held.

    :param rate: ``r_0`` [rad/s]
    :param command: ``c`` [rad/s]
    :param duration: ``h`` [s], > 0
    :param time_constant: ``tau`` [s]; 0 gives ``r = c`` at once
    :return: ``(r(h), mean of r over [0, h])``
    """
    if time_constant == 0.0:
        return command, command
    ratio = duration / time_constant
    decay = math.exp(-ratio)
    offset = rate - command
    # (1 - e^-x) / x, with its series where the subtraction would cancel.
    share = -math.expm1(-ratio) / ratio if ratio > 1e-8 else 1.0 - 0.5 * ratio
    return command + offset * decay, command + offset * share


class CommandBuffer:
    """
    The articulation rate commands with the instants they were sent at.

    The command sent at ``t`` holds until the next one; before the first, the command is
    ``initial``. Commands older than ``keep`` seconds before the newest one are forgotten (the
    last of them is kept: it still holds after them).

    :param keep: how far back commands are needed [s] (the dead time plus the oldest
        measurement's age)
    :param initial: the command before the first one [rad/s]
    """

    def __init__(self, keep=MAX_DELAY, initial=0.0):
        self.keep = finite_number('keep', keep, 0.0)
        self.initial = float(initial)
        self.stamps = []
        self.commands = []

    def __len__(self):
        return len(self.stamps)

    def push(self, stamp, command):
        """
        Record ``command`` sent at ``stamp`` [s]; a stamp before the newest replaces the tail.

        :raises ValueError: a non-finite stamp or command
        """
        # Checked on Python floats first (the controller's every step), named if they fail.
        if not (type(stamp) is float and type(command) is float and math.isfinite(stamp)
                and math.isfinite(command)):
            stamp = finite_number('stamp', stamp)
            command = finite_number('command', command)
        stamps, commands = self.stamps, self.commands
        if stamps and stamp - _SAME_INSTANT <= stamps[-1]:  # not after the newest
            cut = bisect.bisect_left(stamps, stamp - _SAME_INSTANT)
            del stamps[cut:], commands[cut:]
        stamps.append(stamp)
        commands.append(command)
        if len(stamps) > 1 and stamps[1] < stamp - self.keep:  # two or more older than keep
            old = bisect.bisect_left(stamps, stamp - self.keep) - 1
            self.initial = commands[old - 1]
            del stamps[:old], commands[:old]

    def value_at(self, t):
        """Return the command in effect at ``t`` (sent at or before it)."""
        index = bisect.bisect_right(self.stamps, t + _SAME_INSTANT) - 1
        return self.commands[index] if index >= 0 else self.initial

    def segments(self, start, end, delay=0.0):
        """
        Return ``[(duration, command), ...]``: the commands acting over ``[start, end]``.

        The command acting at ``s`` is the one sent at ``s - delay``; the pieces split where
        it changes, and their durations add up to ``end - start``.
        """
        if not end > start:
            return []
        low = bisect.bisect_right(self.stamps, start - delay + _SAME_INSTANT)
        high = bisect.bisect_left(self.stamps, end - delay - _SAME_INSTANT)
        cuts = [start] + [s + delay for s in self.stamps[low:high]] + [end]
        pieces = []
        for a, b in zip(cuts, cuts[1:]):
            if b - a > _SAME_INSTANT:
                pieces.append((b - a, self.value_at(0.5 * (a + b) - delay)))
        if not pieces:
            pieces.append((end - start, self.value_at(end - delay)))
        return pieces


class LagState:
    """
    The lag's output ``r`` as a model follows it from the commands alone.

    The rate at an instant is the lag driven through the delayed commands of a
    :class:`CommandBuffer` from the last instant asked; an earlier instant gets the rate of the
    last one (the commands before it are forgotten).

    :param params: :class:`ActuatorParams`
    :param buffer: :class:`CommandBuffer` the commands are read from
    """

    def __init__(self, params, buffer):
        self.params = params
        self.buffer = buffer
        self.time = None
        self.rate = 0.0

    def rate_at(self, t):
        """Return the lag output at ``t`` [rad/s]."""
        if self.time is None:
            self.time, self.rate = t, self.buffer.value_at(t - self.params.delay)
            if self.params.time_constant > 0.0:
                self.rate = self.buffer.initial
            return self.rate
        for duration, command in self.buffer.segments(self.time, t, self.params.delay):
            self.rate = lag_response(self.rate, command, duration,
                                     self.params.time_constant)[0]
        self.time = max(self.time, t)
        return self.rate


class Actuator:
    """
    The plant's articulation actuator: a :class:`CommandBuffer` and the lag state.

    :param params: :class:`ActuatorParams`
    :param rate_bound: ``gamma_rate_max`` [rad/s]: commands are clipped to it
    """

    def __init__(self, params, rate_bound):
        self.params = params
        self.rate_bound = finite_number('rate_bound', rate_bound, 0.0, strict=True)
        self.buffer = CommandBuffer(keep=params.delay + 1.0)
        self.rate = 0.0

    def command(self, stamp, command):
        """Send ``command`` [rad/s] at ``stamp`` [s], clipped to the rate bound."""
        bound = self.rate_bound
        self.buffer.push(stamp, min(max(float(command), -bound), bound))

    def segments(self, start, duration):
        """Return the valve commands over ``[start, start + duration]`` (see the buffer)."""
        return self.buffer.segments(start, start + duration, self.params.delay)

    def step(self, command, duration):
        """Advance the lag ``duration`` with ``command`` at the valve; return its mean rate."""
        self.rate, mean = lag_response(self.rate, command, duration,
                                       self.params.time_constant)
        return mean

    def reset(self, rate=0.0):
        """Forget the commands and set the lag state to ``rate``."""
        self.buffer = CommandBuffer(keep=self.params.delay + 1.0)
        self.rate = float(rate)


#: Oldest measurement a controller predicts forward from [s]: older inputs are stale anyway.
MAX_AGE = 2.0


class DelayCompensation:
    """
    What a controller needs to predict its state to the instant a new command takes effect.

    A measurement stamped ``t_m`` answered at ``now`` gives a command that reaches the valve at
    ``now + d``. Between ``t_m`` and ``now + d`` the vehicle moves under the commands already
    sent (the ones sent in ``[t_m - d, now]``), which the buffer holds: the controller predicts
    its state through them (:meth:`segments`), from the lag's rate at ``t_m``
    (:meth:`rate_at`), and plans from ``now + d``. The age ``now - t_m`` comes from the stamps,
    never from a setting. This is Autoware's ``input_delay`` and Nav2's latency compensation,
    with the measurement age added to the dead time.

    :param params: :class:`ActuatorParams` the controller is told (or has identified)
    """

    def __init__(self, params):
        self.params = params
        self.buffer = CommandBuffer(keep=params.delay + MAX_AGE)
        self.lag = LagState(params, self.buffer)

    @property
    def needed(self):
        """Return whether the actuator is not ideal (a measurement of age 0 still needs it)."""
        return not self.params.ideal

    def set_params(self, params):
        """Use other actuator values from now on (identified ones); the commands stay."""
        self.params = params
        self.buffer.keep = params.delay + MAX_AGE
        rate, time = self.lag.rate, self.lag.time
        self.lag = LagState(params, self.buffer)
        self.lag.rate, self.lag.time = rate, time

    def record(self, now, command):
        """Record the command sent at ``now``."""
        self.buffer.push(now, command)

    def rate_at(self, stamp):
        """Return the rate the lag has at ``stamp`` by the commands sent [rad/s]."""
        return self.lag.rate_at(stamp) if self.params.time_constant > 0.0 else \
            self.buffer.value_at(stamp - self.params.delay)

    def interval(self, stamp, now):
        """
        Return ``(start, end)``: the measurement instant and the instant the command acts.

        A stamp after ``now`` or older than :data:`MAX_AGE` is not on the controller's clock
        (or too old to predict from): it counts as ``now``.
        """
        start = stamp if now - MAX_AGE <= stamp <= now else now
        return start, now + self.params.delay

    def segments(self, stamp, now):
        """Return the commands acting from ``stamp`` to ``now + d`` (:meth:`interval`)."""
        start, end = self.interval(stamp, now)
        return self.buffer.segments(start, end, self.params.delay)

    def reset(self):
        """Forget the commands and the lag state."""
        self.buffer = CommandBuffer(keep=self.params.delay + MAX_AGE)
        self.lag = LagState(self.params, self.buffer)
