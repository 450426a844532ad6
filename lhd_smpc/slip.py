"""
Slip profiles and measurement noise for the simulator (Nayl et al., MED 2012, §IV).

A slip profile is a callable ``profile(t, x, y, distance) -> (alpha, beta)``: the rear (trailer)
slip ``alpha`` and the front (tractor) slip ``beta`` [rad] that act on the vehicle at time ``t``
[s], with the front axle at ``(x, y)`` [m] after travelling ``distance`` [m]. They enter the
kinematics of eqs. 9, 10 and 14 (:mod:`lhd_smpc.vehicle`). Profiles are built from a plain dict
(:func:`slip_profile`), so YAML can describe them; :func:`spec_from_flat` builds that dict from
flat ROS parameters such as ``slip.type``, ``slip.times``, ``slip.beta``.

Profile types (``spec['type']``):

- ``constant``: ``beta`` (and ``alpha``).
- ``piecewise_time``: ``times`` (start instants, increasing [s]) and one ``beta`` (and
  ``alpha``) per piece; the first value also holds before ``times[0]``. The paper's Fig. 7
  "harsh switching" between the three slip sets is one of these
  (:func:`paper_harsh_switching`).
- ``piecewise_distance``: the same with ``distances`` (start of each piece in travelled
  distance [m]).
- ``regions``: axis-aligned boxes of the ground ``boxes`` (``[x_min, y_min, x_max, y_max]``
  each, or a flat list of 4 per box) with one ``beta`` (and ``alpha``) each, and
  ``background_beta`` (``background_alpha``) elsewhere; the first box holding the front axle
  wins (a wet patch, a gravel strip).
- ``random_walk``: a first-order Gauss-Markov process (Ornstein-Uhlenbeck) sampled every
  ``step`` seconds and held in between, around the mean ``beta`` (``alpha``) with diffusion
  ``sigma`` [rad/sqrt(s)], mean reversion ``time_constant`` [s] (``0``: a plain random walk),
  clipped to ``limits`` and seeded by ``seed``: the same seed gives the same slip history
  however the profile is queried.

``alpha`` omitted (or ``None``, or an empty list) means ``alpha = beta``, the paper's
assumption (§III.A); given, it sets the rear slip apart.
"""

import bisect
from dataclasses import dataclass, field
import math
from typing import Optional

from lhd_smpc.validation import finite_number, NUMPY_REALS
import numpy as np

#: Largest slip magnitude a profile accepts [rad]: beyond it the kinematic model of eq. 14
#: (a rolling tyre with a small side-slip angle) means nothing, and D may vanish.
MAX_SLIP = 0.5

#: The paper's three slip sets of |beta| [rad] (§IV): [0, 0.02], (0.02, 0.04], (0.04, 0.09].
PAPER_SLIP_SETS = ((0.0, 0.02), (0.02, 0.04), (0.04, 0.09))

PROFILE_TYPES = ('constant', 'piecewise_time', 'piecewise_distance', 'regions', 'random_walk')

# Independent random streams drawn from one user seed.
_STREAM_BETA, _STREAM_ALPHA, _STREAM_NOISE = 1, 2, 3


HARSH_SWITCHING_VALUES = (0.01, 0.03, 0.07, 0.03, 0.01, 0.07, 0.01, 0.03)


def paper_harsh_switching(duration=400.0, period=50.0, values=HARSH_SWITCHING_VALUES):
    """
    Return the spec of a "harsh switching" slip profile like the paper's Fig. 7.

    The slip steps every ``period`` seconds between values inside the three slip sets
    |beta| in [0, 0.02], (0.02, 0.04], (0.04, 0.09] (§IV), including the large jumps 0.01 <->
    0.07, with ``alpha = beta`` as the paper assumes. The pieces repeat to cover ``duration``.

    :return: a dict for :func:`slip_profile`
    """
    count = max(1, math.ceil(duration / period - 1e-9))
    times = [period * k for k in range(count)]
    beta = [float(values[k % len(values)]) for k in range(count)]
    return {'type': 'piecewise_time', 'times': times, 'beta': beta}


def _number(spec, key, default=None):
    value = spec.get(key, default)
    if value is None:
        raise ValueError(f'slip.{key}: missing')
    if isinstance(value, (list, tuple, np.ndarray)):
        value = np.asarray(value, dtype=float).ravel()
        if value.size != 1:
            raise ValueError(f'slip.{key}: expected one number, got {value.size}')
        value = value[0]
    return finite_number(f'slip.{key}', value, types=NUMPY_REALS)


def _vector(spec, key, required=True):
    value = spec.get(key)
    if value is None or (isinstance(value, (list, tuple)) and len(value) == 0):
        if required:
            raise ValueError(f'slip.{key}: missing')
        return None
    try:
        array = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
    except (TypeError, ValueError):
        raise ValueError(f'slip.{key}: expected numbers, got {value!r}') from None
    if array.size and not np.all(np.isfinite(array)):
        raise ValueError(f'slip.{key}: must be finite, got {value!r}')
    return array


def _slip_values(spec, key, count=None):
    values = _vector(spec, key, required=key == 'beta')
    if values is None:
        return None
    if count is not None and values.size != count:
        raise ValueError(f'slip.{key}: expected {count} values, got {values.size}')
    if np.any(np.abs(values) > MAX_SLIP):
        raise ValueError(f'slip.{key}: |slip| must be <= {MAX_SLIP} rad, got {values.tolist()}')
    return values


def _increasing(values, key):
    if values.size == 0:
        raise ValueError(f'slip.{key}: needs at least one value')
    if np.any(np.diff(values) <= 0.0):
        raise ValueError(f'slip.{key}: must be strictly increasing, got {values.tolist()}')
    return values


class ConstantSlip:
    """Slip that never changes."""

    def __init__(self, alpha, beta):
        self.alpha = float(alpha)
        self.beta = float(beta)

    def __call__(self, t, x, y, distance):
        """Return ``(alpha, beta)`` [rad]."""
        return self.alpha, self.beta

    def held(self, t, distance):
        """Return ``(alpha, beta, by, until)`` (see :meth:`PiecewiseSlip.held`): held for ever."""
        return self.alpha, self.beta, 'time', math.inf


class PiecewiseSlip:
    """Slip constant between increasing breakpoints of time or travelled distance."""

    def __init__(self, breaks, alpha, beta, by='time'):
        if by not in ('time', 'distance'):
            raise ValueError(f'by: expected time or distance, got {by!r}')
        self.breaks = [float(b) for b in breaks]
        self.alpha = [float(a) for a in alpha]
        self.beta = [float(b) for b in beta]
        self.by = by

    def __call__(self, t, x, y, distance):
        """Return ``(alpha, beta)`` [rad] of the piece holding ``t`` (or ``distance``)."""
        where = t if self.by == 'time' else distance
        index = max(0, bisect.bisect_right(self.breaks, where) - 1)
        return self.alpha[index], self.beta[index]

    def held(self, t, distance):
        """
        Return ``(alpha, beta, by, until)``: the slip at ``t``, ``distance`` and how long it holds.

        The profile answers the same ``(alpha, beta)``, wherever the vehicle is, for every later
        ``t`` (``by == 'time'``) or ``distance`` (``by == 'distance'``) below ``until``. The
        simulator uses it to skip the calls of a step that stays inside one piece.
        """
        where = t if self.by == 'time' else distance
        index = max(0, bisect.bisect_right(self.breaks, where) - 1)
        until = self.breaks[index + 1] if index + 1 < len(self.breaks) else math.inf
        return self.alpha[index], self.beta[index], self.by, until


class RegionSlip:
    """Slip as a function of the front axle's position: boxes of ground over a background."""

    def __init__(self, boxes, alpha, beta, background_alpha, background_beta):
        self.boxes = [tuple(float(v) for v in box) for box in boxes]
        self.alpha = [float(a) for a in alpha]
        self.beta = [float(b) for b in beta]
        self.background = (float(background_alpha), float(background_beta))

    def __call__(self, t, x, y, distance):
        """Return ``(alpha, beta)`` [rad] of the first box holding ``(x, y)``."""
        for index, (x_min, y_min, x_max, y_max) in enumerate(self.boxes):
            if x_min <= x <= x_max and y_min <= y <= y_max:
                return self.alpha[index], self.beta[index]
        return self.background


class _GaussMarkov:
    """One seeded first-order process, sampled on a fixed grid, extended on demand."""

    def __init__(self, mean, sigma, time_constant, step, limits, seed):
        self.mean = mean
        self.step = step
        self.limits = limits
        if time_constant > 0.0:
            self.phi = math.exp(-step / time_constant)
            self.scale = sigma * math.sqrt(0.5 * time_constant * (1.0 - self.phi ** 2))
        else:
            self.phi = 1.0
            self.scale = sigma * math.sqrt(step)
        self._rng = np.random.default_rng(seed)
        self.samples = [min(max(mean, limits[0]), limits[1])]

    def value(self, t):
        index = max(0, int(math.floor(t / self.step + 1e-9)))
        if index >= len(self.samples):
            draws = self._rng.standard_normal(index + 1 - len(self.samples))
            low, high = self.limits
            last = self.samples[-1]
            for draw in draws:
                last = self.mean + self.phi * (last - self.mean) + self.scale * draw
                last = min(max(last, low), high)
                self.samples.append(last)
        return self.samples[index]


class RandomWalkSlip:
    """Seeded first-order random walk of the slip in time, held over each sample step."""

    def __init__(self, alpha, beta, sigma, time_constant, step, limits, seed, equal):
        self._beta = _GaussMarkov(beta, sigma, time_constant, step, limits, (seed, _STREAM_BETA))
        self._alpha = None if equal else _GaussMarkov(alpha, sigma, time_constant, step, limits,
                                                      (seed, _STREAM_ALPHA))

    def __call__(self, t, x, y, distance):
        """Return ``(alpha, beta)`` [rad] at time ``t``."""
        beta = self._beta.value(t)
        return (beta if self._alpha is None else self._alpha.value(t)), beta


def slip_profile(spec):
    """
    Build a slip profile ``profile(t, x, y, distance) -> (alpha, beta)`` from a plain dict.

    See the module docstring for the types and their keys. ``None`` or ``{}`` is zero slip.

    :raises ValueError: naming the key (``slip.<key>``) for an unknown type, a missing,
        non-finite or inconsistent value, or a slip beyond :data:`MAX_SLIP`
    """
    if not spec:
        return ConstantSlip(0.0, 0.0)
    if not isinstance(spec, dict):
        raise ValueError(f'slip: expected a dict, got {spec!r}')
    kind = spec.get('type', 'constant')
    if kind not in PROFILE_TYPES:
        raise ValueError(f'slip.type: expected one of {", ".join(PROFILE_TYPES)}, got {kind!r}')
    if kind == 'constant':
        beta = _slip_values(spec, 'beta', 1)
        alpha = _slip_values(spec, 'alpha', 1)
        return ConstantSlip(beta[0] if alpha is None else alpha[0], beta[0])
    if kind in ('piecewise_time', 'piecewise_distance'):
        key = 'times' if kind == 'piecewise_time' else 'distances'
        breaks = _increasing(_vector(spec, key), key)
        beta = _slip_values(spec, 'beta', breaks.size)
        alpha = _slip_values(spec, 'alpha', breaks.size)
        return PiecewiseSlip(breaks, beta if alpha is None else alpha, beta,
                             by='time' if kind == 'piecewise_time' else 'distance')
    if kind == 'regions':
        boxes = _vector(spec, 'boxes')
        if boxes.size % 4:
            raise ValueError(f'slip.boxes: expected 4 numbers per box (x_min, y_min, x_max, '
                             f'y_max), got {boxes.size}')
        boxes = boxes.reshape(-1, 4)
        if np.any(boxes[:, 0] > boxes[:, 2]) or np.any(boxes[:, 1] > boxes[:, 3]):
            raise ValueError('slip.boxes: each box needs x_min <= x_max and y_min <= y_max')
        beta = _slip_values(spec, 'beta', len(boxes))
        alpha = _slip_values(spec, 'alpha', len(boxes))
        background_beta = _number(spec, 'background_beta', 0.0)
        background_alpha = (background_beta if alpha is None
                            else _number(spec, 'background_alpha', background_beta))
        for key, value in (('background_beta', background_beta),
                           ('background_alpha', background_alpha)):
            if abs(value) > MAX_SLIP:
                raise ValueError(f'slip.{key}: |slip| must be <= {MAX_SLIP} rad, got {value!r}')
        return RegionSlip(boxes, beta if alpha is None else alpha, beta, background_alpha,
                          background_beta)
    beta = _slip_values(spec, 'beta', 1)
    alpha = _slip_values(spec, 'alpha', 1)
    sigma = _number(spec, 'sigma', 0.005)
    time_constant = _number(spec, 'time_constant', 0.0)
    step = _number(spec, 'step', 1.0)
    limits = _vector(spec, 'limits', required=False)
    limits = np.array((-0.09, 0.09)) if limits is None else limits
    seed = spec.get('seed', 0)
    if sigma < 0.0:
        raise ValueError(f'slip.sigma: must be >= 0, got {sigma!r}')
    if time_constant < 0.0:
        raise ValueError(f'slip.time_constant: must be >= 0 (0: no mean reversion), got '
                         f'{time_constant!r}')
    if step <= 0.0:
        raise ValueError(f'slip.step: must be > 0, got {step!r}')
    if limits.size != 2 or not limits[0] < limits[1] or np.any(np.abs(limits) > MAX_SLIP):
        raise ValueError(f'slip.limits: expected [low, high] with low < high inside '
                         f'+-{MAX_SLIP} rad, got {limits.tolist()}')
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'slip.seed: expected an integer >= 0, got {seed!r}')
    return RandomWalkSlip(beta[0] if alpha is None else alpha[0], beta[0], sigma, time_constant,
                          step, (float(limits[0]), float(limits[1])), int(seed), alpha is None)


#: Flat parameter keys (after the ``slip.`` prefix) each profile type reads.
FLAT_KEYS = {
    'constant': ('beta', 'alpha'),
    'piecewise_time': ('times', 'beta', 'alpha'),
    'piecewise_distance': ('distances', 'beta', 'alpha'),
    'regions': ('boxes', 'beta', 'alpha', 'background_beta', 'background_alpha'),
    'random_walk': ('beta', 'alpha', 'sigma', 'time_constant', 'step', 'limits'),
}


def spec_from_flat(values, prefix='slip.', seed=None):
    """
    Build the dict of :func:`slip_profile` from flat parameters (ROS has no nested dicts).

    Reads ``<prefix>type`` and the keys that type uses (:data:`FLAT_KEYS`). The rear slip is set
    apart only when ``<prefix>alpha_equal`` is false (default true: ``alpha = beta``, and the
    ``alpha`` and ``background_alpha`` values are ignored). ``seed`` is passed on to a random
    walk.

    :param values: mapping such as ``{'slip.type': 'constant', 'slip.beta': [0.02], ...}``
    :raises ValueError: ``<prefix>type`` missing or unknown, ``<prefix>alpha_equal`` not a bool
    """
    kind = values.get(prefix + 'type')
    if kind not in FLAT_KEYS:
        raise ValueError(f'{prefix}type: expected one of {", ".join(PROFILE_TYPES)}, '
                         f'got {kind!r}')
    equal = values.get(prefix + 'alpha_equal', True)
    if not isinstance(equal, bool):
        raise ValueError(f'{prefix}alpha_equal: expected true or false, got {equal!r}')
    spec = {'type': kind}
    for key in FLAT_KEYS[kind]:
        if equal and key in ('alpha', 'background_alpha'):
            continue
        if prefix + key in values:
            spec[key] = values[prefix + key]
    if kind == 'random_walk' and seed is not None:
        spec['seed'] = seed
    return spec


@dataclass
class MeasurementNoise:
    """
    Seeded white Gaussian noise on the published state ``[x_f, y_f, theta_f, gamma]``.

    Models the position fix, heading and articulation encoder errors of the measurements the
    slip estimator uses; the true state is never changed.

    :param position_std: standard deviation of x and y [m]
    :param heading_std: standard deviation of the heading [rad]
    :param articulation_std: standard deviation of the articulation angle [rad]
    :param seed: seed of the noise stream (its own stream, independent of a random-walk slip
        profile built from the same seed)
    :raises ValueError: naming the field, for a negative or non-finite deviation or a negative
        or non-integer seed
    """

    position_std: float = 0.0
    heading_std: float = 0.0
    articulation_std: float = 0.0
    seed: Optional[int] = 0
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ('position_std', 'heading_std', 'articulation_std'):
            finite_number(name, getattr(self, name), 0.0)
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, (int, np.integer))
                                      or self.seed < 0):
            raise ValueError(f'seed: expected an integer >= 0 or None, got {self.seed!r}')
        self.reset()

    def reset(self, seed=None):
        """Restart the noise stream (from ``seed`` if given, else from the original seed)."""
        if seed is not None:
            self.seed = seed
        entropy = None if self.seed is None else (int(self.seed), _STREAM_NOISE)
        self._rng = np.random.default_rng(entropy)

    @property
    def std(self):
        """Return the standard deviations of ``[x_f, y_f, theta_f, gamma]``, shape (4,)."""
        return np.array((self.position_std, self.position_std, self.heading_std,
                         self.articulation_std))

    @property
    def variance(self):
        """Return the variances of ``[x_f, y_f, theta_f, gamma]``, shape (4,)."""
        return self.std ** 2

    def sample(self):
        """Draw one noise vector of shape (4,) (zero where a deviation is zero)."""
        return self._rng.standard_normal(4) * self.std

    def apply(self, state):
        """Return a noisy copy of ``state`` ``[x_f, y_f, theta_f, gamma]``; ``state`` is kept."""
        state = np.asarray(state, dtype=float)
        if state.shape != (4,):
            raise ValueError(f'state: expected shape (4,), got {state.shape}')
        return state + self.sample()
