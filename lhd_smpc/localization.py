"""
Localisation as a vehicle delivers it: late, now and then lost, jumping or wrong.

The simulator measures its state ``[x_f, y_f, theta_f, gamma]`` (with the seeded noise of
:class:`lhd_smpc.slip.MeasurementNoise`) at each measurement instant; :class:`Localization`
turns that stream into the one a consumer receives:

- latency ``L`` [s]: a measurement stamped ``t`` (its true instant) is delivered at ``t + L``;
- a glitch: from ``glitch_start`` for ``glitch_duration`` seconds the position is off by
  ``glitch_offset`` ``[dx, dy]`` [m] (a wrong fix that holds, then returns);
- dropouts: each measurement is lost with the probability ``dropout_probability``;
- outliers: each measurement's position jumps by ``outlier_size`` [m] in a random direction
  with the probability ``outlier_probability``.

All off (the default) delivers every measurement at once and unchanged: the paper's sensors.
The random draws come from their own stream of ``seed``, so the noise and slip streams of the
same seed do not change when a fault is switched on.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Optional, Tuple

from lhd_smpc.validation import finite_number
import numpy as np

_STREAM_FAULTS = 4
# A measurement due within this of now is delivered now (stamps are integer nanoseconds) [s].
_DUE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class LocalizationSettings:
    """
    The localisation faults (all zero: none).

    :param latency: delay from a measurement's stamp to its delivery [s]
    :param glitch_offset: ``[dx, dy]`` added to the position during the glitch [m]
    :param glitch_start: start of the glitch [s of the stamps]
    :param glitch_duration: length of the glitch [s]; 0: no glitch
    :param dropout_probability: chance that a measurement is lost [-]
    :param outlier_probability: chance that a measurement's position jumps [-]
    :param outlier_size: length of an outlier's jump [m]
    :param seed: seed of the fault stream (``None``: unseeded)
    :raises ValueError: naming the field
    """

    latency: float = 0.0
    glitch_offset: Tuple[float, float] = (0.0, 0.0)
    glitch_start: float = 0.0
    glitch_duration: float = 0.0
    dropout_probability: float = 0.0
    outlier_probability: float = 0.0
    outlier_size: float = 0.0
    seed: Optional[int] = 0

    def __post_init__(self):
        for name in ('latency', 'glitch_duration', 'outlier_size'):
            finite_number(name, getattr(self, name), 0.0)
        finite_number('glitch_start', self.glitch_start)
        for name in ('dropout_probability', 'outlier_probability'):
            value = finite_number(name, getattr(self, name), 0.0)
            if value >= 1.0:
                raise ValueError(f'{name}: must be below 1, got {value!r}')
        offset = tuple(self.glitch_offset)
        if len(offset) != 2:
            raise ValueError(f'glitch_offset: expected [dx, dy], got {list(offset)}')
        for index, value in enumerate(offset):
            finite_number(f'glitch_offset[{index}]', value)
        object.__setattr__(self, 'glitch_offset', tuple(float(v) for v in offset))

    @property
    def faultless(self):
        """Return whether every measurement is delivered at once and unchanged."""
        return (self.latency == 0.0 and self.dropout_probability == 0.0
                and self.outlier_probability == 0.0
                and not (self.glitch_duration > 0.0 and any(self.glitch_offset)))


class Localization:
    """
    The delivery of the measurements: queue them, corrupt them, hand them out when due.

    :param settings: :class:`LocalizationSettings`
    """

    def __init__(self, settings=None):
        self.settings = settings if settings is not None else LocalizationSettings()
        seed = self.settings.seed
        self._rng = np.random.default_rng(None if seed is None else (int(seed), _STREAM_FAULTS))
        self._queue = deque()
        self.dropped = 0
        self.outliers = 0
        self.glitched = 0

    def push(self, stamp, measured, *extra):
        """
        Take the measurement ``measured`` ``[x, y, theta, gamma]`` made at ``stamp`` [s].

        ``extra`` values travel with it unchanged (the joint velocity, say).
        """
        s = self.settings
        state = np.array(measured, dtype=float)
        if s.dropout_probability and self._rng.random() < s.dropout_probability:
            self.dropped += 1
            return
        if s.outlier_probability and self._rng.random() < s.outlier_probability:
            angle = self._rng.uniform(-math.pi, math.pi)
            state[0] += s.outlier_size * math.cos(angle)
            state[1] += s.outlier_size * math.sin(angle)
            self.outliers += 1
        if s.glitch_duration > 0.0 and \
                s.glitch_start <= stamp < s.glitch_start + s.glitch_duration:
            state[0] += s.glitch_offset[0]
            state[1] += s.glitch_offset[1]
            self.glitched += 1
        self._queue.append((float(stamp), state, *extra))

    def deliver(self, now):
        """Return the measurements due at ``now`` (stamp + latency <= now), oldest first."""
        due = []
        limit = now - self.settings.latency + _DUE_TOLERANCE
        queue = self._queue
        while queue and queue[0][0] <= limit:
            due.append(queue.popleft())
        return due
