"""
The plant's speed: a signed speed profile by time or by travelled distance, stops included.

Speed belongs to the plant and the odometry: the simulator drives the profile, the odometry
reports the signed speed, and the controller only reads it. A profile is piecewise linear
through ``(break_i, value_i)`` and holds its end values outside the breaks:

- ``by='time'``: ``v(t)``; a stop is a stretch of zero speed (``..., (20, 0), (25, 0), ...``);
- ``by='distance'``: ``v(d)`` with ``d`` the travelled distance (the integral of ``|v|``).
  Going to a zero speed by distance would take forever (``dd/dt = v(d) -> 0`` approaches it
  exponentially), so the profile holds at least ``creep`` [m/s] in magnitude until its last
  break, and a break whose value is 0 is a stop: once the distance reaches it the speed is 0
  for ``stand`` seconds, then the profile goes on (the vehicle stops within ``creep`` times the
  integration interval past the break).

:func:`cycle_profile` gives the time profile of a route driven segment by segment: ramp up,
cruise, ramp down to a stop at each cusp, stand, and go on in the next direction.
"""

from dataclasses import dataclass, field
import math

from lhd_smpc.validation import finite_number, MAX_SPEED, NUMPY_REALS
import numpy as np

BY = ('time', 'distance')


@dataclass(frozen=True)
class SpeedProfile:
    """
    A signed speed profile (module docstring).

    :param by: ``'time'`` or ``'distance'``
    :param breaks: increasing times [s] or distances [m]
    :param values: signed speeds at the breaks [m/s]
    :param creep: ``by='distance'``: the least speed magnitude before the last break [m/s]
    :param stand: ``by='distance'``: the standing time at each zero-speed break [s]
    :raises ValueError: naming the field

    A distance profile remembers when it reached each stop (:meth:`reset` forgets).
    """

    by: str = 'time'
    breaks: tuple = (0.0,)
    values: tuple = (2.0,)
    creep: float = 0.1
    stand: float = 0.0
    _arrivals: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        if self.by not in BY:
            raise ValueError(f'by: expected one of {", ".join(BY)}, got {self.by!r}')
        breaks = tuple(finite_number('breaks', float(b)) for b in self.breaks)
        values = tuple(finite_number('values', float(v)) for v in self.values)
        if not breaks or len(breaks) != len(values):
            raise ValueError(f'breaks, values: expected the same positive count, got '
                             f'{len(breaks)} and {len(values)}')
        if any(later <= earlier for earlier, later in zip(breaks, breaks[1:])):
            raise ValueError(f'breaks: must be strictly increasing, got {list(breaks)}')
        if max(map(abs, values)) > MAX_SPEED:
            raise ValueError(f'values: speeds beyond +-{MAX_SPEED:g} m/s: {list(values)}')
        finite_number('creep', self.creep, 0.0)
        finite_number('stand', self.stand, 0.0)
        object.__setattr__(self, 'breaks', breaks)
        object.__setattr__(self, 'values', values)

    def reset(self):
        """Forget the stops reached (a distance profile driven again from the start)."""
        self._arrivals.clear()

    def __call__(self, t, distance):
        """Return the signed speed at time ``t`` [s] and travelled ``distance`` [m]."""
        if self.by == 'time':
            return float(np.interp(t, self.breaks, self.values))
        speed = float(np.interp(distance, self.breaks, self.values))
        if distance >= self.breaks[-1]:
            return speed
        for index, (stop, value) in enumerate(zip(self.breaks, self.values)):
            if value == 0.0 and distance >= stop:  # a stop reached: stand there
                arrival = self._arrivals.setdefault(index, t)
                if t < arrival + self.stand:
                    return 0.0
        if abs(speed) < self.creep:
            # Towards a stop on in the direction driven, away from it in the next one.
            ahead = self.values[int(np.searchsorted(self.breaks, distance, side='right'))]
            speed = math.copysign(self.creep, speed if speed else ahead)
        return speed

    def over(self, duration, t, distance, speed):
        """
        Return the speed to drive over the next ``duration`` [s]: the profile at its middle.

        The middle's distance is extrapolated at the current ``speed`` (``|v|`` adds up), so a
        step is driven at the speed of its centre, not of its start.

        :param t: time now [s]
        :param distance: travelled distance now [m]
        :param speed: signed speed now [m/s]
        """
        half = 0.5 * duration
        return self(t + half, distance + half * abs(speed))


def constant_profile(speed):
    """Return the profile of one constant speed [m/s]."""
    return SpeedProfile('time', (0.0,), (float(speed),))


def cycle_profile(lengths, directions, speed, acceleration, stand, start=0.0):
    """
    Return the time profile that drives segments of ``lengths`` one after the other.

    Each segment: ramp from 0 to ``speed`` at ``acceleration``, cruise, ramp down to 0 at its
    end, stand ``stand`` seconds; signed by ``directions`` (+1 forward, -1 reverse). A segment too
    short to reach ``speed`` peaks lower (a triangle).

    :param lengths: segment lengths [m]
    :param directions: +1 or -1 per segment
    :param speed: cruise speed magnitude [m/s], > 0: one for all segments or one per segment
    :param acceleration: ramp rate [m/s^2], > 0
    :param stand: standing time at each stop [s], >= 0
    :param start: time of the first ramp [s]
    :return: :class:`SpeedProfile` by time
    :raises ValueError: a length not positive, a direction not +1 or -1, or mismatched counts
    """
    lengths = [finite_number('lengths', value, 0.0, strict=True, types=NUMPY_REALS)
               for value in lengths]
    directions = list(directions)
    if len(directions) != len(lengths) or any(d not in (1, -1) for d in directions):
        raise ValueError(f'directions: expected +1 or -1 for each of the {len(lengths)} '
                         f'segments, got {directions!r}')
    speeds = list(speed) if isinstance(speed, (list, tuple)) else [speed] * len(lengths)
    if len(speeds) != len(lengths):
        raise ValueError(f'speed: expected one value or {len(lengths)}, got {len(speeds)}')
    speeds = [finite_number('speed', value, 0.0, strict=True) for value in speeds]
    acceleration = finite_number('acceleration', acceleration, 0.0, strict=True)
    stand = finite_number('stand', stand, 0.0)
    breaks, values, t = [float(start)], [0.0], float(start)
    for length, direction, cruise_speed in zip(lengths, directions, speeds):
        peak = min(cruise_speed, math.sqrt(acceleration * float(length)))
        ramp = peak / acceleration
        cruise = (float(length) - peak * ramp) / peak
        for duration, value in ((ramp, peak), (cruise, peak), (ramp, 0.0)):
            if duration > 1e-12:
                t += duration
                breaks.append(t)
                values.append(direction * value)
        if stand > 0.0:
            t += stand
            breaks.append(t)
            values.append(0.0)
    return SpeedProfile('time', tuple(breaks), tuple(values))
